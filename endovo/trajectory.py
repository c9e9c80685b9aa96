"""The one trajectory type every method, importer and metric exchanges.

A trajectory is what a method estimated for one sequence: camera-to-world poses (metres) at timestamps
(seconds), possibly fewer than the sequence has frames (a SLAM system that lost tracking). Keeping it tiny and
validated means importers, the ORB-SLAM3 runner, the learned models and `endovo.evaluate` meet on one shape.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from endovo.data.tum import read_tum_trajectory, write_tum_trajectory


@dataclass
class Trajectory:
    """Timestamps (N,) strictly increasing, poses_wc (N, 4, 4) camera-to-world; `info` for provenance."""

    timestamps: np.ndarray
    poses_wc: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
        self.poses_wc = np.asarray(self.poses_wc, dtype=np.float64)
        n = len(self.timestamps)
        if self.poses_wc.shape != (n, 4, 4):
            raise ValueError(f"trajectory: {n} timestamps but poses of shape {self.poses_wc.shape}")
        if not (np.isfinite(self.timestamps).all() and np.isfinite(self.poses_wc).all()):
            raise ValueError("trajectory: non-finite timestamp or pose")
        if n > 1 and not (np.diff(self.timestamps) > 0).all():
            raise ValueError("trajectory: timestamps must be strictly increasing")

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) camera centres in the world frame, metres."""
        return self.poses_wc[:, :3, 3]

    @classmethod
    def from_tum(cls, path: str | Path) -> Trajectory:
        """Read a strictly validated TUM file (errors name the file and line)."""
        timestamps, poses = read_tum_trajectory(path)
        return cls(timestamps, poses, {"source": str(path)})

    def to_tum(self, path: str | Path) -> None:
        """Write atomically as TUM (camera-to-world, quaternions w >= 0)."""
        write_tum_trajectory(path, self.timestamps, self.poses_wc)
