"""SequenceWindows on real sequence folders: windows, targets, content, resizing, decode-once and the disk cache."""

from __future__ import annotations

import dataclasses
import pickle
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from torch.utils.data import DataLoader

from endovo.camera import CameraModel
from endovo.data.format import decode_rgb, read_meta, read_sequence, write_sequence
from endovo.data.sequence import ArrayFrames, FrameStore, Sequence
from endovo.data.torch_dataset import SequenceWindows, relative_pose_targets
from endovo.geometry import (
    chain_relative_poses,
    poses_from_translations_quaternions,
    relative_poses,
)

LENGTHS = (8, 6)


class CountingFrames:
    """A FrameStore that counts how often each frame is decoded."""

    def __init__(self, inner: FrameStore) -> None:
        self.inner = inner
        self.calls: Counter[int] = Counter()

    def __len__(self) -> int:
        return len(self.inner)

    def __getitem__(self, index: int) -> np.ndarray:
        self.calls[index] += 1
        return self.inner[index]


def smooth_poses(n: int, phase: float = 0.0) -> np.ndarray:
    """A smooth forward motion with a slow wobble in rotation, camera-to-world."""
    k = np.arange(n, dtype=np.float64)
    translations = np.stack([0.002 * k, 0.001 * np.sin(0.5 * k + phase), 0.004 * k], axis=1)
    rotvecs = np.stack([0.05 * np.sin(0.3 * k + phase), 0.04 * k, 0.02 * k + phase], axis=1)
    return poses_from_translations_quaternions(translations, Rotation.from_rotvec(rotvecs).as_quat())


def make_sequence(name: str, n: int, height: int, width: int, seed: int) -> Sequence:
    rng = np.random.default_rng(seed)
    camera = CameraModel(width=width, height=height, fx=30, fy=30, cx=(width - 1) / 2, cy=(height - 1) / 2)
    return Sequence(
        name=name,
        camera=camera,
        timestamps=np.arange(n) / 30.0,
        poses_wc=smooth_poses(n, phase=0.1 * seed),
        rgb=ArrayFrames([rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(n)]),
        depth=ArrayFrames([rng.uniform(0.01, 0.1, (height, width)).astype(np.float32) for _ in range(n)]),
    )


@pytest.fixture
def written(tmp_path: Path) -> tuple[list[Path], list[Sequence]]:
    """Two sequences of 24x32 frames written in our format, with their in-memory originals."""
    originals = [make_sequence(f"seq{i}", n, 24, 32, seed=i) for i, n in enumerate(LENGTHS)]
    paths = [write_sequence(s, tmp_path / "data" / s.name) for s in originals]
    return paths, originals


def counted(paths: list[Path]) -> tuple[list[Sequence], list[CountingFrames]]:
    sequences = [read_sequence(p) for p in paths]
    stores = [CountingFrames(s.rgb) for s in sequences]
    return [dataclasses.replace(s, rgb=c) for s, c in zip(sequences, stores)], stores


def assert_items_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], torch.Tensor):
            assert a[key].dtype == b[key].dtype and torch.equal(a[key], b[key]), key
        else:
            assert a[key] == b[key], key


def test_relative_pose_is_expressed_in_the_previous_camera_frame() -> None:
    # camera rotated 90 degrees about z, moving +1 cm along world x per frame: in camera coordinates
    # (R^T t) that is -1 cm along the camera's y axis, with no rotation
    n = 4
    quaternions = np.tile(Rotation.from_euler("z", 90, degrees=True).as_quat(), (n, 1))
    translations = np.stack([0.01 * np.arange(n), np.zeros(n), np.zeros(n)], axis=1)
    poses = poses_from_translations_quaternions(translations, quaternions)
    expected = np.tile([0.0, -0.01, 0.0, 0.0, 0.0, 0.0, 1.0], (n - 1, 1))
    np.testing.assert_allclose(relative_pose_targets(poses), expected, atol=1e-12)

    camera = CameraModel(width=32, height=24, fx=30, fy=30, cx=15.5, cy=11.5)
    frames = ArrayFrames([np.zeros((24, 32, 3), np.uint8)] * n)
    sequence = Sequence("rotated", camera, np.arange(n) / 30.0, poses, frames)
    item = SequenceWindows([sequence], window=3)[1]
    np.testing.assert_allclose(item["relative_pose"].numpy(), expected[:2], atol=1e-7)


