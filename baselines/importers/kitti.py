"""KITTI odometry pose files (ORB-SLAM2/3 `SaveTrajectoryKITTI`, which refuses monocular runs, and the KITTI
ground truth) with their times file.

Pose convention: one line per frame, the first three rows of the camera-to-world transform T_wc of the left
camera, row-major: `r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz`, world = the first frame's camera frame,
camera axes as OpenCV's (x right, y down, z forward), so no axis change. The file has no timestamps: they come
from a separate times file (KITTI's `times.txt`, one time in seconds per line, line k for pose line k); the
two must have as many entries. Rotations printed with nine decimals (ORB-SLAM writes floats) are orthonormal
only to ~1e-6; they are checked against a looser tolerance and projected onto the nearest rotation through
the quaternion conversion in endovo.geometry.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from baselines.importers.common import build_trajectory, check_non_decreasing, read_table
from endovo.data.errors import DatasetError
from endovo.geometry import quaternions_from_rotation_matrices
from endovo.trajectory import Trajectory

ROTATION_TOLERANCE = 1e-3  # max |R^T R - I|, well above float printing noise, far below any real rotation error


def read_kitti(path: str | Path, times_file: str | Path) -> Trajectory:
    """A KITTI 3x4 pose file and its times file as a camera-to-world Trajectory."""
    path, lines, rows = read_table(path, 12)
    times_path, time_lines, times = read_table(times_file, 1)
    times = times[:, 0]
    if len(times) != len(rows):
        raise DatasetError(
            times_path, f"{len(times)} timestamps for the {len(rows)} poses of {path} (one per pose line expected)"
        )
    check_non_decreasing(times_path, time_lines, times)
    matrices = rows.reshape(-1, 3, 4)
    rotations = matrices[:, :, :3]
    error = np.abs(np.swapaxes(rotations, -1, -2) @ rotations - np.eye(3)).max(axis=(1, 2))
    bad = (error > ROTATION_TOLERANCE) | (np.linalg.det(rotations) <= 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise DatasetError(
            path,
            f"not a rotation (max |R^T R - I| = {error[i]:.2e}, det = {np.linalg.det(rotations[i]):.4f})",
            int(lines[i]),
        )
    info = {
        "format": "kitti",
        "times_file": str(times_path),
        "convention": "camera-to-world T_wc, 3x4 row-major, times from a separate file",
    }
    quaternions = quaternions_from_rotation_matrices(rotations)
    return build_trajectory(path, lines, times, matrices[:, :, 3], quaternions, info)
