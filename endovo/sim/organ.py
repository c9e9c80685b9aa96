"""A procedurally generated stomach-like cavity: a star-shaped wall r = R(u, t) around the origin.

Star-shaped means every direction u from the centre meets the wall once, so the wall, its tissue and its
gradients are stored as maps over the sphere (latitude-longitude grids) and sampled with cv2.remap. The long
axis is world x; rugae (gastric folds) run along it and fade towards both ends. Relief finer than the
geometry grid (mucosal texture) only perturbs shading normals (bump mapping), not the ray-cast depth.
Deformation (ex-vivo tissue) is a slow standing wave of the radius, so the wall at time t is a linear
combination of three precomputed maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from endovo.sim.domain import Domain
from endovo.sim.noise import NoiseField, latlong_grid, smoothstep

GEOMETRY_GRID = (257, 512)  # (latitude rows, longitude columns): about 0.7 degree cells
_FD_STEP = 1e-4  # finite-difference step on the unit sphere for gradients of the geometry


def latlong_coords_of(
    x: np.ndarray, y: np.ndarray, sin_lat: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap coordinates into a (height, width) lat-long grid of directions given by their x and y
    components (any common scale: only their angle matters) and the sine of their latitude."""
    lon = np.arctan2(y, x)
    lat = np.arcsin(np.clip(sin_lat, -1.0, 1.0))
    map_x = ((lon + np.float32(np.pi)) * np.float32(width / (2 * np.pi)) - np.float32(0.5)).astype(np.float32)
    map_y = np.clip((lat + np.float32(np.pi / 2)) * np.float32((height - 1) / np.pi), 0.0, height - 1.001)
    return map_x, map_y.astype(np.float32)


