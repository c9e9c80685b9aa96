"""Training augmentations: their targets are exact against the simulator's ground truth, the draws are
reproducible, and the standardisation statistics describe what training sees."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from endovo.augment import (
    AugmentConfig,
    AugmentedWindows,
    augmented_target_distribution,
    invert_targets,
    mirror_targets,
    mirror_window,
    reverse_window,
)
from endovo.data.format import list_sequences, read_sequence
from endovo.data.torch_dataset import relative_pose_targets
from endovo.geometry import compose_poses, poses_from_translations_quaternions
from endovo.train import target_statistics

MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def ground_truth(data_root: Path) -> np.ndarray:
    """Camera-to-world poses of a real simulated ex-vivo sequence (the smoke profile's `scan` class moves in
    every degree of freedom)."""
    folders = [p for p in list_sequences(data_root / "smoke" / "ex_vivo" / "train") if p.name.endswith("_scan")]
    return read_sequence(folders[0]).poses_wc


@pytest.fixture(scope="module")
def many_targets(data_root: Path) -> np.ndarray:
    """Relative-pose targets of every simulated ex-vivo training sequence of the smoke profile, one after another."""
    folders = list_sequences(data_root / "smoke" / "ex_vivo" / "train")
    return np.concatenate([relative_pose_targets(read_sequence(p).poses_wc) for p in folders])


def as_poses(targets: np.ndarray) -> np.ndarray:
    return poses_from_translations_quaternions(targets[..., :3], targets[..., 3:])


def test_reversed_target_composed_with_forward_is_identity(ground_truth: np.ndarray) -> None:
    forward = relative_pose_targets(ground_truth)
    backward = invert_targets(torch.from_numpy(forward)).numpy()
    identity = compose_poses(as_poses(forward), as_poses(backward))
    np.testing.assert_allclose(identity, np.broadcast_to(np.eye(4), identity.shape), atol=1e-12)
    assert np.all(backward[:, 6] >= 0)  # still canonical (w >= 0)


def test_reversed_window_targets_are_the_reversed_trajectory(ground_truth: np.ndarray) -> None:
    poses = ground_truth[:6]
    frames = torch.arange(6).view(6, 1, 1, 1).expand(6, 4, 2, 2)
    rev_frames, rev_targets = reverse_window(frames, torch.from_numpy(relative_pose_targets(poses)))
    assert rev_frames[:, 0, 0, 0].tolist() == [5, 4, 3, 2, 1, 0]
    np.testing.assert_allclose(rev_targets.numpy(), relative_pose_targets(poses[::-1]), atol=1e-12)


def test_mirrored_targets_are_the_mirrored_poses(ground_truth: np.ndarray) -> None:
    """Mirroring world and camera (x -> -x) conjugates every pose by S = diag(-1, 1, 1)."""
    mirrored_trajectory = MIRROR @ ground_truth @ MIRROR
    expected = relative_pose_targets(mirrored_trajectory)
    got = mirror_targets(torch.from_numpy(relative_pose_targets(ground_truth))).numpy()
    np.testing.assert_allclose(got, expected, atol=1e-12)
    frames = torch.arange(3 * 4 * 2 * 5).view(3, 4, 2, 5)
    flipped, _ = mirror_window(frames, torch.from_numpy(expected[:2]))
    assert torch.equal(flipped[..., 0], frames[..., 4])  # left-right flip of every frame and channel


class _Windows(torch.utils.data.Dataset):
    """Windows of 3 frames whose pixels say which frame (channel 0) and which column (channel 2) they are."""

    def __init__(self, targets: np.ndarray) -> None:
        self.targets = torch.from_numpy(targets).float()

    def __len__(self) -> int:
        return len(self.targets) - 2

    def __getitem__(self, index: int) -> dict:
        frames = torch.zeros((3, 4, 2, 2), dtype=torch.uint8)
        frames[:, 0] = torch.arange(3, dtype=torch.uint8).view(3, 1, 1)
        frames[:, 2, :, 1] = 1
        return {"rgbd": frames, "relative_pose": self.targets[index : index + 2], "sequence": 0, "start": index}


def test_augmented_windows_draw_from_seed_epoch_and_index(many_targets: np.ndarray) -> None:
    base = _Windows(many_targets)
    config = AugmentConfig(reverse=0.5, mirror=0.5)
    data = AugmentedWindows(base, config, seed=3)
    data.set_epoch(2)
    items = [data[i] for i in range(len(data))]
    again = AugmentedWindows(base, config, seed=3)
    again.set_epoch(2)
    assert all(torch.equal(a["relative_pose"], again[i]["relative_pose"]) for i, a in enumerate(items))
    kinds = set()
    for i, item in enumerate(items):  # each item's targets follow exactly the transforms its frames show
        reversed_ = int(item["rgbd"][0, 0, 0, 0]) == 2
        mirrored = int(item["rgbd"][0, 2, 0, 0]) == 1
        kinds.add((reversed_, mirrored))
        expected = base[i]["relative_pose"]
        if reversed_:
            expected = invert_targets(expected.flip(0))
        if mirrored:
            expected = mirror_targets(expected)
        torch.testing.assert_close(item["relative_pose"], expected, atol=1e-6, rtol=0)
    assert len(kinds) == 4  # plain, reversed, mirrored and both all occur
    data.set_epoch(3)
    assert any(not torch.equal(a["relative_pose"], data[i]["relative_pose"]) for i, a in enumerate(items))
    off = AugmentedWindows(base, AugmentConfig(), seed=3)
    assert all(torch.equal(off[i]["relative_pose"], base[i]["relative_pose"]) for i in range(len(base)))


def test_statistics_of_reversed_and_mirrored_motion_are_centred(many_targets: np.ndarray) -> None:
    forward = many_targets
    plain_mean, _ = target_statistics(forward, 1000.0)
    seen, weights = augmented_target_distribution(forward, AugmentConfig(reverse=0.5, mirror=0.5))
    assert len(seen) == 4 * len(forward) and np.isclose(weights.sum(), len(forward))
    mean, std = target_statistics(seen, 1000.0, weights)
    # mirroring makes sideways translation and the y/z rotation components exactly symmetric
    assert abs(mean[0]) < 1e-6 and abs(mean[4]) < 1e-9 and abs(mean[5]) < 1e-9
    # reversal makes the mean motion the identity up to the (small) rotation of each step
    assert float(mean[:3].norm()) < 0.1 * float(plain_mean[:3].norm()) + 1e-6
    assert abs(float(mean[3])) < 1e-9 and torch.all(std > 0)
    with pytest.raises(ValueError, match="reverse"):
        AugmentConfig(reverse=1.5)
