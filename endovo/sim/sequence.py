"""One simulated sequence: its full specification, its provenance, and the frames it renders to."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from endovo.camera import CameraModel
from endovo.data.sequence import ArrayFrames, Sequence
from endovo.sim import GENERATOR_VERSION
from endovo.sim.domain import Domain
from endovo.sim.organ import Organ, make_organ
from endovo.sim.render import Renderer
from endovo.sim.trajectory import TrajectoryClass, make_trajectory

ORGAN_LABELS = {"ex_vivo": "stomach", "phantom": "phantom"}


@dataclass(frozen=True)
class SequenceSpec:
    """Everything that determines a simulated sequence's bytes; its hash decides whether a cache is stale."""

    dataset: str
    split: str
    domain: Domain
    organ_index: int
    organ_seed: int
    texture_width: int
    camera_preset: str
    camera: CameraModel  # at render resolution
    trajectory: TrajectoryClass
    trajectory_seed: int
    noise_seed: int
    num_frames: int

    @property
    def name(self) -> str:
        label = ORGAN_LABELS.get(self.domain.name, self.domain.name)
        return f"{label}{self.organ_index:02d}_{self.camera_preset}_{self.trajectory.name}"

    @property
    def organ_key(self) -> tuple[str, int, int]:
        return (self.domain.name, self.organ_seed, self.texture_width)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["camera"] = self.camera.to_dict()
        d["generator_version"] = GENERATOR_VERSION
        return d

    def spec_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True, default=list).encode()).hexdigest()

    def meta(self) -> dict[str, Any]:
        """Provenance written to meta.json (the content digest is added by the writer)."""
        return {
            "name": self.name,
            "source": "endovo.sim",
            "dataset": self.dataset,
            "split": self.split,
            "domain": self.domain.name,
            "organ_id": f"{ORGAN_LABELS.get(self.domain.name, self.domain.name)}{self.organ_index:02d}",
            "camera": self.camera_preset,
            "trajectory_class": self.trajectory.name,
            "seed": {"organ": self.organ_seed, "trajectory": self.trajectory_seed, "noise": self.noise_seed},
            "generator_version": GENERATOR_VERSION,
            "spec_hash": self.spec_hash(),
            "spec": self.to_dict(),
        }


def render_frames(
    spec: SequenceSpec, organ: Organ | None = None, on_frame: Callable[[int], None] | None = None
) -> Iterator[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
    """Yield (timestamp, camera-to-world pose, RGB uint8, z-depth float32 metres) frame by frame."""
    if organ is None:
        organ = make_organ(spec.domain, spec.organ_seed, spec.texture_width)
    elif organ.domain != spec.domain or organ.seed != spec.organ_seed:
        raise ValueError(f"{spec.name}: the organ given was built from another domain or seed than the spec's")
    fps = spec.camera.fps
    duration = (spec.num_frames - 1) / fps
    margin = max(spec.domain.exposure_time_s, 1.0 / fps)
    trajectory = make_trajectory(spec.trajectory, organ, duration, spec.trajectory_seed, margin_s=margin)
    renderer = Renderer(organ, spec.camera)
    rng = np.random.default_rng(spec.noise_seed)
    for index in range(spec.num_frames):
        time_s = index / fps
        rgb, depth = renderer.render(trajectory.pose_at, time_s, rng)
        yield time_s, trajectory.pose_at(np.array([time_s]))[0], rgb, depth
        if on_frame is not None:
            on_frame(index)


def simulate_sequence(spec: SequenceSpec, organ: Organ | None = None) -> Sequence:
    """Render a whole sequence into memory (for short sequences and tests; the builder streams to disk)."""
    times, poses, rgbs, depths = [], [], [], []
    for time_s, pose, rgb, depth in render_frames(spec, organ):
        times.append(time_s)
        poses.append(pose)
        rgbs.append(rgb)
        depths.append(depth)
    return Sequence(
        name=spec.name,
        camera=spec.camera,
        timestamps=np.asarray(times),
        poses_wc=np.stack(poses),
        rgb=ArrayFrames(rgbs),
        depth=ArrayFrames(depths),
        meta=spec.meta(),
    )
