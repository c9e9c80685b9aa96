"""Loader of C3VD / C3VDv2 registered sequences (Johns Hopkins Durr lab) into an in-memory Sequence.

Layouts of one sequence folder (detected from the files; a folder holding both is rejected):
    C3VD (v1 zips, e.g. cecum_t1_a/):
        <n>_color.png ...        8-bit RGB frames, 1350x1080; n = 0, 1, ... (unpadded in the zips, padding accepted)
        <nnnn>_depth.tiff ...    16-bit z-depth maps (also _normals.tiff, _flow.tiff, _occlusion.png: not loaded)
        pose.txt                 one line per frame, see below
    C3VDv2:
        rgb/NNNN.png, depth/NNNN_depth.tiff, pose.txt

pose.txt. Line n is the camera-to-world pose of frame n: 16 comma-separated numbers, the homogeneous 4x4 matrix
T flattened column by column (T00, T10, T20, T30, T01, ...), so values 13-15 are the translation and values 4,
8, 12, 16 are T's last row [0, 0, 0, 1]. The project pages say "flattened in row-major order"; that is the
row-major flattening of the transposed (row-vector) matrix: the renderer that wrote the files
(RenderingModule.cpp) prints glm's B[0][0], B[0][1], ..., which are column 0 first, and the official example
(python/exampleDataLoader.py) applies the matrix as `points @ M`. A line whose last row is not [0, 0, 0, 1] is
rejected, with a hint when the translation sits where a row-major file would put it, rather than read as a
wrong pose. Rotations must be rigid to 1e-4 (the files print 6 significant digits) and are re-orthonormalised
by scipy. Translations are millimetres (the unit of the depth maps and models) and become metres here.

Camera frame and time. C3VD's ray model (pixel2Ray in render/Render.cu) has x right, y down and z forward,
OpenCV's convention, so the poses need no axis change. The renderer samples pose n at n / 29.97 s (FPS in
RenderingModule.h), which gives the timestamps.

Depth. A value v is v / 65535 * 100 mm along the camera's z axis. v = 0 (no surface, the masked corners) and
v = 65535 (clamped at 100 mm or beyond) are not measurements, as exampleDataLoader.py treats them, and become 0
(unknown). Our copy stores 655350 units per metre by default: one C3VD step per unit, so nothing is rounded.

Camera model. C3VD is calibrated with Scaramuzza's omnidirectional model (render/Intrinsics.h): pixel (u, v)
has the ray (x, y, a0 + a2 r^2 + a3 r^3 + a4 r^4) with (x, y) = inv(A) (u - cx, v - cy), r = |(x, y)| and A the
stretch matrix of c, d, e (a1 is 0 by the model's convention and must be). exampleDataLoader.py writes A as
[[c, d], [e, 1]]; the renderer's glm::mat2(c, d, e, 1) is column-major, i.e. its transpose; both are within
0.3% of the identity for the CF-HQ190L. camera.yaml can only hold a pinhole with OpenCV radial-tangential
distortion, which cannot reach the ~127 degree horizontal field of view (nor the rays beyond 90 degrees in the
masked corners). camera.yaml therefore holds the model's paraxial pinhole, fx = c * a0, fy = a0, the same
principal point, no distortion (exact on the optical axis; the skew d or e times a0 is dropped), and is named
so: with the CF-HQ190L calibration its rays are 1 degree off 250 px from the centre and 22 degrees at the left
and right edges. Do not use it for geometry away from the centre; the full calibration is kept in meta.json
("omnidirectional_camera").

The calibration is read from a file in the C3VD renderer's config.ini syntax (`name=value` lines, `;` comments,
whitespace ignored; keys width, height, cx, cy, a0, a1, a2, a3, a4, c, d, e, others ignored), by default the
sequence folder's config.ini, or is the CF-HQ190L calibration published in DurrLab/C3VD's
python/exampleDataLoader.py (CFHQ190L_CALIBRATION).
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from endovo.camera import CameraModel
from endovo.data.errors import DatasetError
from endovo.data.format import decode_rgb, size_checked
from endovo.data.sequence import FileFrames, Sequence
from endovo.data.source_files import list_numbered, read_lines, read_uint16_image

POSES_FILE = "pose.txt"
CONFIG_FILE = "config.ini"
C3VD_FPS = 29.97  # RenderingModule.h: pose n is sampled at n / FPS
MM_PER_M = 1000.0
DEPTH_MAX_VALUE = 65535  # 100 mm; also the value of every depth clamped at 100 mm
DEPTH_MAX_M = 0.1
DEPTH_UNITS_PER_METRE = DEPTH_MAX_VALUE / DEPTH_MAX_M  # 655350: the lossless depth_scale for our copy
ROTATION_TOLERANCE = 1e-4
LAST_ROW_TOLERANCE = 1e-6
CFHQ190L = "cfhq190l"
PARAXIAL_NOTE = (
    "camera.yaml holds the paraxial pinhole of C3VD's omnidirectional (Scaramuzza) calibration: fx = c*a0, "
    "fy = a0, no distortion; exact on the optical axis only (CF-HQ190L: 1 degree off 250 px from the centre, "
    "22 degrees at the image's left and right edges); the full model is in omnidirectional_camera"
)
DEPTH_NOTE = "C3VD depth 0 (no surface) and 65535 (clamped at >= 100 mm) are stored as unknown (0)"

# The frame patterns of the two layouts: (folder relative to the sequence, rgb pattern, depth folder, depth pattern)
LAYOUTS: dict[str, tuple[str, re.Pattern[str], str, re.Pattern[str]]] = {
    "c3vd": (".", re.compile(r"^(\d+)_color\.png$"), ".", re.compile(r"^(\d+)_depth\.tiff$")),
    "c3vdv2": ("rgb", re.compile(r"^(\d+)\.png$"), "depth", re.compile(r"^(\d+)_depth\.tiff$")),
}


@dataclass(frozen=True)
class OmniCalibration:
    """Scaramuzza omnidirectional intrinsics as C3VD's renderer takes them (render/Intrinsics.h)."""

    width: int
    height: int
    cx: float
    cy: float
    a0: float
    a1: float
    a2: float
    a3: float
    a4: float
    c: float
    d: float
    e: float

    def paraxial_pinhole(self, fps: float = C3VD_FPS) -> CameraModel:
        """The pinhole that agrees with the model on the optical axis (see the module docstring)."""
        return CameraModel(
            self.width, self.height, self.c * self.a0, self.a0, self.cx, self.cy, fps=fps, name="c3vd_paraxial_pinhole"
        )

    def to_dict(self) -> dict[str, float | int | str]:
        return {"model": "scaramuzza_omnidirectional", **asdict(self)}


