"""Relative poses as (..., 7) tensors [tx, ty, tz, qx, qy, qz, qw]: rotation, inversion and chaining in torch.

`endovo.geometry` does the same on numpy 4x4 matrices for evaluation; the training loss and the augmentations
need it differentiable and batched on the (..., 7) layout the network regresses, which no library offers in
that form, so these few closed forms are written here (tests compare them with endovo.geometry).
"""

from __future__ import annotations

import torch


def quaternion_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """v (..., 3) rotated by unit quaternions q (..., 4) x, y, z, w."""
    u, w = q[..., :3], q[..., 3:]
    uv = torch.linalg.cross(u, v, dim=-1)
    return v + 2.0 * (w * uv + torch.linalg.cross(u, uv, dim=-1))


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of (..., 4) x, y, z, w quaternions (rotation b first, then a)."""
    va, wa = a[..., :3], a[..., 3:]
    vb, wb = b[..., :3], b[..., 3:]
    vector = wa * vb + wb * va + torch.linalg.cross(va, vb, dim=-1)
    scalar = wa * wb - (va * vb).sum(dim=-1, keepdim=True)
    return torch.cat([vector, scalar], dim=-1)


def invert_poses(poses: torch.Tensor) -> torch.Tensor:
    """Inverse relative poses (..., 7): T^-1 = (-R^T t, conj(q)); w keeps its sign, so w >= 0 stays canonical."""
    t, q = poses[..., :3], poses[..., 3:]
    conj = torch.cat([-q[..., :3], q[..., 3:]], dim=-1)
    return torch.cat([-quaternion_rotate(conj, t), conj], dim=-1)


def chain_poses(relatives: torch.Tensor) -> torch.Tensor:
    """Relative poses (..., S, 7) of consecutive pairs T_k,k+1 -> the poses T_0,k+1 (..., S, 7) of every
    frame of the window in its first frame: what the pairs add up to, and so what drift is made of."""
    t_acc = torch.zeros_like(relatives[..., 0, :3])
    q_acc = torch.zeros_like(relatives[..., 0, 3:])
    q_acc[..., 3] = 1.0
    chained = []
    for k in range(relatives.shape[-2]):
        t_acc = t_acc + quaternion_rotate(q_acc, relatives[..., k, :3])
        q_acc = quaternion_multiply(q_acc, relatives[..., k, 3:])
        chained.append(torch.cat([t_acc, q_acc], dim=-1))
    return torch.stack(chained, dim=-2)
