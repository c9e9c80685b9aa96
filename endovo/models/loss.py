"""Deep EndoVO's pose loss (paper eq. "loss"): loss = ||x_hat - x||_2 + beta * ||q_hat - q||_2.

Euclidean norms (not squared) of the translation error and of the quaternion error, each averaged over every
sample and time step. Quaternions are x, y, z, w; the predicted one is normalised to unit norm, and both are
canonicalised to w >= 0 before the difference, so that q and -q (the same rotation) give the same loss.

On beta the paper says (after Kendall et al., PoseNet) that "the optimal beta is given by the ratio between
the loss values of predicted positions and orientations at the end of training": `estimate_beta` computes that
ratio, loss_t / loss_q, i.e. the beta that makes the two weighted terms equal. How it is applied (a fixed value,
one re-estimate after a first run, a sweep) is decided by the training code, not here.
"""

from __future__ import annotations

import math

import torch

from endovo.models.pose_head import normalize_quaternion
from endovo.models.pose_ops import chain_poses


def canonicalize_quaternion(q: torch.Tensor) -> torch.Tensor:
    """Flip quaternions (..., 4) x, y, z, w with w < 0, so that q and -q map to the same w >= 0 form.
    (w == 0 exactly is left as is: such a q and -q stay distinct, a measure-zero case.)"""
    if q.shape[-1] != 4:
        raise ValueError(f"canonicalize_quaternion expects (..., 4) x, y, z, w quaternions, got {tuple(q.shape)}")
    return torch.where(q[..., 3:4] < 0, -q, q)


def pose_loss(pred: torch.Tensor, target: torch.Tensor, beta: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(total, loss_t, loss_q) for (..., 7) poses [tx, ty, tz, qx, qy, qz, qw].

    loss_t = mean ||t_hat - t||_2, loss_q = mean ||canon(q_hat / |q_hat|) - canon(q)||_2, total = loss_t +
    beta * loss_q; the means run over all leading dimensions (samples and time steps). The target quaternion is
    taken as given (unit norm expected), only canonicalised.
    """
    if pred.shape != target.shape or pred.shape[-1] != 7:
        raise ValueError(
            f"pose_loss expects pred and target of the same shape (..., 7), got {tuple(pred.shape)} and "
            f"{tuple(target.shape)}"
        )
    if not math.isfinite(float(beta)) or beta < 0:
        raise ValueError(f"pose_loss: beta must be a finite non-negative number, got {beta!r}")
    loss_t = torch.linalg.vector_norm(pred[..., :3] - target[..., :3], dim=-1).mean()
    q_pred = canonicalize_quaternion(normalize_quaternion(pred[..., 3:]))
    q_true = canonicalize_quaternion(target[..., 3:])
    loss_q = torch.linalg.vector_norm(q_pred - q_true, dim=-1).mean()
    return loss_t + beta * loss_q, loss_t, loss_q


def window_loss(
    pred: torch.Tensor, target: torch.Tensor, beta: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """`pose_loss` of the chained motion: pairs (B, S, 7) of a window are chained into the poses of every frame
    in the window's first frame (pose_ops.chain_poses) and compared there, averaged over the S chained poses.

    The per-pair loss does not see errors that add up (a small bias in every pair); this term does, since
    that sum is what a trajectory drifts by. The predicted quaternions are normalised before chaining."""
    if pred.shape != target.shape or pred.dim() < 2 or pred.shape[-1] != 7:
        raise ValueError(
            f"window_loss expects pred and target windows (..., S, 7) of one shape, got "
            f"{tuple(pred.shape)} and {tuple(target.shape)}"
        )
    unit = torch.cat([pred[..., :3], normalize_quaternion(pred[..., 3:])], dim=-1)
    return pose_loss(chain_poses(unit), chain_poses(target), beta)


def estimate_beta(loss_t: float | torch.Tensor, loss_q: float | torch.Tensor) -> float:
    """The paper's rule for beta (Kendall et al.): the ratio loss_t / loss_q of the translation and orientation
    losses at the end of training, which weighs the two terms equally. Takes the unweighted loss_t and loss_q
    (as `pose_loss` returns them, e.g. averaged over a validation set)."""
    t, q = float(loss_t), float(loss_q)
    if not (math.isfinite(t) and math.isfinite(q)) or t < 0:
        raise ValueError(f"estimate_beta needs finite losses with loss_t >= 0, got loss_t={t}, loss_q={q}")
    if q <= 0:
        raise ValueError(f"estimate_beta: loss_q must be positive to form loss_t / loss_q, got {q}")
    return t / q