# DurrLab/C3VD python/exampleDataLoader.py: the Olympus CF-HQ190L of the C3VD registered videos, 1350x1080.
CFHQ190L_CALIBRATION = OmniCalibration(
    width=1350,
    height=1080,
    cx=678.544839263292,
    cy=542.975887548343,
    a0=769.243600037458,
    a1=0.0,
    a2=-0.000812770624150226,
    a3=6.25674244578925e-07,
    a4=-1.19662182144280e-09,
    c=0.999986882249990,
    d=0.00288273829525059,
    e=-0.00296316513429569,
)

_INTEGER_KEYS = ("width", "height")
_FLOAT_KEYS = ("cx", "cy", "a0", "a1", "a2", "a3", "a4", "c", "d", "e")


def read_omni_calibration(path: str | Path) -> OmniCalibration:
    """Omnidirectional intrinsics from a file in the C3VD renderer's config.ini syntax, strictly validated."""
    path = Path(path)
    found: dict[str, tuple[str, int]] = {}
    for line_no, raw in enumerate(read_lines(path), start=1):
        text = "".join(raw.split())  # the renderer's parser drops all whitespace
        if not text or text.startswith(";"):
            continue
        if "=" not in text:
            raise DatasetError(path, f"expected `name=value`, found {raw.strip()!r}", line_no)
        key, entry = text.split("=", 1)
        if key not in _INTEGER_KEYS + _FLOAT_KEYS:
            continue  # hand-eye matrices, model transform...: not camera intrinsics
        if key in found:
            raise DatasetError(path, f"{key} is set twice (first on line {found[key][1]})", line_no)
        found[key] = (entry, line_no)
    required = set(_INTEGER_KEYS + _FLOAT_KEYS) - {"a1"}  # a1 is 0 by convention and may be left out
    missing = sorted(required - set(found))
    if missing:
        raise DatasetError(path, f"missing omnidirectional camera parameters {missing}")
    values: dict[str, float | int] = {"a1": 0.0}
    for key, (entry, line_no) in found.items():
        try:
            number = float(entry)
        except ValueError:
            raise DatasetError(path, f"{key}: {entry!r} is not a number", line_no) from None
        if not math.isfinite(number):
            raise DatasetError(path, f"{key}: non-finite value", line_no)
        if key in _INTEGER_KEYS:
            if number != int(number) or number <= 0:
                raise DatasetError(path, f"{key} must be a positive whole number of pixels, got {entry}", line_no)
            number = int(number)
        values[key] = number
    if values["a1"] != 0.0:
        # The renderer that produced the depth maps ignores a1 (pixel2Ray uses 0 * rho), so a calibration with a
        # non-zero a1 is not the one the ground truth was rendered with.
        raise DatasetError(path, f"a1 must be 0 (the C3VD model excludes it), got {values['a1']}", found["a1"][1])
    cal = OmniCalibration(**values)  # type: ignore[arg-type]
    if not cal.a0 > 0:
        raise DatasetError(path, f"a0 must be positive (the camera looks along +z), got {cal.a0}", found["a0"][1])
    if not (0.0 < cal.cx < cal.width and 0.0 < cal.cy < cal.height):
        raise DatasetError(
            path, f"centre ({cal.cx}, {cal.cy}) lies outside the {cal.width}x{cal.height} image", found["cx"][1]
        )
    if abs(cal.c - cal.d * cal.e) < 1e-9:
        raise DatasetError(path, f"stretch matrix [[c, d], [e, 1]] is singular (c={cal.c}, d={cal.d}, e={cal.e})")
    return cal


