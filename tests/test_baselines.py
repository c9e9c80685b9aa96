"""CNN pose regressors (torchvision GoogLeNet / ResNet50), the trivial baselines and trajectory prediction."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torchvision.models import resnet50

from baselines.cnn_regressors import adapt_first_conv, googlenet_pose, resnet50_pose
from baselines.trivial import mean_training_motion, trivial_relative_poses
from endovo.data.torch_dataset import relative_pose_targets
from endovo.geometry import chain_relative_poses, poses_from_translations_quaternions
from endovo.models.endovo_net import EndoVO
from endovo.predict import predict_relative_poses, trajectory_from_relatives


@pytest.mark.parametrize("factory", [googlenet_pose, resnet50_pose])
def test_cnn_regressors_take_8_channel_pairs_and_output_unit_quaternions(factory) -> None:
    model = factory(fc_dim=32).eval()
    pairs = torch.randn(2, 3, 8, 64, 64)
    with torch.no_grad():
        poses, state = model(pairs)
    assert poses.shape == (2, 3, 7) and state is None
    assert torch.allclose(poses[..., 3:].norm(dim=-1), torch.ones(2, 3), atol=1e-5)
    # no recurrence: a pair's pose does not depend on the other pairs of its window
    with torch.no_grad():
        alone, _ = model(pairs[:, 1:2])
    assert torch.allclose(alone[:, 0], poses[:, 1], atol=1e-5)


def test_cnn_regressor_starts_near_identity_motion() -> None:
    with torch.no_grad():
        poses, _ = googlenet_pose().eval()(torch.zeros(1, 1, 8, 64, 64))
    assert poses[0, 0, :3].abs().max() < 0.5 and poses[0, 0, 6] > 0.99


def test_first_conv_adaptation_reproduces_the_rgb_response_on_a_static_pair() -> None:
    rgb = torch.randn(16, 3, 7, 7)
    adapted = adapt_first_conv(rgb)
    assert adapted.shape == (16, 8, 7, 7)
    image = torch.rand(1, 3, 20, 20)
    frame = torch.cat([image, torch.rand(1, 1, 20, 20)], dim=1)  # any depth: its filters start at zero
    pair = torch.cat([frame, frame], dim=1)
    assert torch.allclose(torch.nn.functional.conv2d(pair, adapted), torch.nn.functional.conv2d(image, rgb), atol=1e-4)
    with pytest.raises(ValueError, match="RGB first-convolution"):
        adapt_first_conv(torch.randn(16, 4, 7, 7))


def test_local_weights_load_and_adapt_the_first_convolution(tmp_path: Path) -> None:
    reference = resnet50(weights=None)
    path = tmp_path / "resnet50.pth"
    torch.save(reference.state_dict(), path)
    model = resnet50_pose(weights_path=str(path))
    assert torch.allclose(model.backbone.layer1[0].conv1.weight, reference.layer1[0].conv1.weight)
    assert torch.allclose(model.backbone.conv1.weight, adapt_first_conv(reference.conv1.weight))
    with pytest.raises(FileNotFoundError, match="never downloaded"):
        resnet50_pose(weights_path=str(tmp_path / "missing.pth"))


def _trajectory(n: int = 12) -> np.ndarray:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.normal(0, 1e-3, (n, 3)), axis=0)
    angles = np.cumsum(rng.normal(0, 0.02, n))
    q = np.stack([np.zeros(n), np.sin(angles / 2), np.zeros(n), np.cos(angles / 2)], axis=1)
    return poses_from_translations_quaternions(t, q)


def test_trivial_baselines() -> None:
    poses = _trajectory()
    zero = trivial_relative_poses("zero_motion", 5)
    assert zero.shape == (4, 4, 4) and np.allclose(zero, np.eye(4))
    mean = mean_training_motion([relative_pose_targets(poses)])
    constant = trivial_relative_poses("constant_velocity", 5, mean)
    assert np.allclose(constant[:, :3, 3], relative_pose_targets(poses)[:, :3].mean(axis=0))
    with pytest.raises(ValueError, match="mean motion"):
        trivial_relative_poses("constant_velocity", 5)
    with pytest.raises(ValueError, match="unknown trivial baseline"):
        trivial_relative_poses("oracle", 5)


def test_trajectory_from_relatives_starts_at_the_ground_truth_and_reproduces_it() -> None:
    poses = _trajectory()
    relatives = np.linalg.inv(poses[:-1]) @ poses[1:]
    trajectory = trajectory_from_relatives(np.arange(len(poses)) / 30.0, poses[0], relatives)
    assert np.allclose(trajectory.poses_wc, poses, atol=1e-12)
    assert np.allclose(trajectory.poses_wc, chain_relative_poses(poses[0], relatives))


@pytest.mark.parametrize("reset_every", [None, 1, 2, 4])
def test_prediction_equals_the_model_on_whole_windows(reset_every: int | None) -> None:
    """Chunked prediction carries (or resets) the LSTM state exactly like one pass over the same windows;
    independent windows batched two at a time (and a shorter last window) give the same poses."""
    torch.manual_seed(0)
    model = EndoVO(lstm_hidden=16, dropout=0.0).eval()
    rgbd = np.random.default_rng(0).integers(0, 255, (7, 4, 32, 32), dtype=np.uint8)
    mean = torch.full((4,), 0.5)
    got = predict_relative_poses(
        model, rgbd, mean, translation_scale=1000.0, reset_every=reset_every, chunk=4, windows_per_batch=2
    )
    assert got.relative_poses.shape == (6, 4, 4) and got.seconds_per_frame > 0
    frames = torch.from_numpy(rgbd).float()[None] / 255.0 - mean.view(1, 1, 4, 1, 1)
    pairs = torch.cat([frames[:, :-1], frames[:, 1:]], dim=2)
    with torch.no_grad():
        if reset_every is None:
            expected, _ = model(pairs)
        else:
            expected = torch.cat([model(pairs[:, i : i + reset_every])[0] for i in range(0, 6, reset_every)], dim=1)
    expected = expected[0].double().numpy()
    assert np.allclose(got.relative_poses[:, :3, 3], expected[:, :3] / 1000.0, atol=1e-6)
    with pytest.raises(ValueError, match="RGB-D frames"):
        predict_relative_poses(model, rgbd[:1], mean, 1000.0)
