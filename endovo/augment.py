"""Training-time augmentations of RGB-D windows whose pose targets stay exact: time reversal and mirroring.

Why: a pose regressor that is unsure of a pair falls back towards the training set's mean motion, and that
mean is not the identity (a capsule mostly advances), so chained over a trajectory the fallback becomes a
straight-line drift. Playing a window backwards is a real window of the same scene whose targets are the
inverse poses; with probability 1/2 the training distribution of motion becomes symmetric, its mean the
identity, and an unsure model then predicts "no motion" instead of "the usual motion". Mirroring the images
left to right is the same scene seen through a mirrored camera; its targets are the mirrored poses, which
makes sideways motion symmetric too.

Targets are relative poses (..., 7) = translation (3) and unit quaternion x, y, z, w (4) of T_k,k+1, as the
datasets yield them (`endovo.data.torch_dataset.relative_pose_targets`). Written by hand because these are
two small closed forms on the project's own target layout (endovo.models.pose_ops).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from endovo.models.pose_ops import invert_poses

# Mirroring the image (x -> -x in the camera frame) conjugates every pose by S = diag(-1, 1, 1):
# t -> S t, and a rotation about axis n by angle a becomes one about -S n by a, i.e. q -> (qx, -qy, -qz, qw).
MIRROR_TRANSLATION = (-1.0, 1.0, 1.0)
MIRROR_QUATERNION = (1.0, -1.0, -1.0, 1.0)


@dataclass(frozen=True)
class AugmentConfig:
    """Per-window probabilities of each augmentation (0 = off). Draws are independent."""

    reverse: float = 0.0
    mirror: float = 0.0

    def __post_init__(self) -> None:
        for name in ("reverse", "mirror"):
            p = float(getattr(self, name))
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"augmentation probability {name} must be in [0, 1], got {p}")
            object.__setattr__(self, name, p)

    @property
    def active(self) -> bool:
        return self.reverse > 0 or self.mirror > 0


def invert_targets(targets: torch.Tensor) -> torch.Tensor:
    """Inverse relative poses (..., 7) (`pose_ops.invert_poses`): the targets of a pair played backwards."""
    return invert_poses(targets)


def mirror_targets(targets: torch.Tensor) -> torch.Tensor:
    """The relative poses (..., 7) seen through a left-right mirrored camera."""
    sign = torch.tensor(MIRROR_TRANSLATION + MIRROR_QUATERNION, dtype=targets.dtype, device=targets.device)
    return targets * sign


def reverse_window(frames: torch.Tensor, targets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A window played backwards: frames (T, ...) in reverse order; pair j of the reversed window is forward
    pair T-2-j seen from its second frame, so its target is that pair's inverse."""
    return frames.flip(0), invert_targets(targets.flip(0))


def mirror_window(frames: torch.Tensor, targets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every frame (T, C, H, W) flipped left to right, with the mirrored targets."""
    return frames.flip(-1), mirror_targets(targets)


class AugmentedWindows(Dataset):
    """A window dataset (items with `rgbd` (T, 4, H, W) and `relative_pose` (T-1, 7)) with random reversal and
    mirroring. The draws depend on (seed, epoch, index) only, so that a resumed run and every DDP rank see the
    same augmented items; call `set_epoch` before each epoch."""

    def __init__(self, base: Dataset, config: AugmentConfig, seed: int = 0) -> None:
        self.base = base
        self.config = config
        self.seed = int(seed)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.base)  # type: ignore[arg-type]

    def __getitem__(self, index: int) -> dict[str, Any]:
        item = dict(self.base[index])
        draws = np.random.default_rng([self.seed, self.epoch, int(index)]).random(2)
        frames, targets = item["rgbd"], item["relative_pose"]
        if draws[0] < self.config.reverse:
            frames, targets = reverse_window(frames, targets)
        if draws[1] < self.config.mirror:
            frames, targets = mirror_window(frames, targets)
        item["rgbd"], item["relative_pose"] = frames.contiguous(), targets.contiguous()
        return item


def augmented_target_distribution(targets: np.ndarray, config: AugmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """The targets (M, 7) as training sees them under `config`: every target in each of its four variants
    (plain, reversed, mirrored, both) with that variant's probability as weight; (targets (K, 7), weights (K,)).
    What the pose regressor's standardisation statistics are computed from."""
    plain = torch.from_numpy(np.asarray(targets, dtype=np.float64))
    variants = [(plain, (1 - config.reverse) * (1 - config.mirror))]
    if config.reverse > 0:
        variants.append((invert_targets(plain), config.reverse * (1 - config.mirror)))
    if config.mirror > 0:
        variants.append((mirror_targets(plain), (1 - config.reverse) * config.mirror))
    if config.reverse > 0 and config.mirror > 0:
        variants.append((mirror_targets(invert_targets(plain)), config.reverse * config.mirror))
    kept = [(v, w) for v, w in variants if w > 0]
    stacked = np.concatenate([v.numpy() for v, _ in kept])
    weights = np.concatenate([np.full(len(v), w) for v, w in kept])
    return stacked, weights