def test_targets_chain_back_to_the_absolute_poses(written) -> None:
    paths, originals = written
    for sequence in originals:
        targets = relative_pose_targets(sequence.poses_wc)
        assert targets.shape == (len(sequence) - 1, 7)
        q = targets[:, 3:]
        assert np.all(q[:, 3] >= 0) and np.allclose(np.linalg.norm(q, axis=1), 1.0)
        relatives = poses_from_translations_quaternions(targets[:, :3], q)
        np.testing.assert_allclose(relatives, relative_poses(sequence.poses_wc), atol=1e-12)
        chained = chain_relative_poses(sequence.poses_wc[0], relatives)
        np.testing.assert_allclose(chained, sequence.poses_wc, atol=1e-6)

    # the float32 targets of one window spanning a whole sequence chain back just as well
    item = SequenceWindows(paths[:1], window=LENGTHS[0])[0]
    rel = item["relative_pose"].double().numpy()
    chained = chain_relative_poses(
        item["poses_wc"][0].numpy(), poses_from_translations_quaternions(rel[:, :3], rel[:, 3:])
    )
    np.testing.assert_allclose(chained, originals[0].poses_wc, atol=1e-6)


@pytest.mark.parametrize("window, stride", [(2, 1), (3, 1), (3, 2), (7, 1)])
def test_windows_never_cross_sequences(written, window: int, stride: int) -> None:
    paths, originals = written
    dataset = SequenceWindows(paths, window=window, stride=stride)
    expected = [(s, start) for s, n in enumerate(LENGTHS) for start in range(0, n - window + 1, stride)]
    assert len(dataset) == len(expected)
    assert len(dataset) == sum(max(0, (n - window) // stride + 1) for n in LENGTHS)
    for index, (seq, start) in enumerate(expected):
        item = dataset[index]
        assert (item["sequence"], item["start"]) == (seq, start)
        poses = originals[seq].poses_wc[start : start + window]
        np.testing.assert_allclose(item["poses_wc"].numpy(), poses, atol=1e-9)
    with pytest.raises(IndexError):
        dataset[len(dataset)]


def test_item_shapes_dtypes_and_content(written) -> None:
    paths, originals = written
    dataset = SequenceWindows(paths, window=3, with_depth=True)
    item = dataset[len(dataset) - 1]  # last window of the second sequence
    seq, start = item["sequence"], item["start"]
    assert (seq, start) == (1, LENGTHS[1] - 3)
    assert item["rgb"].dtype == torch.uint8 and item["rgb"].shape == (3, 3, 24, 32)
    assert item["relative_pose"].dtype == torch.float32 and item["relative_pose"].shape == (2, 7)
    assert item["poses_wc"].dtype == torch.float64 and item["poses_wc"].shape == (3, 4, 4)
    assert item["timestamps"].dtype == torch.float64 and item["timestamps"].shape == (3,)
    assert item["depth"].dtype == torch.float32 and item["depth"].shape == (3, 24, 32)

    for t in range(3):
        frame = start + t
        from_file = decode_rgb(paths[seq] / "rgb" / f"{frame:06d}.png")
        assert np.array_equal(item["rgb"][t].permute(1, 2, 0).numpy(), from_file)
        assert np.array_equal(from_file, originals[seq].rgb[frame])
        # 16-bit PNG depth is quantised to 1 / 20000 m
        np.testing.assert_allclose(item["depth"][t].numpy(), originals[seq].depth[frame], atol=0.51 / 20000)
    np.testing.assert_array_equal(item["timestamps"].numpy(), read_sequence(paths[seq]).timestamps[start : start + 3])
    np.testing.assert_allclose(item["timestamps"].numpy(), originals[seq].timestamps[start : start + 3], atol=1e-9)
    expected = relative_pose_targets(originals[seq].poses_wc)[start : start + 2]
    np.testing.assert_allclose(item["relative_pose"].numpy(), expected, atol=1e-7)

    q = np.concatenate([dataset[i]["relative_pose"][:, 3:].numpy() for i in range(len(dataset))])
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)

    assert "depth" not in SequenceWindows(paths, window=3)[0]


def test_image_size_resizes_rgb_with_area_and_depth_with_nearest(written) -> None:
    paths, originals = written
    item = SequenceWindows(paths, window=2, image_size=(12, 16), with_depth=True)[3]
    assert item["rgb"].shape == (2, 3, 12, 16) and item["depth"].shape == (2, 12, 16)
    depth_store = read_sequence(paths[0]).depth
    for t in range(2):
        expected_rgb = cv2.resize(originals[0].rgb[3 + t], (16, 12), interpolation=cv2.INTER_AREA)
        assert np.array_equal(item["rgb"][t].permute(1, 2, 0).numpy(), expected_rgb)
        expected_depth = cv2.resize(depth_store[3 + t], (16, 12), interpolation=cv2.INTER_NEAREST)
        assert np.array_equal(item["depth"][t].numpy(), expected_depth)


def test_mismatched_sizes_need_image_size(written, tmp_path: Path) -> None:
    paths, _ = written
    small = write_sequence(make_sequence("small", 5, 20, 28, seed=7), tmp_path / "data" / "small")
    with pytest.raises(ValueError, match=r"'seq0'.*'small'.*image_size"):
        SequenceWindows([paths[0], small])
    dataset = SequenceWindows([paths[0], small], window=2, image_size=(20, 28))
    batches = list(DataLoader(dataset, batch_size=len(dataset)))
    assert batches[0]["rgb"].shape == (LENGTHS[0] - 1 + 4, 2, 3, 20, 28)


def test_invalid_arguments_are_rejected(written) -> None:
    paths, _ = written
    with pytest.raises(ValueError, match="window"):
        SequenceWindows(paths, window=1)
    with pytest.raises(ValueError, match="stride"):
        SequenceWindows(paths, stride=0)
    with pytest.raises(ValueError, match="image_size"):
        SequenceWindows(paths, image_size=(0, 16))


def test_each_frame_is_decoded_once_lazily(written) -> None:
    paths, _ = written
    sequences, stores = counted(paths)
    dataset = SequenceWindows(sequences, window=3)
    assert all(not s.calls for s in stores)  # construction decodes nothing
    dataset[0]
    assert stores[0].calls == Counter(range(LENGTHS[0])) and not stores[1].calls
    for _ in range(2):
        for i in range(len(dataset)):
            dataset[i]
    for store, n in zip(stores, LENGTHS):
        assert store.calls == Counter(range(n))


def test_preload_decodes_everything_up_front(written) -> None:
    paths, _ = written
    sequences, stores = counted(paths)
    dataset = SequenceWindows(sequences, window=2)
    dataset.preload(progress=False)
    for store, n in zip(stores, LENGTHS):
        assert store.calls == Counter(range(n))
    for i in range(len(dataset)):
        dataset[i]
    dataset.preload(progress=False)
    for store, n in zip(stores, LENGTHS):
        assert store.calls == Counter(range(n))


def test_disk_cache_is_reused_and_rebuilt_when_stale(written, tmp_path: Path) -> None:
    paths, _ = written
    cache = tmp_path / "cache"
    sequences, stores = counted(paths)
    first = SequenceWindows(sequences, window=2, image_size=(12, 16), cache_dir=cache, with_depth=True)
    first.preload(progress=False)
    digests = [read_meta(p)["content_digest"] for p in paths]
    files = sorted(f.name for f in cache.iterdir())
    assert len(files) == 4 and all(any(d in f for d in digests) for f in files)
    assert all("12x16" in f and f.endswith(".npy") for f in files)
    assert not [f for f in cache.iterdir() if f.name.startswith(".")]  # no temp files left behind

    sequences, stores = counted(paths)
    second = SequenceWindows(sequences, window=2, image_size=(12, 16), cache_dir=cache, with_depth=True)
    for i in range(len(second)):
        assert_items_equal(first[i], second[i])
    assert all(not s.calls for s in stores)  # read from the .npy files, never decoded
    assert isinstance(second.frames(0), np.memmap)

    # a cache file of the wrong shape (another image size, a truncated write) is rebuilt; the stale file is
    # swapped in atomically, as the dataset does, so the memory maps of `first` keep the old contents
    expected = [first[i]["rgb"] for i in range(len(first))]
    rgb_file = next(cache.glob(f"{digests[0]}-rgb-*"))
    stale = cache / "stale.npy"
    np.save(stale, np.zeros((3, 12, 16, 3), np.uint8))
    stale.replace(rgb_file)
    sequences, stores = counted(paths)
    third = SequenceWindows(sequences, window=2, image_size=(12, 16), cache_dir=cache)
    for i in range(len(third)):
        assert torch.equal(third[i]["rgb"], expected[i])
    assert stores[0].calls == Counter(range(LENGTHS[0])) and not stores[1].calls
    assert np.load(rgb_file).shape == (LENGTHS[0], 12, 16, 3)

    # another image size gets its own files
    SequenceWindows(paths, window=2, cache_dir=cache).preload(progress=False)
    assert len(list(cache.glob("*-rgb-24x32-*.npy"))) == 2


def test_in_memory_sequences_are_not_cached_on_disk(tmp_path: Path) -> None:
    sequence = make_sequence("memory", 4, 24, 32, seed=3)
    dataset = SequenceWindows([sequence], cache_dir=tmp_path / "cache")
    assert np.array_equal(dataset[0]["rgb"][0].permute(1, 2, 0).numpy(), sequence.rgb[0])
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())


