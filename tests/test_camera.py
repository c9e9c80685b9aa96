"""endovo.camera on the real camera presets: validation, scaling, rays, projection, distortion checks.

The simulator renders at a fraction of each camera's resolution, so `scaled()` must keep the lens (field of
view, distortion) exactly; the ground-truth depth and every warp in the tests rely on pixel_rays and project
being inverse to each other; the renderer's hand-written projection must equal OpenCV's.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bench.config import build
from endovo.camera import CameraModel, camera_from_preset, check_distortion_monotonic
from endovo.sim.render import project_planes

PRESETS = ("naneye", "misumi_v3506", "misumi_v5506", "potensic_mini")


@pytest.fixture(scope="module")
def cameras(smoke_cfg) -> dict[str, CameraModel]:
    """The four camera presets from conf/camera/, at native resolution."""
    return {name: build(smoke_cfg, f"data.cameras.{name}") for name in PRESETS}


def ray_angle_deg(camera: CameraModel, a: tuple[float, float], b: tuple[float, float]) -> float:
    """Angle between the viewing rays through two (sub)pixel positions."""
    normalized = camera.undistort_pixels(np.array([a, b], dtype=np.float64))
    rays = np.concatenate([normalized, np.ones((2, 1))], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return math.degrees(math.acos(float(np.clip(rays[0] @ rays[1], -1.0, 1.0))))


def edge_angles(camera: CameraModel) -> tuple[float, float, float]:
    """Horizontal, vertical and diagonal angles between the image's outer edges (pixel boundaries at -0.5)."""
    w, h = camera.width - 0.5, camera.height - 0.5
    return (
        ray_angle_deg(camera, (-0.5, camera.cy), (w, camera.cy)),
        ray_angle_deg(camera, (camera.cx, -0.5), (camera.cx, h)),
        ray_angle_deg(camera, (-0.5, -0.5), (w, h)),
    )


