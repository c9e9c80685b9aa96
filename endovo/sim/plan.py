"""Which sequences a simulated dataset holds: organs per split, cameras, trajectory classes and seeds.

As in the paper, every (organ, camera) pair is recorded; here each pair is split evenly over the trajectory
classes, so every class appears for every organ and camera. Test organs are distinct organ instances from
training organs (their own seeds); the validation split is carved from the training organs' sequences,
rotating over cameras and classes, and never touches a test organ.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from endovo.camera import CameraModel
from endovo.sim.domain import Domain
from endovo.sim.sequence import SequenceSpec
from endovo.sim.trajectory import TrajectoryClass

SPLITS = ("train", "test")


@dataclass(frozen=True)
class DatasetPlan:
    """One simulated dataset: a domain, organs per split and frames per (organ, camera) pair."""

    name: str
    domain: Domain
    organs: dict[str, int]
    frames_per_pair: int
    val_fraction: float = 0.0

    def __post_init__(self) -> None:
        unknown = set(self.organs) - set(SPLITS)
        if unknown:
            raise ValueError(f"dataset {self.name}: organs has unknown splits {sorted(unknown)} (allowed: {SPLITS})")
        if any(n < 0 for n in self.organs.values()):
            raise ValueError(f"dataset {self.name}: organ counts must be >= 0")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"dataset {self.name}: val_fraction must be in [0, 1)")


def _code(text: str) -> int:
    return zlib.crc32(text.encode())


def derive_seed(seed: int, *keys: int | str) -> int:
    """A 63-bit seed for one component, independent of every other component's (numpy SeedSequence)."""
    spawn_key = tuple(k if isinstance(k, int) else _code(k) for k in keys)
    return int(np.random.SeedSequence(seed, spawn_key=spawn_key).generate_state(1, dtype=np.uint64)[0] >> 1)


def render_camera(camera: CameraModel, render_width: int | None) -> CameraModel:
    """The camera at the profile's render width (same field of view), or native when None."""
    if render_width is None or render_width >= camera.width:
        return camera
    return camera.scaled(render_width / camera.width)


def plan_dataset(
    plan: DatasetPlan,
    cameras: dict[str, CameraModel],
    classes: list[TrajectoryClass],
    seed: int,
    render_width: int | None,
    texture_width: int,
) -> list[SequenceSpec]:
    """All sequence specifications of one dataset, in a stable order."""
    if not cameras or not classes:
        raise ValueError(f"dataset {plan.name}: needs at least one camera and one trajectory class")
    per_class = [
        plan.frames_per_pair // len(classes) + (1 if i < plan.frames_per_pair % len(classes) else 0)
        for i in range(len(classes))
    ]
    if min(per_class) < 2:
        raise ValueError(
            f"dataset {plan.name}: frames_per_pair={plan.frames_per_pair} leaves fewer than 2 frames per class"
        )
    specs: list[SequenceSpec] = []
    organ_index = 0
    for split in SPLITS:
        for _ in range(plan.organs.get(split, 0)):
            pairs = [(cam, cls_i) for cam in cameras for cls_i in range(len(classes))]
            n_val = int(round(plan.val_fraction * len(pairs))) if split == "train" else 0
            if split == "train" and plan.val_fraction > 0:
                n_val = max(1, min(n_val, len(pairs) - 1))
            # rotate over cameras and classes together: the j-th validation sequence of organ o has camera
            # (o + j) mod n_cameras and class (o + j) mod n_classes, distinct up to lcm(n_cameras, n_classes)
            n_classes = len(classes)
            camera_names = list(cameras)
            val_slots = {
                ((organ_index + j) % len(camera_names)) * n_classes + (organ_index + j) % n_classes
                for j in range(n_val)
            }
            organ_seed = derive_seed(seed, plan.domain.name, "organ", organ_index)
            for slot, (cam_name, cls_i) in enumerate(pairs):
                trajectory = classes[cls_i]
                keys = (plan.domain.name, organ_index, cam_name, trajectory.name)
                specs.append(
                    SequenceSpec(
                        dataset=plan.name,
                        split="val" if slot in val_slots else split,
                        domain=plan.domain,
                        organ_index=organ_index,
                        organ_seed=organ_seed,
                        texture_width=texture_width,
                        camera_preset=cam_name,
                        camera=render_camera(cameras[cam_name], render_width),
                        trajectory=trajectory,
                        trajectory_seed=derive_seed(seed, *keys, "trajectory"),
                        noise_seed=derive_seed(seed, *keys, "noise"),
                        num_frames=per_class[cls_i],
                    )
                )
            organ_index += 1
    return specs