def _resolve_calibration(root: Path, calibration: OmniCalibration | str | Path | None) -> tuple[OmniCalibration, str]:
    """The calibration and where it came from (for messages and meta.json)."""
    if isinstance(calibration, OmniCalibration):
        return calibration, "given"
    if isinstance(calibration, str) and calibration == CFHQ190L:
        return CFHQ190L_CALIBRATION, "DurrLab/C3VD python/exampleDataLoader.py (CF-HQ190L)"
    if calibration is None:
        if not (root / CONFIG_FILE).is_file():
            raise DatasetError(
                root,
                f"no camera calibration: the folder has no {CONFIG_FILE}; pass calibration= (data.calibration): a "
                f"config.ini-style file with width, height, cx, cy, a0-a4, c, d, e, or {CFHQ190L!r} for the "
                "CF-HQ190L calibration published with C3VD",
            )
        calibration = root / CONFIG_FILE
    path = Path(calibration)
    return read_omni_calibration(path), str(path)


def read_c3vd_poses(path: Path) -> tuple[np.ndarray, list[int]]:
    """pose.txt as (N, 4, 4) camera-to-world poses in metres, and the line number of each, strictly validated."""
    poses: list[np.ndarray] = []
    line_numbers: list[int] = []
    for line_no, raw in enumerate(read_lines(path), start=1):
        if not raw.strip():
            continue
        fields = [f.strip() for f in raw.split(",")]
        if len(fields) != 16:
            raise DatasetError(path, f"expected 16 comma-separated values (a 4x4 pose), found {len(fields)}", line_no)
        try:
            values = np.array([float(f) for f in fields])
        except ValueError as exc:
            raise DatasetError(path, f"not a number ({exc})", line_no) from None
        if not np.all(np.isfinite(values)):
            raise DatasetError(path, "non-finite value", line_no)
        pose = values.reshape(4, 4, order="F")  # column-major: values 0-3 are the first column
        if np.max(np.abs(pose[3] - [0.0, 0.0, 0.0, 1.0])) > LAST_ROW_TOLERANCE:
            hint = ""
            if np.max(np.abs(pose[:3, 3])) <= LAST_ROW_TOLERANCE and abs(pose[3, 3] - 1.0) <= LAST_ROW_TOLERANCE:
                hint = "; the translation is in values 4, 8, 12 as in a row-major file, but C3VD writes column-major"
            raise DatasetError(
                path,
                f"last row of the column-major 4x4 pose (values 4, 8, 12, 16) is {pose[3].tolist()}, "
                f"not [0, 0, 0, 1]{hint}",
                line_no,
            )
        rotation = pose[:3, :3]
        orthogonality = float(np.max(np.abs(rotation.T @ rotation - np.eye(3))))
        determinant = float(np.linalg.det(rotation))
        if orthogonality > ROTATION_TOLERANCE or abs(determinant - 1.0) > ROTATION_TOLERANCE:
            raise DatasetError(
                path,
                f"rotation is not rigid (max |R^T R - I| = {orthogonality:.2e}, det = {determinant:.6f})",
                line_no,
            )
        clean = np.eye(4)
        clean[:3, :3] = Rotation.from_matrix(rotation).as_matrix()  # nearest rotation to the 6-digit print
        clean[:3, 3] = pose[:3, 3] / MM_PER_M
        poses.append(clean)
        line_numbers.append(line_no)
    if not poses:
        raise DatasetError(path, "no poses")
    return np.stack(poses), line_numbers