@pytest.mark.parametrize("cached", [False, True])
def test_pickled_dataset_yields_the_same_items(written, tmp_path: Path, cached: bool) -> None:
    paths, _ = written
    cache_dir = tmp_path / "cache" if cached else None
    dataset = SequenceWindows(paths, window=3, cache_dir=cache_dir, with_depth=True)
    untouched = pickle.loads(pickle.dumps(dataset))
    dataset.preload(progress=False)
    loaded = pickle.loads(pickle.dumps(dataset))
    for i in range(len(dataset)):
        assert_items_equal(dataset[i], untouched[i])
        assert_items_equal(dataset[i], loaded[i])
    if cached:
        assert isinstance(loaded.frames(1), np.memmap)


def test_preloaded_dataset_of_read_sequences_pickles(written) -> None:
    # sequences from read_sequence hold decoder closures; once decoded, the dataset no longer needs them
    paths, _ = written
    dataset = SequenceWindows([read_sequence(p) for p in paths], window=2, with_depth=True)
    with pytest.raises((AttributeError, pickle.PicklingError)):
        pickle.dumps(dataset)
    dataset.preload(progress=False)
    loaded = pickle.loads(pickle.dumps(dataset))
    for i in range(len(dataset)):
        assert_items_equal(dataset[i], loaded[i])


@pytest.mark.parametrize("context", [None, "spawn"])
def test_dataloader_workers_yield_the_same_batches(written, tmp_path: Path, context: str | None) -> None:
    paths, _ = written
    dataset = SequenceWindows(paths, window=3, image_size=(12, 16), cache_dir=tmp_path / "cache", with_depth=True)
    serial = list(DataLoader(dataset, batch_size=3, num_workers=0))
    parallel = list(DataLoader(dataset, batch_size=3, num_workers=2, multiprocessing_context=context))
    assert len(serial) == len(parallel) == -(-len(dataset) // 3)
    for a, b in zip(serial, parallel):
        assert_items_equal(a, b)
    assert serial[0]["rgb"].shape == (3, 3, 3, 12, 16) and serial[0]["rgb"].dtype == torch.uint8
    assert serial[0]["relative_pose"].shape == (3, 2, 7)
    assert torch.equal(torch.cat([b["sequence"] for b in serial]), torch.tensor([0] * 6 + [1] * 4))
