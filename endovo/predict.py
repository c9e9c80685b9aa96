"""Trajectories from a trained pose regressor: run it over a whole sequence and chain its relative poses.

The model sees the same input as in training (`network_input`: uint8 RGB-D frames minus the training mean,
stacked into pairs). EndoVO was trained on windows of T frames that start from a zero LSTM state, so by default
the state is reset every `reset_every` pairs (the training window's length); `reset_every=None` carries the
state through the whole sequence (pure streaming). Both are causal: pose k+1 depends on frames <= k+1 only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from endovo.geometry import chain_relative_poses, poses_from_translations_quaternions
from endovo.models.symmetric import TimeSymmetric
from endovo.preprocess import network_input
from endovo.trajectory import Trajectory


@dataclass(frozen=True)
class Prediction:
    """Relative poses (N-1, 4, 4) in metres, and the wall time per frame spent in the network."""

    relative_poses: np.ndarray
    seconds_per_frame: float


def predict_relative_poses(
    model: nn.Module,
    rgbd: np.ndarray,
    mean: torch.Tensor,
    translation_scale: float,
    reset_every: int | None = None,
    chunk: int = 64,
    time_symmetric: bool = False,
    windows_per_batch: int = 32,
) -> Prediction:
    """(N, 4, H, W) uint8 RGB-D frames of one sequence -> the model's N-1 relative poses T_k,k+1.

    The network regresses translation in `translation_scale` units per metre (checkpoints store it).
    `time_symmetric` averages each pair's pose with the inverse of the swapped pair's (models/symmetric.py).
    With `reset_every`, the windows start from a zero state and do not depend on each other, so they run
    `windows_per_batch` at a time (the same poses as one after another, a test; several times faster).
    """
    if rgbd.ndim != 4 or rgbd.shape[1] != 4 or rgbd.shape[0] < 2:
        raise ValueError(f"expected (N >= 2, 4, H, W) RGB-D frames, got {rgbd.shape}")
    if reset_every is not None and reset_every < 1:
        raise ValueError(f"reset_every must be a positive number of pairs or None, got {reset_every}")
    device = next(model.parameters()).device
    model = TimeSymmetric(model) if time_symmetric else model
    model.eval()
    started = time.perf_counter()
    with torch.inference_mode():
        if reset_every is None:
            out = _carried_state(model, rgbd, mean, chunk, device)
        else:
            out = _independent_windows(model, rgbd, mean, reset_every, windows_per_batch, device)
    seconds = time.perf_counter() - started
    relatives = poses_from_translations_quaternions(out[:, :3] / translation_scale, out[:, 3:])
    return Prediction(relatives, seconds / max(rgbd.shape[0] - 1, 1))


def _carried_state(
    model: nn.Module, rgbd: np.ndarray, mean: torch.Tensor, chunk: int, device: torch.device
) -> np.ndarray:
    """Poses (N-1, 7) with the recurrent state carried through the sequence, `chunk` pairs per call."""
    outputs, state = [], None
    for start in range(0, rgbd.shape[0] - 1, chunk):
        frames = torch.from_numpy(np.array(rgbd[start : start + chunk + 1]))[None].to(device)
        poses, state = model(network_input(frames, mean), state)
        outputs.append(poses[0].double().cpu())
    return torch.cat(outputs).numpy()


def _independent_windows(
    model: nn.Module,
    rgbd: np.ndarray,
    mean: torch.Tensor,
    pairs_per_window: int,
    windows_per_batch: int,
    device: torch.device,
) -> np.ndarray:
    """Poses (N-1, 7) from windows of `pairs_per_window` pairs, each from a zero state, batched."""
    n_pairs = rgbd.shape[0] - 1
    full = n_pairs // pairs_per_window
    outputs = []
    for first in range(0, full, windows_per_batch):
        starts = range(
            first * pairs_per_window, min(first + windows_per_batch, full) * pairs_per_window, pairs_per_window
        )
        frames = np.stack([rgbd[s : s + pairs_per_window + 1] for s in starts])
        poses, _ = model(network_input(torch.from_numpy(frames).to(device), mean))
        outputs.append(poses.reshape(-1, 7).double().cpu())
    if full * pairs_per_window < n_pairs:  # the last, shorter window
        frames = torch.from_numpy(np.array(rgbd[full * pairs_per_window :]))[None].to(device)
        outputs.append(model(network_input(frames, mean))[0][0].double().cpu())
    return torch.cat(outputs).numpy()


def trajectory_from_relatives(
    timestamps: np.ndarray, first_pose_wc: np.ndarray, relatives: np.ndarray, info: dict | None = None
) -> Trajectory:
    """Chain N-1 relative poses from the ground truth's first pose into a camera-to-world trajectory.

    Starting at the first ground-truth pose puts the estimate in the ground truth's world frame, so learned
    and trivial methods can be scored without any alignment."""
    if len(relatives) != len(timestamps) - 1:
        raise ValueError(f"{len(relatives)} relative poses for {len(timestamps)} timestamps (need N-1)")
    return Trajectory(timestamps, chain_relative_poses(first_pose_wc, relatives), dict(info or {}))
