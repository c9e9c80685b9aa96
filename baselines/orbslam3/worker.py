"""One ORB-SLAM3 monocular run over one sequence, meant to run in its own process (see runner.py).

ORB-SLAM3 ends the whole process on a bad vocabulary or settings file (exit(-1), or a segfault), so it never
runs inside the benchmark's process. This worker feeds every frame to `pyorbslam3.Slam.track_monocular`,
records per frame the tracking state, the pose (camera-to-world, only when the state is OK: in RECENTLY_LOST
a monocular ORB-SLAM3 only extrapolates), the map segment and the time the call took, and writes
`trajectory.txt` (TUM, every posed frame of every segment) and then `stats.json`, both atomically and before
ORB-SLAM3 is shut down, so a crash in shutdown or in its destructors cannot lose a finished run.

Map segments: a monocular ORB-SLAM3 that loses tracking starts a new map (or resets a young one), with a new
origin and a new arbitrary scale; it passes through NO_IMAGES_YET / NOT_INITIALIZED and then initialises
again. Every such initialisation opens a new segment id; poses of different segments are not comparable.

    python -m baselines.orbslam3.worker SEQUENCE_DIR VOCABULARY SETTINGS OUT_DIR [--max-frames N]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from baselines.orbslam3.protocol import (
    EXIT_BAD_INPUT,
    EXIT_SLAM_ERROR,
    PARENT_PID_ENV,
    STATS_FILE,
    TRAJECTORY_FILE,
)
from endovo.atomic import write_text_atomically
from endovo.data.errors import DatasetError
from endovo.data.format import read_sequence
from endovo.data.tum import write_tum_trajectory
from endovo.geometry import invert_poses
from endovo.lifetime import die_with_parent

UNINITIALISED_STATES = {"SYSTEM_NOT_READY", "NO_IMAGES_YET", "NOT_INITIALIZED"}
LOST_STATES = {"RECENTLY_LOST", "LOST"}
POSED_STATES = {"OK", "OK_KLT"}


def pose_wc_of(result: Any) -> np.ndarray:
    """Camera-to-world pose of a tracked frame, derived from ORB-SLAM3's own Tcw (world-to-camera).

    pyorbslam3 returns both `pose_cw` (System::TrackMonocular's Tcw) and `pose_wc`; we invert Tcw through
    endovo.geometry so that the convention rests on ORB-SLAM3's definition, and tests check the direction."""
    return invert_poses(np.asarray(result.pose_cw, dtype=np.float64))


class SlamError(Exception):
    """ORB-SLAM3 raised (pyorbslam3 turns its C++ exceptions into Python ones) while tracking a frame."""


class SegmentTracker:
    """Assigns a map segment id to each posed frame: a new id whenever tracking initialises again."""

    def __init__(self) -> None:
        self.current = -1
        self.needs_new = True

    def update(self, state: str) -> int:
        """The segment of a frame in `state`, or -1 when the frame has no pose."""
        if state in UNINITIALISED_STATES:
            self.needs_new = True
            return -1
        if state not in POSED_STATES:
            return -1
        if self.needs_new:
            self.current += 1
            self.needs_new = False
        return self.current


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    write_text_atomically(path, json.dumps(data, indent=1) + "\n")


def summarise(states: list[str], segments: list[int], times: list[float]) -> dict[str, Any]:
    """Per-sequence counts: frames with a pose, lost and uninitialised frames, initialisations, timing."""
    n = len(states)
    seg = np.asarray(segments, dtype=int)
    t = np.asarray(times, dtype=float)
    return {
        "frames": n,
        "posed_frames": int((seg >= 0).sum()),
        "lost_frames": sum(s in LOST_STATES for s in states),
        "uninitialised_frames": sum(s in UNINITIALISED_STATES for s in states),
        "initialisations": int(seg.max() + 1) if n and seg.max() >= 0 else 0,
        "reinitialisations": max(0, int(seg.max())) if n else 0,
        "time_per_frame_mean_s": float(t.mean()) if n else None,
        "time_per_frame_median_s": float(np.median(t)) if n else None,
        "time_per_frame_max_s": float(t.max()) if n else None,
    }


def run(sequence_dir: Path, vocabulary: Path, settings: Path, out_dir: Path, max_frames: int | None) -> dict[str, Any]:
    """Track the sequence and write the results; returns the stats written."""
    import pyorbslam3

    sequence = read_sequence(sequence_dir)
    count = len(sequence) if max_frames is None else min(len(sequence), max_frames)
    started = time.perf_counter()
    try:
        slam = pyorbslam3.Slam(str(vocabulary), str(settings), pyorbslam3.Sensor.MONOCULAR)
    except Exception as exc:
        raise SlamError(f"ORB-SLAM3 could not start: {exc}") from None
    load_s = time.perf_counter() - started
    print(f"[worker] ORB-SLAM3 ready in {load_s:.2f} s; tracking {count} frames", file=sys.stderr, flush=True)

    states: list[str] = []
    segments: list[int] = []
    times: list[float] = []
    tracked_points: list[int] = []
    map_changes: list[int] = []
    stamps: list[float] = []
    poses: list[np.ndarray] = []
    tracker = SegmentTracker()
    for index in range(count):
        image = np.ascontiguousarray(sequence.rgb[index])
        timestamp = float(sequence.timestamps[index])
        tic = time.perf_counter()
        try:
            result = slam.track_monocular(image, timestamp)
        except Exception as exc:  # a C++ exception from inside ORB-SLAM3, e.g. std::length_error
            raise SlamError(f"ORB-SLAM3 raised while tracking frame {index} (t={timestamp:.3f} s): {exc}") from None
        times.append(time.perf_counter() - tic)
        state = result.state.name
        segment = tracker.update(state)
        if segment >= 0 and result.pose_cw is None:
            segment = -1
        states.append(state)
        segments.append(segment)
        tracked_points.append(int(result.num_tracked_points))
        if slam.map_changed():
            map_changes.append(index)
        if segment >= 0:
            stamps.append(timestamp)
            poses.append(pose_wc_of(result))

    stats = {
        "sequence": sequence.name,
        "sequence_dir": str(sequence_dir),
        "vocabulary": str(vocabulary),
        "settings": str(settings),
        **summarise(states, segments, times),
        "vocabulary_load_s": load_s,
        "wall_s": time.perf_counter() - started,
        "map_change_frames": map_changes,
        "per_frame": {
            "timestamp": [float(t) for t in sequence.timestamps[:count]],
            "state": states,
            "segment": segments,
            "time_s": times,
            "tracked_points": tracked_points,
        },
        "complete": True,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    write_tum_trajectory(out_dir / TRAJECTORY_FILE, np.asarray(stamps), np.asarray(poses).reshape(-1, 4, 4))
    write_json_atomic(out_dir / STATS_FILE, stats)  # last: its presence means the run is complete
    slam.shutdown()
    return stats


def die_with_launching_runner() -> None:
    """Have the kernel kill this process when the runner that started it dies (killed, or Ctrl-C'd hard);
    its own timeout cannot help then, and an orphaned ORB-SLAM3 would keep two cores busy."""
    parent = os.environ.get(PARENT_PID_ENV)
    if parent:
        die_with_parent(int(parent))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sequence_dir", type=Path)
    parser.add_argument("vocabulary", type=Path)
    parser.add_argument("settings", type=Path)
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--max-frames", type=int, default=None)
    args = parser.parse_args(argv)
    die_with_launching_runner()
    try:
        stats = run(args.sequence_dir, args.vocabulary, args.settings, args.out_dir, args.max_frames)
    except SlamError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(EXIT_SLAM_ERROR)
    except (DatasetError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(EXIT_BAD_INPUT)
    print(f"[worker] done: {stats['posed_frames']}/{stats['frames']} frames posed", file=sys.stderr, flush=True)
    sys.stdout.flush()
    # ORB-SLAM3's threads and destructors are not safe at interpreter exit; the results are already on disk.
    os._exit(0)


if __name__ == "__main__":
    main()
