"""Poses, quaternions and their composition: the one place where poses are composed or inverted.

Conventions (docs/architecture.md, "Conventions"): a pose is a 4x4 homogeneous camera-to-world transform T_wc in metres;
quaternions are stored x, y, z, w (TUM order), unit norm, canonicalised to w >= 0; the relative pose of
frame k+1 is expressed in frame k, i.e. T_k,k+1 = inv(T_w,k) @ T_w,k+1.
Rotation conversions go through scipy's Rotation rather than hand-written formulas.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

FloatArray = np.ndarray


def canonicalize_quaternions(quaternions_xyzw: FloatArray) -> FloatArray:
    """Flip the sign of quaternions with w < 0 so that q and -q (the same rotation) compare equal."""
    q = np.asarray(quaternions_xyzw, dtype=np.float64)
    sign = np.where(q[..., 3:4] < 0.0, -1.0, 1.0)
    return q * sign


def rotation_matrices_from_quaternions(quaternions_xyzw: FloatArray) -> FloatArray:
    """(..., 4) x, y, z, w unit quaternions to (..., 3, 3) rotation matrices."""
    q = np.asarray(quaternions_xyzw, dtype=np.float64)
    flat = q.reshape(-1, 4)
    return Rotation.from_quat(flat).as_matrix().reshape(q.shape[:-1] + (3, 3))


def quaternions_from_rotation_matrices(rotations: FloatArray) -> FloatArray:
    """(..., 3, 3) rotation matrices to canonical (w >= 0) x, y, z, w quaternions."""
    r = np.asarray(rotations, dtype=np.float64)
    flat = r.reshape(-1, 3, 3)
    q = Rotation.from_matrix(flat).as_quat()
    return canonicalize_quaternions(q).reshape(r.shape[:-2] + (4,))


def poses_from_translations_quaternions(translations: FloatArray, quaternions_xyzw: FloatArray) -> FloatArray:
    """Build (..., 4, 4) homogeneous poses from (..., 3) translations and (..., 4) quaternions."""
    t = np.asarray(translations, dtype=np.float64)
    poses = np.zeros(t.shape[:-1] + (4, 4))
    poses[..., :3, :3] = rotation_matrices_from_quaternions(quaternions_xyzw)
    poses[..., :3, 3] = t
    poses[..., 3, 3] = 1.0
    return poses


def translations_quaternions_from_poses(poses: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Split (..., 4, 4) poses into (..., 3) translations and canonical (..., 4) quaternions."""
    p = np.asarray(poses, dtype=np.float64)
    return p[..., :3, 3].copy(), quaternions_from_rotation_matrices(p[..., :3, :3])


def invert_poses(poses: FloatArray) -> FloatArray:
    """Inverse of rigid transforms, using R^T rather than a general matrix inverse."""
    p = np.asarray(poses, dtype=np.float64)
    rot_t = np.swapaxes(p[..., :3, :3], -1, -2)
    inverse = np.zeros_like(p)
    inverse[..., :3, :3] = rot_t
    inverse[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, p[..., :3, 3])
    inverse[..., 3, 3] = 1.0
    return inverse


def compose_poses(first: FloatArray, second: FloatArray) -> FloatArray:
    """first @ second for (batches of) homogeneous transforms."""
    return np.matmul(np.asarray(first, dtype=np.float64), np.asarray(second, dtype=np.float64))


def relative_poses(poses_wc: FloatArray) -> FloatArray:
    """Relative poses T_k,k+1 = inv(T_w,k) @ T_w,k+1 between consecutive frames: (N, 4, 4) -> (N-1, 4, 4)."""
    p = np.asarray(poses_wc, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (4, 4):
        raise ValueError(f"expected poses of shape (N, 4, 4), got {p.shape}")
    return compose_poses(invert_poses(p[:-1]), p[1:])


def chain_relative_poses(first_pose_wc: FloatArray, relatives: FloatArray) -> FloatArray:
    """Integrate relative poses T_k,k+1 from a starting camera-to-world pose into a trajectory (N+1, 4, 4)."""
    rel = np.asarray(relatives, dtype=np.float64)
    trajectory = np.empty((rel.shape[0] + 1, 4, 4))
    trajectory[0] = first_pose_wc
    for k in range(rel.shape[0]):  # sequential by nature: each pose depends on the previous one
        trajectory[k + 1] = trajectory[k] @ rel[k]
    return trajectory


def mean_relative_pose(targets: FloatArray) -> FloatArray:
    """Mean of (M, 7) relative poses [t, q x,y,z,w]: the mean translation and the normalised mean of the
    canonicalised quaternions (a good rotation average for the small, clustered rotations of one frame step)."""
    t = np.asarray(targets, dtype=np.float64).reshape(-1, 7)
    if len(t) == 0:
        raise ValueError("mean_relative_pose needs at least one relative pose")
    q = canonicalize_quaternions(t[:, 3:]).mean(axis=0)
    return np.concatenate([t[:, :3].mean(axis=0), q / max(np.linalg.norm(q), 1e-12)])


def rotation_angles_deg(rotations: FloatArray) -> FloatArray:
    """Rotation angle in degrees of each (..., 3, 3) rotation matrix."""
    r = np.asarray(rotations, dtype=np.float64)
    trace = np.trace(r, axis1=-2, axis2=-1)
    return np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def look_at_rotation(forward: FloatArray, up_hint: FloatArray) -> FloatArray:
    """Camera-to-world rotation whose z axis (OpenCV forward) points along `forward`.

    The camera's y axis (OpenCV down) is chosen as close as possible to -up_hint. Works on batches.
    """
    f = np.asarray(forward, dtype=np.float64)
    f = f / np.linalg.norm(f, axis=-1, keepdims=True)
    up = np.broadcast_to(np.asarray(up_hint, dtype=np.float64), f.shape)
    x = np.cross(-up, f)
    x_norm = np.linalg.norm(x, axis=-1, keepdims=True)
    if np.any(x_norm < 1e-9):
        raise ValueError("up_hint is parallel to the viewing direction")
    x = x / x_norm
    y = np.cross(f, x)
    return np.stack([x, y, f], axis=-1)
