"""Capsule trajectories of the paper's three classes, inside the cavity and within physical limits.

A trajectory is a continuous function of time (so that motion blur can sample the exposure), built from
random keyframes: `slow` and `scan` interpolate them with C2 splines (scipy CubicSpline, RotationSpline);
`scan` adds small circular loops and a periodic pan, so the camera keeps returning to places and views it
has seen (local loop closures); `sharp` holds still, then jumps to the next keyframe with a minimum-jerk
profile, as a magnetically actuated capsule does under quick field changes. Every trajectory is checked
densely: the capsule (a sphere of `clearance_m`) never touches the wall, even as the wall deforms, and speed
and angular rate stay below the class's limits; a draw that fails is redrawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline, Slerp

from endovo.geometry import look_at_rotation, relative_poses, rotation_angles_deg
from endovo.sim.organ import Organ

CHECK_RATE_HZ = 100.0
MAX_ATTEMPTS = 60
_SPHERE_PROBES = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
    + [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
    dtype=np.float64,
)
_SPHERE_PROBES /= np.linalg.norm(_SPHERE_PROBES, axis=1, keepdims=True)


@dataclass(frozen=True)
class TrajectoryClass:
    """Parameters of one class of motion (conf/trajectory/*.yaml)."""

    name: str
    interpolation: str  # "spline" or "minjerk"
    keyframe_interval_s: tuple[float, float]
    step_m: tuple[float, float]
    rotation_deg: tuple[float, float]
    hold_fraction: float
    loop_radius_m: float
    loop_period_s: float
    sweep_deg: float
    sweep_period_s: float
    interior_fraction: float
    clearance_m: float
    max_speed_m_s: float
    max_angular_speed_deg_s: float

    def __post_init__(self) -> None:
        for name, value in vars(self).items():  # configs give lists; frozen dataclasses must stay hashable
            if isinstance(value, list):
                object.__setattr__(self, name, tuple(value))
        if self.interpolation not in ("spline", "minjerk"):
            raise ValueError(f"trajectory {self.name}: interpolation must be 'spline' or 'minjerk'")
        if not 0 <= self.hold_fraction < 1:
            raise ValueError(f"trajectory {self.name}: hold_fraction must be in [0, 1)")


def _minimum_jerk(tau: np.ndarray) -> np.ndarray:
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


class Trajectory:
    """Camera-to-world pose as a function of time."""

    def __init__(
        self,
        spec: TrajectoryClass,
        key_times: np.ndarray,
        key_positions: np.ndarray,
        key_rotations: Rotation,
        loop_axes: np.ndarray,
        loop_phase: float,
    ) -> None:
        self.spec = spec
        self.key_times = key_times
        self.key_positions = key_positions
        self.key_rotations = key_rotations
        self.loop_axes = loop_axes
        self.loop_phase = loop_phase
        if spec.interpolation == "spline":
            self._position = CubicSpline(key_times, key_positions, bc_type="clamped")
            self._rotation = RotationSpline(key_times, key_rotations)
        else:
            self._slerp = Slerp(key_times, key_rotations)

    def _warped_times(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Segment index, local minimum-jerk progress (hold first, then move) and warped absolute time."""
        kt = self.key_times
        seg = np.clip(np.searchsorted(kt, times, side="right") - 1, 0, len(kt) - 2)
        tau = np.clip((times - kt[seg]) / (kt[seg + 1] - kt[seg]), 0.0, 1.0)
        hold = self.spec.hold_fraction
        progress = _minimum_jerk(np.clip((tau - hold) / (1.0 - hold), 0.0, 1.0))
        return seg, progress, kt[seg] + progress * (kt[seg + 1] - kt[seg])

    def pose_at(self, times: np.ndarray) -> np.ndarray:
        times = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if times.min() < self.key_times[0] or times.max() > self.key_times[-1]:
            raise ValueError("time outside the trajectory's span")
        spec = self.spec
        if spec.interpolation == "spline":
            positions = self._position(times)
            rotations = self._rotation(times)
        else:
            seg, progress, warped = self._warped_times(times)
            p0, p1 = self.key_positions[seg], self.key_positions[seg + 1]
            positions = p0 + progress[:, None] * (p1 - p0)
            rotations = self._slerp(np.clip(warped, self.key_times[0], self.key_times[-1]))
        if spec.loop_radius_m > 0:
            angle = 2 * np.pi * times / spec.loop_period_s + self.loop_phase
            positions = positions + spec.loop_radius_m * (
                np.cos(angle)[:, None] * self.loop_axes[0] + np.sin(angle)[:, None] * self.loop_axes[1]
            )
        if spec.sweep_deg > 0:
            pan = np.radians(spec.sweep_deg) * np.sin(2 * np.pi * times / spec.sweep_period_s)
            rotations = rotations * Rotation.from_rotvec(pan[:, None] * np.array([0.0, 1.0, 0.0]))
        poses = np.zeros((len(times), 4, 4))
        poses[:, :3, :3] = rotations.as_matrix()
        poses[:, :3, 3] = positions
        poses[:, 3, 3] = 1.0
        return poses


def _random_unit(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    v = rng.standard_normal((3,) if n is None else (n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _draw_keyframes(spec: TrajectoryClass, organ: Organ, rng: np.random.Generator, start: float, end: float):
    times = [start]
    while times[-1] < end:
        times.append(times[-1] + rng.uniform(*spec.keyframe_interval_s))
    n = len(times)
    interior = spec.interior_fraction

    def inside(p: np.ndarray) -> bool:
        return bool(organ.contains(p[None] / interior, 0.0)[0])

    position = _random_unit(rng) * organ.axes_m * rng.uniform(0.0, 0.6) * interior
    positions = [position]
    for _ in range(n - 1):
        for _ in range(100):
            candidate = positions[-1] + _random_unit(rng) * rng.uniform(*spec.step_m)
            if inside(candidate):
                break
        else:
            candidate = positions[-1] * 0.9  # boxed in: step back towards the centre
        positions.append(candidate)
    forward = _random_unit(rng)
    up = np.cross(forward, _random_unit(rng))
    rotation = Rotation.from_matrix(look_at_rotation(forward, up))
    rotations = [rotation]
    for _ in range(n - 1):
        angle = np.radians(rng.uniform(*spec.rotation_deg))
        rotation = rotation * Rotation.from_rotvec(_random_unit(rng) * angle)
        rotations.append(rotation)
    return np.asarray(times), np.asarray(positions), Rotation.concatenate(rotations)


def check_trajectory(trajectory: Trajectory, organ: Organ, start: float, end: float) -> str | None:
    """Why the trajectory is not acceptable (touches the wall, too fast), or None when it is."""
    spec = trajectory.spec
    times = np.arange(start, end, 1.0 / CHECK_RATE_HZ)
    poses = trajectory.pose_at(times)
    centres = poses[:, :3, 3]
    probes = centres[:, None, :] + spec.clearance_m * _SPHERE_PROBES[None]  # the capsule's surface, (N, 14, 3)
    inside = organ.contains_over_time(probes, times).all(axis=1)
    inside &= organ.contains_over_time(centres[:, None, :], times, spec.clearance_m)[:, 0]
    if not inside.all():
        return f"capsule touches the wall at t={times[np.argmin(inside)]:.2f}s"
    rel = relative_poses(poses)
    speed = np.linalg.norm(rel[:, :3, 3], axis=1) * CHECK_RATE_HZ
    angular = rotation_angles_deg(rel[:, :3, :3]) * CHECK_RATE_HZ
    if speed.max() > spec.max_speed_m_s:
        return f"speed {speed.max() * 1000:.1f} mm/s exceeds {spec.max_speed_m_s * 1000:.1f} mm/s"
    if angular.max() > spec.max_angular_speed_deg_s:
        return f"angular rate {angular.max():.0f} deg/s exceeds {spec.max_angular_speed_deg_s:.0f} deg/s"
    return None


def make_trajectory(
    spec: TrajectoryClass, organ: Organ, duration_s: float, seed: int, margin_s: float = 0.1
) -> Trajectory:
    """Draw a valid trajectory covering [-margin_s, duration_s + margin_s] (deterministic given the seed)."""
    rng = np.random.default_rng(seed)
    start, end = -margin_s, duration_s + margin_s
    reasons: list[str] = []
    for _ in range(MAX_ATTEMPTS):
        times, positions, rotations = _draw_keyframes(spec, organ, rng, start - 1.0, end + 1.0)
        loop_axes = np.linalg.qr(rng.standard_normal((3, 2)))[0].T
        trajectory = Trajectory(spec, times, positions, rotations, loop_axes, float(rng.uniform(0, 2 * np.pi)))
        reason = check_trajectory(trajectory, organ, start, end)
        if reason is None:
            return trajectory
        reasons.append(reason)
    raise RuntimeError(
        f"could not draw a valid {spec.name!r} trajectory in {MAX_ATTEMPTS} attempts "
        f"(last reasons: {reasons[-3:]}); loosen the class limits or the clearance"
    )
