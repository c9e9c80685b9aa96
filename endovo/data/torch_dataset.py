"""Torch dataset of windows of consecutive frames with ground-truth relative poses, for recurrent VO training.

Loading must not be the training bottleneck: every sequence's frames are decoded at most once per process into
one contiguous array (N, H, W, 3) uint8, optionally resized. With a `cache_dir`, the decoded arrays are also
persisted as .npy files named by the sequence's content digest and image size, and memory-mapped, so that
DataLoader workers and later runs share them without decoding again.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset
from tqdm import tqdm

from endovo.atomic import write_file_atomically
from endovo.data.format import read_sequence
from endovo.data.sequence import FrameStore, Sequence
from endovo.geometry import relative_poses, translations_quaternions_from_poses

CACHE_VERSION = 1  # part of every cache file name: bump it when the decoding or resizing changes

Kind = Literal["rgb", "depth"]


def relative_pose_targets(poses_wc: np.ndarray) -> np.ndarray:
    """Regression targets (N-1, 7) of a trajectory: translation (metres, in frame k) and canonical x,y,z,w
    quaternion of T_k,k+1 = inv(T_w,k) @ T_w,k+1."""
    translations, quaternions = translations_quaternions_from_poses(relative_poses(poses_wc))
    return np.concatenate([translations, quaternions], axis=-1)


@dataclass
class _Entry:
    """What the dataset keeps of one sequence: cheap metadata up front, frames once decoded."""

    name: str
    source: Path | None  # the folder it was read from, so a pickled dataset can read it again
    sequence: Sequence | None  # dropped on pickling when `source` can recreate it
    num_frames: int
    native_size: tuple[int, int]  # (H, W)
    has_depth: bool
    digest: str | None
    timestamps: np.ndarray
    poses_wc: np.ndarray
    targets: np.ndarray  # (N-1, 7) float32

    def label(self) -> str:
        return f"{self.name!r} ({self.source})" if self.source is not None else repr(self.name)


class SequenceWindows(Dataset):
    """Windows of `window` consecutive frames (stride `stride` between window starts) of several sequences.

    Windows never cross sequence boundaries. Each item is a dict: `rgb` uint8 (T, 3, H, W) (normalisation is
    the model's job), `relative_pose` float32 (T-1, 7), `poses_wc` float64 (T, 4, 4), `timestamps` float64
    (T,), `sequence` (index into `sequences`), `start` (first frame index), and `depth` float32 (T, H, W) when
    `with_depth` is set and that sequence has depth.
    """

    def __init__(
        self,
        sequences: Iterable[Sequence | str | os.PathLike[str]],
        window: int = 2,
        stride: int = 1,
        image_size: tuple[int, int] | None = None,
        cache_dir: str | os.PathLike[str] | None = None,
        with_depth: bool = False,
    ) -> None:
        if int(window) != window or window < 2:
            raise ValueError(f"window must be an integer >= 2 (frames per item), got {window}")
        if int(stride) != stride or stride < 1:
            raise ValueError(f"stride must be a positive integer, got {stride}")
        if image_size is not None:
            if len(image_size) != 2 or any(int(s) != s or s <= 0 for s in image_size):
                raise ValueError(f"image_size must be (height, width) with positive integers, got {image_size}")
            image_size = (int(image_size[0]), int(image_size[1]))
        self.window = int(window)
        self.stride = int(stride)
        self.image_size = image_size
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.with_depth = bool(with_depth)
        self._entries = [self._make_entry(s) for s in sequences]
        if not self._entries:
            raise ValueError("SequenceWindows needs at least one sequence")
        if image_size is None:
            first = self._entries[0]
            for other in self._entries[1:]:
                if other.native_size != first.native_size:
                    raise ValueError(
                        f"sequences {first.label()} ({first.native_size[1]}x{first.native_size[0]}) and "
                        f"{other.label()} ({other.native_size[1]}x{other.native_size[0]}) differ in image size; "
                        "pass image_size=(H, W) to resize them to a common size"
                    )
        counts = [max(0, (e.num_frames - self.window) // self.stride + 1) for e in self._entries]
        self._offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self._frames: dict[tuple[int, Kind], np.ndarray] = {}
        self._cache_files: dict[tuple[int, Kind], Path] = {}

    @staticmethod
    def _make_entry(item: Sequence | str | os.PathLike[str]) -> _Entry:
        source = None
        if isinstance(item, Sequence):
            sequence = item
        else:
            source = Path(item)
            sequence = read_sequence(source)  # cheap: ground truth and file lists, no image decoding
        digest = sequence.meta.get("content_digest") if isinstance(sequence.meta, dict) else None
        return _Entry(
            name=sequence.name,
            source=source,
            sequence=sequence,
            num_frames=len(sequence),
            native_size=(sequence.camera.height, sequence.camera.width),
            has_depth=sequence.depth is not None,
            digest=digest if isinstance(digest, str) and digest else None,
            timestamps=sequence.timestamps,
            poses_wc=sequence.poses_wc,
            targets=relative_pose_targets(sequence.poses_wc).astype(np.float32),
        )

    @property
    def num_sequences(self) -> int:
        return len(self._entries)

    def targets(self, sequence_index: int) -> np.ndarray:
        """Relative-pose targets (N-1, 7) of one whole sequence."""
        return self._entries[sequence_index].targets

    def sequence_length(self, sequence_index: int) -> int:
        return self._entries[sequence_index].num_frames

    def content_digest(self, sequence_index: int) -> str | None:
        """The sequence's content digest from meta.json (None for in-memory sequences)."""
        return self._entries[sequence_index].digest

    def output_size(self, sequence_index: int) -> tuple[int, int]:
        """(H, W) of the frames this dataset yields for one sequence."""
        return self.image_size if self.image_size is not None else self._entries[sequence_index].native_size

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def locate(self, index: int) -> tuple[int, int]:
        """(sequence index, first frame index) of window `index`."""
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"window {index} out of range for {len(self)} windows")
        seq = int(np.searchsorted(self._offsets, index, side="right") - 1)
        return seq, int(index - self._offsets[seq]) * self.stride

    def __getitem__(self, index: int) -> dict[str, Any]:
        seq, start = self.locate(int(index))
        entry = self._entries[seq]
        stop = start + self.window
        rgb = self.frames(seq, "rgb")[start:stop]
        item: dict[str, Any] = {
            "rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(0, 3, 1, 2))),
            "relative_pose": torch.from_numpy(entry.targets[start : stop - 1].copy()),
            "poses_wc": torch.from_numpy(entry.poses_wc[start:stop].copy()),
            "timestamps": torch.from_numpy(entry.timestamps[start:stop].copy()),
            "sequence": seq,
            "start": start,
        }
        if self.with_depth and entry.has_depth:
            item["depth"] = torch.from_numpy(np.array(self.frames(seq, "depth")[start:stop], dtype=np.float32))
        return item

    def preload(self, progress: bool = True) -> None:
        """Decode (or open from the cache) every sequence now, rather than on first access."""
        jobs: list[tuple[int, Kind]] = []
        for i, entry in enumerate(self._entries):
            jobs.append((i, "rgb"))
            if self.with_depth and entry.has_depth:
                jobs.append((i, "depth"))
        total = sum(self._entries[i].num_frames for i, _ in jobs)
        with tqdm(total=total, desc="decoding frames", unit="frame", disable=not progress) as bar:
            for i, kind in jobs:
                if (i, kind) in self._frames:
                    bar.update(self._entries[i].num_frames)
                else:
                    self._frames[(i, kind)] = self._load(i, kind, bar)

    def frames(self, sequence_index: int, kind: Kind = "rgb") -> np.ndarray:
        """All decoded frames of one sequence: (N, H, W, 3) uint8 for rgb, (N, H, W) float32 for depth."""
        key = (sequence_index, kind)
        array = self._frames.get(key)
        if array is None:
            array = self._frames[key] = self._load(sequence_index, kind, None)
        return array

    def _expected(self, i: int, kind: Kind) -> tuple[tuple[int, ...], np.dtype]:
        h, w = self.output_size(i)
        n = self._entries[i].num_frames
        return ((n, h, w, 3), np.dtype(np.uint8)) if kind == "rgb" else ((n, h, w), np.dtype(np.float32))

    def _cache_path(self, i: int, kind: Kind) -> Path | None:
        entry = self._entries[i]
        if self.cache_dir is None or entry.digest is None:
            return None
        h, w = self.output_size(i)
        return self.cache_dir / f"{entry.digest}-{kind}-{h}x{w}-v{CACHE_VERSION}.npy"

    def _open_cached(self, path: Path, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray | None:
        """The memory-mapped cache file, or None when it is missing, unreadable or of the wrong shape."""
        try:
            array = np.load(path, mmap_mode="r")
        except (OSError, ValueError):
            return None
        return array if array.shape == shape and array.dtype == dtype else None

    def _load(self, i: int, kind: Kind, bar: tqdm | None) -> np.ndarray:
        shape, dtype = self._expected(i, kind)
        path = self._cache_path(i, kind)
        if path is None:
            array = np.empty(shape, dtype)
            self._decode_into(i, kind, array, bar)
            return array
        cached = self._open_cached(path, shape, dtype)
        if cached is not None:
            if bar is not None:
                bar.update(shape[0])
            self._cache_files[(i, kind)] = path
            return cached
        path.parent.mkdir(parents=True, exist_ok=True)

        def decode(tmp: Path) -> None:  # straight into the file, so that a long sequence is never held twice in memory
            out = np.lib.format.open_memmap(tmp, mode="w+", dtype=dtype, shape=shape)
            self._decode_into(i, kind, out, bar)
            out.flush()
            del out

        write_file_atomically(path, decode)  # atomic: concurrent workers never see a half-written cache file
        self._cache_files[(i, kind)] = path
        return np.load(path, mmap_mode="r")

    def _store(self, i: int, kind: Kind) -> FrameStore:
        entry = self._entries[i]
        if entry.sequence is None:
            if entry.source is None:
                raise RuntimeError(
                    f"sequence {entry.label()}: its cache file {self._cache_files.get((i, kind))} is gone and this "
                    "unpickled dataset no longer holds the sequence to decode it again"
                )
            entry.sequence = read_sequence(entry.source)
        store = entry.sequence.rgb if kind == "rgb" else entry.sequence.depth
        assert store is not None
        return store

    def _decode_into(self, i: int, kind: Kind, out: np.ndarray, bar: tqdm | None) -> None:
        """Decode every frame of one stream exactly once, resizing to the output size."""
        entry = self._entries[i]
        store = self._store(i, kind)
        native = entry.native_size + ((3,) if kind == "rgb" else ())
        h, w = out.shape[1:3]
        interpolation = cv2.INTER_AREA if kind == "rgb" else cv2.INTER_NEAREST  # depth: never blend edges
        for k in range(entry.num_frames):
            frame = np.asarray(store[k])
            if frame.shape != native or (kind == "rgb" and frame.dtype != np.uint8):
                raise ValueError(
                    f"sequence {entry.label()}: {kind} frame {k} is {frame.dtype} {frame.shape}, expected "
                    f"{'uint8' if kind == 'rgb' else 'float'} {native}"
                )
            if (h, w) != entry.native_size:
                frame = cv2.resize(frame, (w, h), interpolation=interpolation)
            out[k] = frame
            if bar is not None:
                bar.update(1)

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without decoded data that a worker can reopen (cache files) or re-read (sequence folders).

        Sequences read from folders hold decoder closures, which do not pickle; their folder is kept instead,
        and a sequence whose frames are all decoded already is not needed at all.
        """
        state = self.__dict__.copy()
        state["_frames"] = {k: v for k, v in self._frames.items() if k not in self._cache_files}
        state["_entries"] = [
            _Entry(**{**e.__dict__, "sequence": None}) if e.source is not None or self._decoded(i) else e
            for i, e in enumerate(self._entries)
        ]
        return state

    def _decoded(self, i: int) -> bool:
        entry = self._entries[i]
        needs_depth = self.with_depth and entry.has_depth
        return (i, "rgb") in self._frames and (not needs_depth or (i, "depth") in self._frames)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        for key, path in self._cache_files.items():
            shape, dtype = self._expected(*key)
            cached = self._open_cached(path, shape, dtype)
            if cached is not None:
                self._frames[key] = cached