def _detect_layout(root: Path) -> str:
    flat = any(LAYOUTS["c3vd"][1].match(p.name) for p in root.iterdir())
    v2 = (root / "rgb").is_dir()
    if flat and v2:
        raise DatasetError(root, "holds both <n>_color.png frames (C3VD) and an rgb/ folder (C3VDv2): ambiguous")
    if not (flat or v2):
        raise DatasetError(root, "no frames: expected <n>_color.png (C3VD) or rgb/NNNN.png (C3VDv2)")
    return "c3vdv2" if v2 else "c3vd"


def decode_c3vd_depth(path: Path) -> np.ndarray:
    """A C3VD 16-bit depth TIFF as (H, W) float32 metres, 0 where C3VD has no measurement."""
    image = read_uint16_image(path, "TIFF")
    valid = (image > 0) & (image < DEPTH_MAX_VALUE)
    return np.where(valid, image.astype(np.float32) / np.float32(DEPTH_UNITS_PER_METRE), np.float32(0.0))


def load_c3vd(
    path: str | Path,
    calibration: OmniCalibration | str | Path | None = None,
    with_depth: bool = True,
) -> Sequence:
    """A C3VD or C3VDv2 registered sequence folder as a Sequence (OpenCV frames, metres, 29.97 fps).

    calibration: an OmniCalibration, the path of a config.ini-style file, "cfhq190l" for the calibration
    published with C3VD, or None for the folder's config.ini. Depth is loaded when with_depth is set and the
    folder has depth maps; then every frame must have one.
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(root, "dataset folder not found")
    layout = _detect_layout(root)
    rgb_folder, rgb_pattern, depth_folder, depth_pattern = LAYOUTS[layout]
    frames = list_numbered(root / rgb_folder, rgb_pattern, "frame")
    poses_path = root / POSES_FILE
    poses, line_numbers = read_c3vd_poses(poses_path)
    if len(poses) > len(frames):
        raise DatasetError(poses_path, f"{len(poses)} poses but only {len(frames)} frames", line_numbers[len(frames)])
    if len(poses) < len(frames):
        missing = list(range(len(poses), len(frames)))
        raise DatasetError(poses_path, f"{len(frames)} frames but {len(poses)} poses: frames {missing[:10]} have none")

    depth_dir = root / depth_folder
    depth_paths: list[Path] = []
    if with_depth and depth_dir.is_dir() and any(depth_pattern.match(p.name) for p in depth_dir.iterdir()):
        depth_paths = list_numbered(depth_dir, depth_pattern, "depth map")
        if len(depth_paths) != len(frames):
            raise DatasetError(depth_dir, f"{len(depth_paths)} depth maps for {len(frames)} frames")

    cal, cal_source = _resolve_calibration(root, calibration)
    camera = cal.paraxial_pinhole()
    expected_from = f"the calibration ({cal_source}) says"
    rgb = FileFrames(frames, size_checked(decode_rgb, camera, "rgb", expected_from))
    _ = rgb[0]  # fail early, naming the file, when the calibration does not fit the images
    depth = None
    if depth_paths:
        depth = FileFrames(depth_paths, size_checked(decode_c3vd_depth, camera, "depth", expected_from))
        _ = depth[0]
    return Sequence(
        name=root.resolve().name,
        camera=camera,
        timestamps=np.arange(len(frames)) / C3VD_FPS,
        poses_wc=poses,
        rgb=rgb,
        depth=depth,
        meta={
            "source": "c3vd",
            "source_path": str(path),
            "layout": layout,
            "omnidirectional_camera": {**cal.to_dict(), "calibration": cal_source},
            "camera_note": PARAXIAL_NOTE,
            "depth_note": DEPTH_NOTE if depth is not None else None,
        },
    )
