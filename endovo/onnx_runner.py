"""Streaming inference on an exported step file under ONNX Runtime: frames in one at a time, poses out.

What a capsule controller runs: it opens the file (endovo/step_file.py; wrong input size or missing constants
are refused, naming the file), then hands over one frame per capture. `feed_rgb` takes a camera image of any
size (resized and given its Tsai-Shah depth with the file's constants, as in training), `feed_rgbd` an already
preprocessed uint8 RGB-D frame; each frame after the first yields the pose of that frame in the previous one.

The LSTM state is reset every `reset_every` pairs (by default the file's: the training window's length, as the
evaluation's `lstm_reset: window`), keeping the previous frame, which is exactly how
endovo/predict.py's windows run; `reset_every=None` carries the state through the whole sequence.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from endovo.geometry import poses_from_translations_quaternions
from endovo.predict import Prediction
from endovo.preprocess import rgbd_from_rgb
from endovo.step_file import FORMAT, StepMetadata, read_step_file

DEFAULT_THREADS = 2
FROM_FILE: Literal["file"] = "file"


def session_options(threads: int = DEFAULT_THREADS):  # -> onnxruntime.SessionOptions
    """One inference stream on `threads` intra-op threads, every graph optimisation on, no custom-op libraries."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return options


class OnnxStreamingEndoVO:
    """Frame-by-frame poses from an exported step file (see the module docstring)."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        threads: int = DEFAULT_THREADS,
        reset_every: int | None | Literal["file"] = FROM_FILE,
        image_size: tuple[int, int] | None = None,
    ) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        model, self.metadata = read_step_file(self.path, image_size)
        self.reset_every = self.metadata.reset_every if reset_every == FROM_FILE else reset_every
        if self.reset_every is not None and int(self.reset_every) < 1:
            raise ValueError(f"reset_every must be a positive number of pairs or None, got {reset_every!r}")
        # built from the bytes already checked, never from the path again
        self.session = ort.InferenceSession(
            model.SerializeToString(), session_options(threads), providers=["CPUExecutionProvider"]
        )
        self._mean = np.asarray(self.metadata.mean_rgbd, dtype=np.float32).reshape(4, 1, 1)
        self.reset()

    def reset(self) -> None:
        """Start a new sequence: no previous frame, a zero state."""
        self._previous: np.ndarray | None = None
        self._zero_state()

    def _zero_state(self) -> None:
        shape = self.metadata.state_shape
        self._h = np.zeros(shape, dtype=np.float32)
        self._c = np.zeros(shape, dtype=np.float32)
        self._pairs_since_reset = 0

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The LSTM (h, c) after the last pose, (layers, streams, hidden) each."""
        return self._h, self._c

    def network_frame(self, rgbd: np.ndarray) -> np.ndarray:
        """uint8 RGB-D (4, H, W) -> the network's float32 frame (RGB-D / 255 minus the training mean)."""
        expected = (4, *self.metadata.image_size)
        if rgbd.shape != expected or rgbd.dtype != np.uint8:
            raise ValueError(
                f"{self.path}: expected a uint8 RGB-D frame of shape {expected}, got {rgbd.dtype} {rgbd.shape}"
            )
        return rgbd.astype(np.float32) / np.float32(255.0) - self._mean

    def feed_rgbd(self, rgbd: np.ndarray) -> np.ndarray | None:
        """uint8 RGB-D (4, H, W) at the file's input size -> the raw pose (7,) [t in network units, q xyzw] of
        this frame in the previous one; None for the first frame of a sequence."""
        frame = self.network_frame(np.asarray(rgbd))
        if self._previous is None:
            self._previous = frame
            return None
        if self.reset_every is not None and self._pairs_since_reset == self.reset_every:
            self._zero_state()
        pair = np.concatenate([self._previous, frame])[None]
        pose, self._h, self._c = self.session.run(None, {"pair": pair, "h": self._h, "c": self._c})
        self._pairs_since_reset += 1
        self._previous = frame
        return pose[0]

    def rgbd_of(self, rgb: np.ndarray) -> np.ndarray:
        """A camera image (H, W, 3) uint8 of any size -> the RGB-D frame training saw (INTER_AREA resize, SfS)."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"{self.path}: expected an RGB image (H, W, 3) uint8, got {rgb.dtype} {rgb.shape}")
        h, w = self.metadata.image_size
        if rgb.shape[:2] != (h, w):
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        return rgbd_from_rgb(rgb[None], self.metadata.preprocess)[0]

    def feed_rgb(self, rgb: np.ndarray) -> np.ndarray | None:
        """A camera image -> the relative pose (4, 4) in metres of this frame in the previous one (None first)."""
        raw = self.feed_rgbd(self.rgbd_of(rgb))
        return None if raw is None else self.relative_pose(raw)

    def relative_pose(self, raw: np.ndarray) -> np.ndarray:
        """A raw pose (..., 7) -> homogeneous T_k,k+1 (..., 4, 4), translation in metres."""
        raw = np.asarray(raw, dtype=np.float64)
        return poses_from_translations_quaternions(raw[..., :3] / self.metadata.translation_scale, raw[..., 3:])


def stream_relative_poses(runner: OnnxStreamingEndoVO, rgbd: np.ndarray) -> Prediction:
    """(N, 4, H, W) uint8 RGB-D frames fed one at a time from a fresh start -> N-1 relative poses (metres) and
    the wall time per frame of the runner (what endovo.predict.predict_relative_poses returns for PyTorch)."""
    if rgbd.ndim != 4 or rgbd.shape[0] < 2:
        raise ValueError(f"expected (N >= 2, 4, H, W) RGB-D frames, got {rgbd.shape}")
    runner.reset()
    raw = []
    started = time.perf_counter()
    for frame in rgbd:
        pose = runner.feed_rgbd(np.asarray(frame))
        if pose is not None:
            raw.append(pose)
    seconds = time.perf_counter() - started
    return Prediction(runner.relative_pose(np.stack(raw)), seconds / (rgbd.shape[0] - 1))


def describe(metadata: StepMetadata) -> str:
    """One line for logs: what the file is."""
    h, w = metadata.image_size
    return (
        f"{FORMAT} v{metadata.format_version} {metadata.variant}, {h}x{w}, LSTM {metadata.lstm_layers} x "
        f"{metadata.lstm_hidden}, {'time-symmetric' if metadata.time_symmetric else 'one pass per pair'}, "
        f"reset every {metadata.reset_every} pairs"
    )
