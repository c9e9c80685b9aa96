"""ORB-SLAM2 / ORB-SLAM3 TUM trajectories: `CameraTrajectory.txt` and `KeyFrameTrajectory.txt`.

Pose convention: `SaveTrajectoryTUM` and `SaveKeyFrameTrajectoryTUM` write `timestamp tx ty tz qx qy qz qw`
with the camera-to-world pose T_wc (the camera centre and R_wc, quaternion scalar last), seconds with six
decimals, in the frame of the first keyframe; the camera axes are OpenCV's, as ours. So the rows are taken
as they are (only the quaternion goes through endovo.geometry). Monocular runs have an arbitrary scale: score
them with Sim(3). CameraTrajectory.txt skips frames where tracking was lost; KeyFrameTrajectory.txt holds
keyframes only, so both cover fewer frames than the sequence.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from baselines.importers.common import build_trajectory, looks_like_nanoseconds, read_table
from endovo.data.errors import DatasetError
from endovo.trajectory import Trajectory

CONVENTION = "camera-to-world T_wc, TUM rows (seconds, quaternion x y z w), world = first keyframe"


def read_tum_table(path: str | Path) -> tuple[Path, np.ndarray, np.ndarray]:
    """(path, line numbers, rows) of a TUM file whose stamps must be seconds."""
    path, lines, rows = read_table(path, 8)
    if looks_like_nanoseconds(rows[:, 0]):
        raise DatasetError(
            path, "timestamps look like nanoseconds, not seconds (an ORB-SLAM3 EuRoC file? use orbslam3_euroc)"
        )
    return path, lines, rows


def read_orbslam_tum(path: str | Path) -> Trajectory:
    """ORB-SLAM2/3 `CameraTrajectory.txt` or `KeyFrameTrajectory.txt` (TUM format) as a Trajectory."""
    path, lines, rows = read_tum_table(path)
    info = {"format": "orbslam_tum", "system": "ORB-SLAM", "convention": CONVENTION}
    return build_trajectory(path, lines, rows[:, 0], rows[:, 1:4], rows[:, 4:8], info)
