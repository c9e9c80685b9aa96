"""DSO (Direct Sparse Odometry) `result.txt`, written by `FullSystem::printResult`.

Format: `timestamp tx ty tz qx qy qz qw` per frame, printed with `setprecision(15)` (not fixed) and the
translation through Eigen's stream, which pads columns with extra spaces; whitespace is therefore free.
Pose convention: `camToWorld` of each frame, i.e. T_wc with the quaternion scalar last, world = the first
frame's camera frame, arbitrary monocular scale (score with Sim(3)); rows are taken as they are. With
`setting_onlyLogKFPoses` (DSO's default) only keyframes are written. The timestamps are the dataset's
`times.txt` values in seconds; when DSO ran without a times file it wrote the pseudo-time `id * 0.1` instead:
pass the image times (`frame_times`, a file in DSO's `id timestamp [exposure]` layout or one time per line,
line k for image k, as DSO reads it) and each pose gets the time of its image.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from baselines.importers.common import build_trajectory, check_non_decreasing, fail, read_table
from endovo.data.errors import DatasetError
from endovo.trajectory import Trajectory

PSEUDO_PERIOD = 0.1  # DSO's `getTimestamp`: `id * 0.1f` when there is no times file
PSEUDO_TOLERANCE = 1e-3  # in frames; the float32 product is off by far less


def read_frame_times(path: str | Path) -> tuple[Path, np.ndarray]:
    """Image times of a DSO times file (`id timestamp [exposure]`) or of a one-column times file."""
    path, lines, values = read_table(path, None)
    columns = values.shape[1]
    if columns > 3:
        raise DatasetError(path, f"expected 1 to 3 columns (timestamp, or id timestamp [exposure]), found {columns}")
    times = values[:, 0 if columns == 1 else 1]
    check_non_decreasing(path, lines, times)
    return path, times


def read_dso(path: str | Path, frame_times: str | Path | None = None) -> Trajectory:
    """DSO `result.txt` as a camera-to-world Trajectory, pseudo-times replaced when `frame_times` is given."""
    path, lines, rows = read_table(path, 8)
    timestamps = rows[:, 0]
    info = {"format": "dso", "system": "DSO", "convention": "camera-to-world camToWorld, TUM rows"}
    if frame_times is not None:
        times_path, times = read_frame_times(frame_times)
        ids = timestamps / PSEUDO_PERIOD
        index = np.rint(ids).astype(np.int64)
        not_pseudo = (np.abs(ids - index) > PSEUDO_TOLERANCE) | (index < 0)
        if not_pseudo.any():
            k = int(np.argmax(not_pseudo))
            raise fail(
                path,
                f"timestamp {float(timestamps[k])!r} is not a DSO pseudo-time id * 0.1 "
                "(DSO already had real times: drop frame_times)",
                int(lines[k]),
            )
        beyond = index >= len(times)
        if beyond.any():
            k = int(np.argmax(beyond))
            raise fail(path, f"frame id {index[k]} beyond the {len(times)} times of {times_path}", int(lines[k]))
        timestamps = times[index]
        info["frame_times"] = str(times_path)
    return build_trajectory(path, lines, timestamps, rows[:, 1:4], rows[:, 4:8], info)
