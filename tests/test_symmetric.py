"""Time-symmetric inference: it cancels what a regressor reads from appearance alone, returns the exact pose
for a consistent model, and streaming equals window inference."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from endovo.models.endovo_net import EndoVO, StreamingEndoVO, pairs_from_frames
from endovo.models.pose_ops import invert_poses
from endovo.models.symmetric import TimeSymmetric, average_poses, swap_pairs, symmetric_estimate
from endovo.predict import predict_relative_poses

TINY = dict(stem_channels=(8, 16), inception_widths=((8, 8, 8, 4, 4, 4),) * 3, lstm_hidden=16)


def random_poses(n: int, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    q = np.concatenate([rng.normal(scale=0.1, size=(n, 3)), np.ones((n, 1))], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return torch.from_numpy(np.concatenate([rng.normal(size=(n, 3)), q], axis=1))


def test_swap_pairs_exchanges_the_two_frames() -> None:
    pairs = torch.arange(8.0).view(1, 1, 8, 1, 1).expand(2, 3, 8, 4, 5)
    assert swap_pairs(pairs)[0, 0, :, 0, 0].tolist() == [4, 5, 6, 7, 0, 1, 2, 3]
    assert torch.equal(swap_pairs(swap_pairs(pairs)), pairs)


def test_a_consistent_estimate_is_returned_exactly() -> None:
    poses = random_poses(6)
    torch.testing.assert_close(symmetric_estimate(poses, invert_poses(poses)), poses, atol=1e-12, rtol=0)
    torch.testing.assert_close(average_poses(poses, poses), poses, atol=1e-12, rtol=0)
    flipped = poses.clone()
    flipped[:, 3:] *= -1  # -q is the same rotation: the mean must not collapse
    torch.testing.assert_close(average_poses(poses, flipped), poses, atol=1e-12, rtol=0)


class AppearanceBiased(nn.Module):
    """Sideways translation = the brightness change between the frames (the motion) plus the mean brightness
    of both (the appearance), the way a regressor picks up a shortcut; no rotation."""

    def forward(self, pairs: torch.Tensor, state: None = None) -> tuple[torch.Tensor, None]:
        first, second = pairs[:, :, :4].mean(dim=(2, 3, 4)), pairs[:, :, 4:].mean(dim=(2, 3, 4))
        poses = torch.zeros(*pairs.shape[:2], 7, dtype=pairs.dtype)
        poses[..., 0] = (second - first) + 0.5 * (first + second)
        poses[..., 6] = 1.0
        return poses, None


def test_the_appearance_term_cancels() -> None:
    frames = torch.linspace(0.2, 0.6, 5).view(1, 5, 1, 1, 1).expand(1, 5, 4, 3, 3)
    pairs = pairs_from_frames(frames)
    plain = AppearanceBiased()(pairs)[0][..., 0]
    symmetric = TimeSymmetric(AppearanceBiased())(pairs)[0][..., 0]
    change = frames[:, 1:, 0, 0, 0] - frames[:, :-1, 0, 0, 0]
    assert torch.all(plain - change > 0.1)  # the plain estimate drifts
    torch.testing.assert_close(symmetric, change, atol=1e-6, rtol=0)


def test_streaming_equals_window_inference_and_predict_uses_it() -> None:
    torch.manual_seed(0)
    model = EndoVO(**TINY).eval()
    frames = torch.rand(1, 7, 4, 32, 32)
    with torch.inference_mode():
        window, _ = TimeSymmetric(model)(pairs_from_frames(frames))
    stream = StreamingEndoVO(TimeSymmetric(model))
    streamed = [stream.feed(frames[0, k]) for k in range(7)]
    assert streamed[0] is None
    torch.testing.assert_close(torch.stack(streamed[1:]), window[0], atol=1e-5, rtol=1e-4)
    rgbd = (frames[0] * 255).to(torch.uint8).numpy()
    mean = torch.zeros(4)
    plain = predict_relative_poses(model, rgbd, mean, 1000.0, reset_every=None).relative_poses
    both = predict_relative_poses(model, rgbd, mean, 1000.0, reset_every=None, time_symmetric=True).relative_poses
    assert plain.shape == both.shape == (6, 4, 4) and not np.allclose(plain, both)
