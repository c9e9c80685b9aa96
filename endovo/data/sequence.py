"""The in-memory sequence type that the simulator produces and every loader returns."""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Sequence as SequenceOf
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from endovo.camera import CameraModel


class FrameStore(Protocol):
    """Random access to the frames of one stream (RGB or depth) of a sequence."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> np.ndarray: ...


@dataclass
class ArrayFrames:
    """Frames held in memory (the simulator's output for short sequences, tests)."""

    frames: SequenceOf[np.ndarray]

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> np.ndarray:
        return self.frames[index]


@dataclass
class FileFrames:
    """Frames decoded from image files on access; `decode` raises DatasetError naming the file."""

    paths: SequenceOf[Path]
    decode: Callable[[Path], np.ndarray]

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, index: int) -> np.ndarray:
        return self.decode(self.paths[index])


@dataclass
class Sequence:
    """One monocular sequence with ground truth.

    rgb frames are (H, W, 3) uint8 in RGB order; depth frames, when present, are (H, W) float32 z-depth in
    metres with 0 where unknown; poses are camera-to-world (N, 4, 4) in metres; timestamps in seconds.
    """

    name: str
    camera: CameraModel
    timestamps: np.ndarray
    poses_wc: np.ndarray
    rgb: FrameStore
    depth: FrameStore | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64)
        self.poses_wc = np.asarray(self.poses_wc, dtype=np.float64)
        n = len(self.timestamps)
        if self.poses_wc.shape != (n, 4, 4):
            raise ValueError(f"sequence {self.name!r}: {n} timestamps but poses of shape {self.poses_wc.shape}")
        if len(self.rgb) != n:
            raise ValueError(f"sequence {self.name!r}: {n} poses but {len(self.rgb)} rgb frames")
        if self.depth is not None and len(self.depth) != n:
            raise ValueError(f"sequence {self.name!r}: {n} poses but {len(self.depth)} depth frames")

    def __len__(self) -> int:
        return len(self.timestamps)