def base_camera(**changes) -> CameraModel:
    params = dict(width=64, height=48, fx=40.0, fy=40.0, cx=31.5, cy=23.5)
    params.update(changes)
    return CameraModel(**params)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"cx": -1.0}, "principal point"),
        ({"cx": 64.0}, "principal point"),
        ({"cy": 0.0}, "principal point"),
        ({"cy": 60.0}, "principal point"),
        ({"fx": 0.0}, "focal"),
        ({"fy": -5.0}, "focal"),
        ({"distortion": (0.1, 0.0, 0.0, 0.0)}, "distortion"),
        ({"distortion": (0.1, 0.0, 0.0, 0.0, 0.0, 0.0)}, "distortion"),
        ({"distortion": (float("nan"), 0.0, 0.0, 0.0, 0.0)}, "distortion"),
        ({"width": 0}, "size"),
        ({"fps": 0.0}, "fps"),
        ({"model": "fisheye"}, "pinhole"),
    ],
)
def test_camera_model_rejects_invalid_parameters(changes: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        base_camera(**changes)


def test_camera_dict_round_trip_and_unknown_keys() -> None:
    camera = base_camera(distortion=(-0.1, 0.01, 0.001, -0.002, 0.0), name="x", fps=44.0)
    assert CameraModel.from_dict(camera.to_dict()) == camera
    with pytest.raises(ValueError, match="unknown camera keys"):
        CameraModel.from_dict({**camera.to_dict(), "skew": 0.0})


@pytest.mark.parametrize("name", PRESETS)
def test_preset_edge_ray_is_half_the_field_of_view(smoke_cfg, cameras, name: str) -> None:
    """camera_from_preset: the rays through the left and right image edges are hfov/2 off the optical axis."""
    camera = cameras[name]
    hfov = float(smoke_cfg.data.cameras[name].hfov_deg)
    for u in (-0.5, camera.width - 0.5):
        assert ray_angle_deg(camera, (camera.cx, camera.cy), (u, camera.cy)) == pytest.approx(hfov / 2, abs=1e-6)
    assert camera.cx == (camera.width - 1) / 2 and camera.cy == (camera.height - 1) / 2
    assert camera.fx == camera.fy


def boundary_points(camera: CameraModel) -> np.ndarray:
    """Corners and edge midpoints of the image's outer boundary (pixel edges at -0.5 and size - 0.5)."""
    xs = (-0.5, camera.width / 2 - 0.5, camera.width - 0.5)
    ys = (-0.5, camera.height / 2 - 0.5, camera.height - 0.5)
    return np.array([(x, y) for x in xs for y in ys if (x, y) != (xs[1], ys[1])], dtype=np.float64)


def unit_rays(camera: CameraModel, pixels: np.ndarray) -> np.ndarray:
    rays = np.concatenate([camera.undistort_pixels(pixels), np.ones((len(pixels), 1))], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("width", [48, 64, 37])
def test_scaled_keeps_the_field_of_view(cameras, name: str, width: int) -> None:
    """The render-resolution camera sees the same cone as the native one.

    Compared are the rays through the image's outer boundary (corners, edge midpoints), each with the native
    camera's ray through the same point of the image, and the edge-to-edge angles. Pixel centres are not
    compared: those of a 48 px image sit half a (large) pixel inside the boundary, so their rays are
    legitimately ~1 degree further in. Width 37 gives a height whose rounding makes the x and y scales differ.
    """
    native = cameras[name]
    small = native.scaled(width / native.width)
    assert small.width == width
    assert small.distortion == native.distortion
    for scaled_angle, native_angle in zip(edge_angles(small), edge_angles(native)):
        assert scaled_angle == pytest.approx(native_angle, abs=0.1)
    boundary = boundary_points(small)
    scale = np.array([native.width / small.width, native.height / small.height])
    same_points_native = (boundary + 0.5) * scale - 0.5
    cosines = np.einsum("ni,ni->n", unit_rays(small, boundary), unit_rays(native, same_points_native))
    assert np.degrees(np.arccos(np.clip(cosines, -1.0, 1.0))).max() < 0.1
    with pytest.raises(ValueError):
        native.scaled(0.0)


@pytest.mark.parametrize("name", PRESETS)
def test_pixel_rays_reproject_onto_the_pixel_grid(cameras, name: str) -> None:
    """project(pixel_rays) returns every pixel centre (distortion inverted to 1e-6 px, corners included)."""
    for camera in (cameras[name].scaled(64 / cameras[name].width), cameras[name].scaled(0.25)):
        rays = camera.pixel_rays()
        assert rays.shape == (camera.height, camera.width, 3)
        np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-12)
        assert np.all(rays[..., 2] > 0)
        # x right, y down: the top-left ray points left and up
        assert rays[0, 0, 0] < 0 and rays[0, 0, 1] < 0 and rays[-1, -1, 0] > 0 and rays[-1, -1, 1] > 0
        u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
        pixels = camera.project(rays.reshape(-1, 3) * 0.03)  # any positive scale along the ray
        grid = np.stack([u, v], axis=-1).reshape(-1, 2)
        assert np.abs(pixels - grid).max() < 1e-6


def test_distortion_check_rejects_a_folding_lens(cameras) -> None:
    """k1 = -0.6 folds the image back before the corner of a wide-angle camera; mild barrel does not."""
    native = cameras["naneye"]
    folding = dataclasses.replace(native, distortion=(-0.6, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="not invertible"):
        check_distortion_monotonic(folding)
    with pytest.raises(ValueError, match="folds"):
        camera_from_preset("bad", 250, 250, 30.0, 110.0, (-0.6, 0.0, 0.0, 0.0, 0.0))
    for camera in cameras.values():
        check_distortion_monotonic(camera)  # the presets are fine
    # the same k1 with a narrow field of view never reaches the fold (corner radius 0.35 < fold at 0.50)
    narrow = base_camera(
        width=100, height=100, fx=200.0, fy=200.0, cx=49.5, cy=49.5, distortion=(-0.6, 0.0, 0.0, 0.0, 0.0)
    )
    check_distortion_monotonic(narrow)


@pytest.mark.parametrize("name", PRESETS)
def test_project_planes_matches_opencv(cameras, name: str) -> None:
    """The renderer's plane-wise radial-tangential projection equals cv2.projectPoints (float32, 1e-3 px)."""
    rng = np.random.default_rng(PRESETS.index(name))
    camera = cameras[name]
    camera = dataclasses.replace(camera, distortion=camera.distortion[:2] + (0.002, -0.001, 0.01))  # tangential, k3 too
    pose = np.eye(4)
    pose[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    pose[:3, 3] = rng.uniform(-0.03, 0.03, 3)
    # points that land inside the image, 5 mm to 10 cm in front of the camera
    pixels = rng.uniform([0, 0], [camera.width - 1, camera.height - 1], (2000, 2))
    depth = rng.uniform(0.005, 0.1, 2000)
    points_camera = np.concatenate([camera.undistort_pixels(pixels), np.ones((2000, 1))], axis=1) * depth[:, None]
    points_world = points_camera @ pose[:3, :3].T + pose[:3, 3]
    planes = points_world.T.reshape(3, 40, 50).astype(np.float32)
    u, v = project_planes(camera, planes, pose)
    assert u.dtype == np.float32 and u.shape == (40, 50)
    rotation_cw = pose[:3, :3].T
    rvec, _ = cv2.Rodrigues(rotation_cw)
    expected, _ = cv2.projectPoints(
        planes.reshape(3, -1).T.astype(np.float64), rvec, -rotation_cw @ pose[:3, 3], camera.matrix, camera.dist_coeffs
    )
    expected = expected.reshape(-1, 2)
    assert np.abs(u.reshape(-1) - expected[:, 0]).max() < 1e-3
    assert np.abs(v.reshape(-1) - expected[:, 1]).max() < 1e-3
    assert np.median(np.abs(expected - pixels)) < 1e-3  # the points do land inside the image, as meant
