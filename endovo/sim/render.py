"""Rendering of one frame from inside an organ: ray casting, shading, blur and the sensor.

The light is a point source at the camera centre (as on a capsule), with inverse-square fall-off and an LED
cone; tissue is Lambertian plus a Blinn-Phong specular lobe (wet mucosa or plastic); the lens vignettes;
motion blur averages the image along the per-pixel flow over the exposure; the sensor adds shot and read
noise, tone-maps, quantises and optionally JPEG-compresses.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from endovo.camera import CameraModel
from endovo.sim.domain import Domain
from endovo.sim.organ import Organ, latlong_coords_of, remap_latlong

NEWTON_STEPS = 6
EXTRA_STEPS = 40
CONVERGED_M = 2e-6


class _Rays:
    """World rays as separate component planes: numpy is much faster on planes than on (..., 3) axes."""

    def __init__(self, centre: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> None:
        self.cx, self.cy, self.cz = (np.float32(c) for c in centre)
        self.x, self.y, self.z = x, y, z

    def subset(self, index: tuple[np.ndarray, ...]) -> _Rays:
        return _Rays(
            np.array([self.cx, self.cy, self.cz]),
            self.x[index][:, None],
            self.y[index][:, None],
            self.z[index][:, None],
        )


class Renderer:
    """Renders one camera inside one organ; per-pixel rays and lens terms are computed once."""

    def __init__(self, organ: Organ, camera: CameraModel) -> None:
        self.organ = organ
        self.camera = camera
        self.domain: Domain = organ.domain
        self.rays = camera.pixel_rays().astype(np.float32)
        cos_axis = self.rays[..., 2]
        self.lens = (cos_axis ** (4.0 * self.domain.vignetting)) * (cos_axis**self.domain.led_falloff)
        # Safe sphere-tracing factor: the Euclidean distance to the wall is at least the radial gap / sqrt(1+L^2).
        self.relax = np.float32(min(0.9, 0.95 / np.sqrt(1.0 + organ.max_slope**2)))
        h, w = self.rays.shape[:2]
        self._grid_u, self._grid_v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))

    def world_rays(self, pose_wc: np.ndarray) -> _Rays:
        rotation = pose_wc[:3, :3].astype(np.float32)
        r = self.rays
        planes = [
            r[..., 0] * rotation[i, 0] + r[..., 1] * rotation[i, 1] + r[..., 2] * rotation[i, 2] for i in range(3)
        ]
        return _Rays(pose_wc[:3, 3], *planes)

    def _sample(self, t: np.ndarray, rays: _Rays, geometry: np.ndarray):
        """Wall sample (R and its gradient) in the direction of the points at distance t along the rays."""
        px = rays.cx + t * rays.x
        py = rays.cy + t * rays.y
        pz = rays.cz + t * rays.z
        r = np.sqrt(px * px + py * py + pz * pz)
        map_x, map_y = latlong_coords_of(px, py, pz / r, *geometry.shape[:2])
        wall = remap_latlong(geometry, map_x, map_y)
        return (px, py, pz, r), wall

    def _newton(self, t: np.ndarray, rays: _Rays, geometry: np.ndarray):
        """One safeguarded Newton step on g(t) = R(u(t)) - |p(t)|, clamped to [relax*g, 8g] inside the wall."""
        (px, py, pz, r), wall = self._sample(t, rays, geometry)
        gap = wall[..., 0] - r
        inv_r = 1.0 / r
        # dg/dt = grad R . d / |p| - u . d  (grad R is tangential, in metres per radian)
        grad_dot = wall[..., 1] * rays.x + wall[..., 2] * rays.y + wall[..., 3] * rays.z
        radial_dot = (px * rays.x + py * rays.y + pz * rays.z) * inv_r
        slope = grad_dot * inv_r - radial_dot
        newton = gap / np.maximum(-slope, np.float32(1e-3))
        newton = np.where(slope < -1e-3, newton, self.relax * gap)
        step = np.where(gap > 0, np.clip(newton, self.relax * gap, 8 * gap), np.clip(newton, 8 * gap, 0.0))
        return t + step, gap

    def cast(self, pose_wc: np.ndarray, time_s: float) -> tuple[np.ndarray, _Rays, tuple, np.ndarray]:
        """Distances t (metres) along unit world rays to the wall; also the rays, hit point and wall sample."""
        geometry = self.organ.geometry_at(time_s)
        rays = self.world_rays(pose_wc)
        t = np.zeros(self.rays.shape[:2], dtype=np.float32)
        for _ in range(NEWTON_STEPS):
            t, gap = self._newton(t, rays, geometry)
        unconverged = np.abs(gap) > CONVERGED_M
        if unconverged.any():  # grazing rays converge slowly: finish them on the compacted subset
            index = np.nonzero(unconverged)
            t_sub, rays_sub = t[index][:, None], rays.subset(index)
            for _ in range(EXTRA_STEPS):
                t_sub, gap_sub = self._newton(t_sub, rays_sub, geometry)
                if np.all(np.abs(gap_sub) <= CONVERGED_M):
                    break
            t[index] = t_sub[:, 0]
        point, wall = self._sample(t, rays, geometry)
        return t, rays, point, wall

    def radiance(self, pose_wc: np.ndarray, time_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linear RGB image before the lens and sensor, the z-depth (metres) and the world hit points (3, H, W)."""
        d = self.domain
        t, rays, (px, py, pz, r), wall = self.cast(pose_wc, time_s)
        map_x, map_y = latlong_coords_of(px, py, pz / r, *self.organ.appearance.shape[:2])
        tissue = remap_latlong(self.organ.appearance, map_x, map_y)
        relief = remap_latlong(self.organ.relief_gradient, map_x, map_y)
        inv_r = 1.0 / r
        # outward normal of |p| - R(p/|p|) = 0 is u - grad R / |p|
        nx = px * inv_r - (wall[..., 1] + relief[..., 0]) * inv_r
        ny = py * inv_r - (wall[..., 2] + relief[..., 1]) * inv_r
        nz = pz * inv_r - (wall[..., 3] + relief[..., 2]) * inv_r
        cos_incidence = (nx * rays.x + ny * rays.y + nz * rays.z) / np.sqrt(nx * nx + ny * ny + nz * nz)
        cos_incidence = np.clip(cos_incidence, 0.0, 1.0)
        falloff = np.float32(d.light_power) / np.maximum(t, np.float32(1e-4)) ** 2
        shade = cos_incidence * falloff
        specular = np.float32(d.specular_strength) * tissue[..., 3] * cos_incidence ** np.float32(d.shininess) * falloff
        linear = tissue[..., :3] * shade[..., None] + specular[..., None]
        depth = t * self.rays[..., 2]
        return linear, depth, np.stack([px, py, pz])

    def render(
        self,
        pose_at: Callable[[np.ndarray], np.ndarray],
        time_s: float,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 frame and float32 z-depth (metres) for the pose at the middle of the exposure.

        `pose_at(times)` returns camera-to-world poses (N, 4, 4); it is sampled over the exposure for blur.
        """
        d = self.domain
        pose = pose_at(np.array([time_s]))[0]
        linear, depth, points = self.radiance(pose, time_s)
        if d.exposure_time_s > 0 and d.blur_samples > 1:
            offsets = (np.linspace(0.0, 1.0, d.blur_samples) - 0.5) * d.exposure_time_s
            linear = self._motion_blur(linear, points, pose_at(time_s + offsets))
        linear = linear * self.lens[..., None]
        noisy = linear + rng.standard_normal(linear.shape).astype(np.float32) * np.sqrt(
            d.noise_shot * np.maximum(linear, 0.0) + d.noise_read**2
        )
        tone = 1.0 - np.exp(-np.clip(noisy, 0.0, None) * 1.3)  # soft shoulder instead of hard clipping
        if not np.isfinite(tone).all():
            raise FloatingPointError(f"non-finite radiance at t={time_s:.3f} s: the renderer produced NaN or inf")
        rgb = np.round(255.0 * tone ** (1 / 2.2)).astype(np.uint8)
        if d.jpeg_quality is not None:
            ok, encoded = cv2.imencode(
                ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, d.jpeg_quality]
            )
            if not ok:
                raise RuntimeError("JPEG encoding failed")
            rgb = cv2.cvtColor(cv2.imdecode(encoded, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        return rgb, depth

    def _motion_blur(self, linear: np.ndarray, points: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Average of the image displaced by the flow each exposure sub-pose induces (first-order gather)."""
        accumulated = np.zeros_like(linear)
        for pose in poses:
            with np.errstate(over="ignore", invalid="ignore"):
                u, v = self._project_world(points, pose)
            # a point that crosses the image plane during the exposure has no finite projection: it keeps its
            # mid-exposure pixel (no displacement) rather than sampling from an infinite coordinate (NaN)
            bad = ~(np.isfinite(u) & np.isfinite(v))
            if bad.any():
                u = np.where(bad, self._grid_u, u)
                v = np.where(bad, self._grid_v, v)
            accumulated += cv2.remap(
                linear, 2 * self._grid_u - u, 2 * self._grid_v - v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
        return accumulated / np.float32(len(poses))

    def _project_world(self, points: np.ndarray, pose_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates of world points (3, H, W) in the camera at pose_wc.

        The radial-tangential model written out on planes: cv2.projectPoints computes Jacobians we do not need
        and was most of the frame time. tests/test_camera.py checks this against cv2.projectPoints.
        """
        return project_planes(self.camera, points, pose_wc)


def project_planes(camera: CameraModel, points: np.ndarray, pose_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distorted pixel coordinates (u, v) of world points given as planes (3, ...) for a camera at pose_wc."""
    rotation = pose_wc[:3, :3].astype(np.float32)
    offset = [points[i] - np.float32(pose_wc[i, 3]) for i in range(3)]
    # camera coordinates: R^T (p - c)
    xc, yc, zc = (
        offset[0] * rotation[0, i] + offset[1] * rotation[1, i] + offset[2] * rotation[2, i] for i in range(3)
    )
    zc = np.maximum(zc, np.float32(1e-5))
    x, y = xc / zc, yc / zc
    k1, k2, p1, p2, k3 = (np.float32(c) for c in camera.distortion)
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.float32(camera.fx) * xd + np.float32(camera.cx), np.float32(camera.fy) * yd + np.float32(camera.cy)