def latlong_coords(directions: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap coordinates (float32 maps of directions' shape[:-1]) into a (height, width) lat-long grid."""
    return latlong_coords_of(directions[..., 0], directions[..., 1], directions[..., 2], height, width)


def remap_latlong(grid_map: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a (H, W[, C]) lat-long map, wrapping in longitude; maps must be 2D."""
    return cv2.remap(grid_map, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def sample_latlong(grid_map: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Lookup of a lat-long map at unit directions (h, w, 3) -> (h, w[, C])."""
    map_x, map_y = latlong_coords(directions, grid_map.shape[0], grid_map.shape[1])
    return remap_latlong(grid_map, map_x, map_y)


def _gradient_3d(field, directions: np.ndarray) -> np.ndarray:
    """Tangential gradient of a function of direction, by central differences in 3D (exact, also at poles)."""
    grad = np.zeros(directions.shape)
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = _FD_STEP
        grad[..., axis] = (field(directions + step) - field(directions - step)) / (2 * _FD_STEP)
    radial = (grad * directions).sum(axis=-1, keepdims=True)
    return grad - radial * directions


def _lat_lon_gradient(values: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangential gradient of grid values by differences along the grid, and cos(latitude) (its conditioning)."""
    height, width = values.shape
    d_lat = np.gradient(values, np.pi / (height - 1), axis=0)
    d_lon = (np.roll(values, -1, axis=1) - np.roll(values, 1, axis=1)) / (2 * 2 * np.pi / width)
    lat = np.arcsin(np.clip(directions[..., 2], -1, 1))
    lon = np.arctan2(directions[..., 1], directions[..., 0])
    cos_lat = np.cos(lat)
    e_lon = np.stack([-np.sin(lon), np.cos(lon), np.zeros_like(lon)], axis=-1)
    e_lat = np.stack([-np.sin(lat) * np.cos(lon), -np.sin(lat) * np.sin(lon), cos_lat], axis=-1)
    grad = d_lat[..., None] * e_lat + (d_lon / np.maximum(cos_lat, 1e-6))[..., None] * e_lon
    return grad, cos_lat


def _geometry_gradient(field, values: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Grid differences where the lat-long grid is well conditioned, 3D differences in the polar caps.

    Evaluating the field six more times everywhere was most of an organ's build time.
    """
    grad, cos_lat = _lat_lon_gradient(values, directions)
    polar_rows = np.nonzero(cos_lat[:, 0] < 0.5)[0]
    grad[polar_rows] = _gradient_3d(field, directions[polar_rows])
    return grad


def _gradient_latlong(values: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Tangential gradient of a fine texture field, faded out at the poles where grid differences are singular."""
    grad, cos_lat = _lat_lon_gradient(values, directions)
    return smoothstep(0.03, 0.12, cos_lat)[..., None] * grad


class RadiusField:
    """R(u) of one organ (metres) for unit directions: an ellipsoid, bent by low-frequency noise, with rugae."""

    def __init__(self, domain: Domain, rng: np.random.Generator):
        jitter = 1.0 + domain.axes_jitter * rng.uniform(-1.0, 1.0, size=3)
        self.axes = np.asarray(domain.axes_m, dtype=np.float64) * jitter
        self.domain = domain
        self.fold_count = int(rng.integers(domain.fold_count[0], domain.fold_count[1] + 1))
        self.fold_phase = float(rng.uniform(0, 2 * np.pi))
        self.shape_noise = NoiseField(rng, 1.2, octaves=2)
        self.meander_noise = NoiseField(rng, 1.5, octaves=2)
        self.envelope_noise = NoiseField(rng, 1.0)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        d = self.domain
        u = points / np.linalg.norm(points, axis=-1, keepdims=True)
        ellipsoid = 1.0 / np.sqrt(((u / self.axes) ** 2).sum(axis=-1))
        radius = ellipsoid * (1.0 + d.shape_variation * np.tanh(self.shape_noise(u) / 2))
        around = np.arctan2(u[..., 2], u[..., 1])
        phase = self.fold_count * around + self.fold_phase + d.fold_meander_rad * self.meander_noise(u)
        ridge = ((1.0 + np.cos(phase)) / 2.0) ** d.fold_sharpness
        envelope = smoothstep(0.15, 0.6, np.hypot(u[..., 1], u[..., 2])) * (
            0.55 + 0.45 * np.tanh(self.envelope_noise(u))
        )
        return radius - d.fold_amplitude_m * envelope * ridge


@dataclass
class Organ:
    """Maps of one organ instance; everything a renderer needs, and nothing random left to draw."""

    domain: Domain
    seed: int
    geometry_static: np.ndarray  # (Hg, Wg, 4) float32: R, then its tangential gradient (metres per radian)
    geometry_cos: np.ndarray  # (Hg, Wg, 4) deformation mode multiplied by cos(omega t)
    geometry_sin: np.ndarray  # (Hg, Wg, 4) deformation mode multiplied by sin(omega t)
    appearance: np.ndarray  # (Ht, Wt, 4) float32: linear albedo RGB, wetness
    relief_gradient: np.ndarray  # (Ht, Wt, 3) float32: tangential gradient of the fine relief
    axes_m: np.ndarray
    max_slope: float  # max |grad R| / R over the wall: bounds the safe ray-marching step

    def geometry_at(self, time_s: float) -> np.ndarray:
        """The (R, grad R) map at time t, deformation included."""
        amplitude = self.domain.deformation_amplitude
        if amplitude == 0.0:
            return self.geometry_static
        phase = 2 * np.pi * time_s / self.domain.deformation_period_s
        return (
            self.geometry_static
            + np.float32(amplitude * np.cos(phase)) * self.geometry_cos
            + np.float32(amplitude * np.sin(phase)) * self.geometry_sin
        )

    def radius(self, directions: np.ndarray, time_s: float) -> np.ndarray:
        """Wall radius (metres) along unit directions (..., 3) at time t."""
        dirs = np.asarray(directions, dtype=np.float32)
        flat = dirs.reshape(-1, 1, 3)
        r = sample_latlong(np.ascontiguousarray(self.geometry_at(time_s)[..., 0]), flat)
        return r.reshape(dirs.shape[:-1])

    def radius_over_time(self, directions: np.ndarray, times_s: np.ndarray) -> np.ndarray:
        """Wall radius along unit directions (N, P, 3), each row i at its own time times_s[i] -> (N, P).

        The wall is linear in the three maps, so they are sampled once for all rows and combined per time
        (one geometry_at per time would rebuild the whole map each time).
        """
        dirs = np.asarray(directions, dtype=np.float32)
        r = sample_latlong(np.ascontiguousarray(self.geometry_static[..., 0]), dirs)
        amplitude = self.domain.deformation_amplitude
        if amplitude == 0.0:
            return r
        phase = (2 * np.pi * np.asarray(times_s, dtype=np.float64) / self.domain.deformation_period_s)[:, None]
        r_cos = sample_latlong(np.ascontiguousarray(self.geometry_cos[..., 0]), dirs)
        r_sin = sample_latlong(np.ascontiguousarray(self.geometry_sin[..., 0]), dirs)
        return r + amplitude * (np.cos(phase) * r_cos + np.sin(phase) * r_sin)

    def contains_over_time(self, points: np.ndarray, times_s: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """`contains` for points (N, P, 3) where row i is taken at time times_s[i] -> (N, P) booleans."""
        pts = np.asarray(points, dtype=np.float64)
        norm = np.linalg.norm(pts, axis=-1)
        dirs = pts / np.maximum(norm, 1e-12)[..., None]
        return norm + margin_m < self.radius_over_time(dirs, times_s)

    def contains(self, points: np.ndarray, time_s: float, margin_m: float = 0.0) -> np.ndarray:
        """Whether points (..., 3) lie inside the cavity with at least `margin_m` of radial clearance."""
        pts = np.asarray(points, dtype=np.float64)
        inside = self.contains_over_time(pts.reshape(1, -1, 3), np.array([time_s]), margin_m)
        return inside.reshape(pts.shape[:-1])


def make_organ(domain: Domain, seed: int, texture_width: int = 1024) -> Organ:
    """Build an organ instance from a domain preset and a seed (deterministic)."""
    rng = np.random.default_rng(seed)
    field = RadiusField(domain, rng)
    geo_dirs = latlong_grid(*GEOMETRY_GRID)
    radius = field(geo_dirs)
    grad = _geometry_gradient(field, radius, geo_dirs)
    static = np.concatenate([radius[..., None], grad], axis=-1)

    modes = []
    for _ in range(2):  # two deformation modes in quadrature: a slow travelling wave of the wall
        mode_field = NoiseField(rng, 1.3)
        mode = lambda p, f=mode_field: np.tanh(f(p / np.linalg.norm(p, axis=-1, keepdims=True)))  # noqa: E731
        values = mode(geo_dirs)
        mode_grad = _geometry_gradient(mode, values, geo_dirs)
        modes.append(
            np.concatenate(
                [(radius * values)[..., None], grad * values[..., None] + radius[..., None] * mode_grad], axis=-1
            )
        )

    slope = np.linalg.norm(grad, axis=-1) / radius
    appearance, relief_gradient = _tissue_maps(domain, rng, texture_width, field)
    return Organ(
        domain=domain,
        seed=seed,
        geometry_static=static.astype(np.float32),
        geometry_cos=modes[0].astype(np.float32),
        geometry_sin=modes[1].astype(np.float32),
        appearance=appearance,
        relief_gradient=relief_gradient,
        axes_m=field.axes,
        max_slope=float(slope.max()),
    )


def _tissue_maps(
    domain: Domain, rng: np.random.Generator, width: int, field: RadiusField
) -> tuple[np.ndarray, np.ndarray]:
    """Albedo, wetness and fine relief of the mucosa on a lat-long grid of the given width."""
    if width < 64 or width % 2:
        raise ValueError(f"texture_width must be an even number >= 64, got {width}")
    dirs = latlong_grid(width // 2 + 1, width)
    colour = NoiseField(rng, 2.0, octaves=3)(dirs)
    mottle = NoiseField(rng, domain.mottling_frequency, octaves=3, smooth=False)(dirs)
    vessels_coarse = NoiseField(rng, 5.0, octaves=2, smooth=False)(dirs)
    vessels_fine = NoiseField(rng, 13.0, octaves=1, smooth=False)(dirs)
    wet = NoiseField(rng, 3.0, octaves=2)(dirs)
    relief = NoiseField(rng, domain.relief_frequency, octaves=2)(dirs)

    base = np.asarray(domain.base_color)
    secondary = np.asarray(domain.secondary_color)
    mix = (domain.color_variation * smoothstep(-1.5, 1.5, colour))[..., None]
    albedo = base * (1 - mix) + secondary * mix
    albedo = albedo * (1.0 + domain.mottling * np.tanh(mottle / 1.5))[..., None]
    vessel = (
        np.maximum(
            np.exp(-((vessels_coarse / domain.vessel_width) ** 2)),
            0.6 * np.exp(-((vessels_fine / (0.7 * domain.vessel_width)) ** 2)),
        )[..., None]
        * domain.vessel_contrast
    )
    albedo = albedo * (1 - vessel) + np.asarray(domain.vessel_color) * vessel
    wetness = 1.0 - domain.wetness_patchiness * smoothstep(-0.6, 0.6, wet)
    appearance = np.concatenate([np.clip(albedo, 0.0, 1.0), wetness[..., None]], axis=-1)

    relief_m = domain.relief_amplitude_m * relief
    relief_gradient = _gradient_latlong(relief_m, dirs)
    return appearance.astype(np.float32), relief_gradient.astype(np.float32)
