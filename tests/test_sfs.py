"""Tsai-Shah shape from shading (endovo.sfs) on images rendered here from the method's own reflectance model.

The tolerances were measured with the implementation and are explained next to each test.
"""

from __future__ import annotations

import math

import pytest
import torch
from scipy.stats import spearmanr

from endovo.sfs import (
    DEFAULT_ITERATIONS,
    light_gradient,
    luminance,
    normalize_depth,
    scaled_brightness,
    sfs_depth,
    tsai_shah,
)


def reflectance(p: torch.Tensor, q: torch.Tensor, slant_deg: float, tilt_deg: float) -> torch.Tensor:
    """Lambertian R(p, q) of Tsai & Shah, with the self-shadow clipped at 0."""
    ps, qs = light_gradient(slant_deg, tilt_deg)
    num = 1 + p * ps + q * qs
    return (num / (torch.sqrt(1 + p * p + q * q) * math.sqrt(1 + ps * ps + qs * qs))).clamp(min=0)


def plane_image(size: int, a: float, b: float, slant_deg: float = 0.0, tilt_deg: float = 0.0) -> torch.Tensor:
    """Brightness of the plane Z = a x + b y: uniform, R(a, b); 1 / sqrt(1 + a^2 + b^2) lit from the viewer."""
    value = reflectance(torch.tensor(a, dtype=torch.float64), torch.tensor(b, dtype=torch.float64), slant_deg, tilt_deg)
    return torch.full((size, size), float(value), dtype=torch.float64)


def backward_gradients(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(p, q) on pixels [1:, 1:]: p = Z(x, y) - Z(x-1, y), q = Z(x, y) - Z(x, y-1)."""
    return z[..., 1:, 1:] - z[..., 1:, :-1], z[..., 1:, 1:] - z[..., :-1, 1:]


def sphere_image(size: int, radius: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Orthographic Lambertian sphere lit from the viewer: E = n_z = height / radius, 0 off the sphere.

    Returns (E, true height, mask of pixels on the sphere). A radius above half the diagonal fills the image
    with a spherical cap (no limb, no background).
    """
    axis = torch.arange(size, dtype=torch.float64)
    y, x = torch.meshgrid(axis, axis, indexing="ij")
    centre = (size - 1) / 2
    r2 = (x - centre) ** 2 + (y - centre) ** 2
    inside = r2 < radius * radius
    height = torch.sqrt((radius * radius - r2).clamp(min=0))
    return torch.where(inside, height / radius, torch.zeros_like(height)), height, inside


def reference_tsai_shah(
    image: list[list[float]], iterations: int, slant_deg: float, tilt_deg: float
) -> list[list[float]]:
    """A per-pixel transcription of Tsai & Shah's C code (Kalman form, Wn = 1e-8, initial variance 0.01), with
    our two documented changes: the first row and column are held (then copied from their neighbours), and a
    stationary first step takes f' = -1 / r0 with r0 = W / 2."""
    rows, cols = len(image), len(image[0])
    slant, tilt = math.radians(slant_deg), math.radians(tilt_deg)
    ps, qs = math.cos(tilt) * math.tan(slant), math.sin(tilt) * math.tan(slant)
    wn, radius = 1e-8, cols / 2
    zn1 = [[0.0] * cols for _ in range(rows)]
    si1 = [[0.01] * cols for _ in range(rows)]
    for n in range(iterations):
        zn = [row[:] for row in zn1]
        si = [row[:] for row in si1]
        for i in range(1, rows):
            for j in range(1, cols):
                p = zn1[i][j] - zn1[i][j - 1]
                q = zn1[i][j] - zn1[i - 1][j]
                pq = 1.0 + p * p + q * q
                pqs = 1.0 + ps * ps + qs * qs
                fz = -1.0 * (image[i][j] - max(0.0, (1 + p * ps + q * qs) / (math.sqrt(pq) * math.sqrt(pqs))))
                dfz = -1.0 * (
                    (ps + qs) / (math.sqrt(pq) * math.sqrt(pqs))
                    - (p + q) * (1.0 + p * ps + q * qs) / (math.sqrt(pq * pq * pq) * math.sqrt(pqs))
                )
                if n == 0 and abs((ps + qs) / math.sqrt(pqs)) < 1 / radius:
                    dfz = -1 / radius
                y = fz + dfz * zn1[i][j]
                k = si1[i][j] * dfz / (wn + dfz * si1[i][j] * dfz)
                si[i][j] = (1.0 - k * dfz) * si1[i][j]
                zn[i][j] = zn1[i][j] + k * (y - dfz * zn1[i][j])
        zn1, si1 = zn, si
    for i in range(rows):
        zn1[i][0] = zn1[i][1]
    zn1[0] = zn1[1][:]
    return zn1


@pytest.mark.parametrize("light", [(0.0, 0.0), (30.0, 45.0), (25.0, 20.0), (40.0, 250.0), (70.0, 100.0)])
def test_matches_a_per_pixel_transcription_of_tsai_and_shahs_code(light: tuple[float, float]) -> None:
    torch.manual_seed(5)
    image = torch.rand(7, 9, dtype=torch.float64) * 0.7 + 0.2
    image[4:, :3] = 0.0  # a shadow: with a steep light, R(p, q) is clipped at 0 there
    for iterations in (1, 2, 6):
        expected = torch.tensor(reference_tsai_shah(image.tolist(), iterations, *light), dtype=torch.float64)
        assert torch.allclose(tsai_shah(image, iterations, *light), expected, rtol=1e-9, atol=1e-9)


def test_light_direction_convention() -> None:
    """(ps, qs) = tan(slant) (cos tilt, sin tilt) is the gradient of the patch that faces the light (R = 1), with
    tilt measured from +x (columns, rightwards) towards +y (rows, downwards)."""
    assert light_gradient(0.0, 123.0) == (0.0, 0.0)
    ps, qs = light_gradient(45.0, 0.0)
    assert ps == pytest.approx(1.0) and qs == pytest.approx(0.0, abs=1e-12)
    ps, qs = light_gradient(30.0, 90.0)
    assert ps == pytest.approx(0.0, abs=1e-12) and qs == pytest.approx(math.tan(math.radians(30.0)))
    ps, qs = light_gradient(35.0, 200.0)
    assert float(reflectance(torch.tensor(ps), torch.tensor(qs), 35.0, 200.0)) == pytest.approx(1.0)
    # a plane rising along +x (p > 0, q = 0) is brighter under tilt 0 than under tilt 90
    rising = torch.tensor(0.5), torch.tensor(0.0)
    assert reflectance(*rising, 30.0, 0.0) > reflectance(*rising, 30.0, 90.0) + 0.1


# (a) A tilted plane lit from the viewer. Its image is uniform, so its slope enters only through the held first
# row and column, and spreads from them by about a pixel per iteration: 60 iterations cover 32 px. With the
# light at the viewer, R depends on p^2 + q^2 alone, so only the magnitude of the slope is determined.
# Measured: median |slope - s| / s <= 2.3 % and 90th percentile <= 10.2 % for these planes, in float32 and
# float64. The larger errors sit where the solutions growing from the two edges meet near the diagonal.
@pytest.mark.parametrize("a, b", [(0.1, 0.0), (0.3, 0.2), (0.5, -0.4), (1.0, 0.5), (-0.7, 0.7)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_plane_lit_from_viewer_recovers_slope_magnitude(a: float, b: float, dtype: torch.dtype) -> None:
    slope = math.hypot(a, b)
    z = tsai_shah(plane_image(32, a, b).to(dtype), iterations=60)
    p, q = backward_gradients(z)
    error = (torch.sqrt(p * p + q * q)[1:, 1:] - slope).abs().double()  # pixels [2:, 2:]
    assert error.median() < 0.05 * slope
    assert error.quantile(0.9) < 0.15 * slope


def test_plane_slope_spreads_from_the_held_edges() -> None:
    """At the default iterations only a band along the top and left edges has its slope: Jacobi, upwind."""
    z = tsai_shah(plane_image(32, 0.5, -0.4), iterations=DEFAULT_ITERATIONS)
    p, q = backward_gradients(z)
    magnitude = torch.sqrt(p * p + q * q)
    assert magnitude[DEFAULT_ITERATIONS + 2 :, DEFAULT_ITERATIONS + 2 :].abs().max() < 1e-9  # far interior: flat
    assert magnitude[1:DEFAULT_ITERATIONS, 1:].max() > 0.3  # the band along the top edge has moved


def test_undamped_newton_diverges_where_damped_converges() -> None:
    """Why the Kalman damping of Tsai & Shah's code: the plain Jacobi-Newton sweep blows up on the plane."""
    slope = math.hypot(0.3, 0.2)
    image = plane_image(32, 0.3, 0.2)
    for damped, bound in ((True, 0.05), (False, None)):
        p, q = backward_gradients(tsai_shah(image, iterations=30, damped=damped))
        error = (torch.sqrt(p * p + q * q)[1:, 1:] - slope).abs().median()
        if bound is None:
            assert error > 10 * slope  # measured: about 250 px per px
        else:
            assert error < bound * slope


def test_a_pixel_influences_only_pixels_below_right_within_the_iterations() -> None:
    """Backward differences and a Jacobi sweep: after n iterations a change of E at (r, c) reaches at most the
    pixels (r + i, c + j) with i, j >= 0 and i + j < n."""
    torch.manual_seed(3)
    image = torch.rand(24, 24, dtype=torch.float64) * 0.6 + 0.2
    changed = image.clone()
    changed[10, 12] += 0.1
    n = 4
    diff = (tsai_shah(changed, n) - tsai_shah(image, n)).abs()
    rows, cols = torch.meshgrid(torch.arange(24), torch.arange(24), indexing="ij")
    cone = (rows >= 10) & (cols >= 12) & ((rows - 10) + (cols - 12) < n)
    assert diff[cone].max() > 1e-3
    assert diff[~cone].max() == 0.0


# (b) Spheres lit from the viewer. The first step places the image exactly on a sphere (Z_1 = r0 (E - 1)) and
# ranks it perfectly; later steps integrate slopes from the held edges, which for light from the viewer are
# well conditioned only where p and q share a sign, and slowly lower the correlation. Measured at the default
# 5 iterations: Spearman 0.994 on a whole sphere on a black background, 0.845 on a cap filling the image.
def test_sphere_lit_from_viewer_is_rank_correlated_with_its_height() -> None:
    image, height, inside = sphere_image(64, 0.4 * 64)
    z = tsai_shah(image)
    on_sphere = inside.clone()
    on_sphere[0, :] = on_sphere[:, 0] = False
    assert spearmanr(z[on_sphere].numpy(), height[on_sphere].numpy())[0] > 0.98

    depth = normalize_depth(z)  # larger = farther
    y, x = torch.meshgrid(torch.arange(64.0), torch.arange(64.0), indexing="ij")
    r = torch.sqrt((x - 31.5) ** 2 + (y - 31.5) ** 2) / (0.4 * 64)
    assert depth[r < 0.3].mean() + 0.3 < depth[(r > 0.8) & (r < 1.0)].mean()  # the centre is nearer than the rim


def test_spherical_cap_filling_the_image_is_rank_correlated_with_its_height() -> None:
    image, height, _ = sphere_image(64, 0.8 * 64)
    z = tsai_shah(image)
    assert spearmanr(z[1:, 1:].flatten().numpy(), height[1:, 1:].flatten().numpy())[0] > 0.8
    one_step = tsai_shah(image, iterations=1)
    assert spearmanr(one_step[1:, 1:].flatten().numpy(), height[1:, 1:].flatten().numpy())[0] > 0.999


def test_first_step_is_the_documented_affine_map_of_brightness() -> None:
    torch.manual_seed(0)
    image = torch.rand(2, 16, 20, dtype=torch.float64)
    # light from the viewer: Z = 0 is stationary, the first step is r0 (E - 1) with r0 = W / 2 by default
    # (up to the guard eps_0 = 1e-6 in f'^2 + eps_0, relative 1e-4 here)
    first = tsai_shah(image, 1)[..., 1:, 1:]
    assert torch.allclose(first, 10.0 * (image[..., 1:, 1:] - 1.0), rtol=2e-4, atol=0)
    first = tsai_shah(image, 1, start_radius_px=4.0)[..., 1:, 1:]
    assert torch.allclose(first, 4.0 * (image[..., 1:, 1:] - 1.0), rtol=2e-5, atol=0)
    # an oblique light: one plain Newton step from Z = 0, Z_1 = (E - R(0, 0)) / -f'(0)
    ps, qs = light_gradient(30.0, 45.0)
    norm = math.sqrt(1 + ps * ps + qs * qs)
    expected = (image[..., 1:, 1:] - 1 / norm) * norm / (ps + qs)
    assert torch.allclose(tsai_shah(image, 1, 30.0, 45.0)[..., 1:, 1:], expected, rtol=1e-5, atol=0)


# (c) A plane lit from slant 30, tilt 45. Near the corner of the two held edges the solution has p = q by
# symmetry, so a plane with a = b is recovered there exactly once the iterations have reached it. Measured
# after 100 iterations at pixels (2, 2) and (3, 3): error 0.002 and 0.036 with the true light; 0.15 to 0.95
# with each wrong one (frontal, mirrored, other slants and tilts).
@pytest.mark.parametrize("wrong", [(0.0, 0.0), (30.0, 225.0), (15.0, 45.0), (45.0, 45.0), (30.0, 0.0)])
def test_oblique_light_recovers_the_plane_with_the_matching_light_only(wrong: tuple[float, float]) -> None:
    a = b = -0.3
    image = plane_image(24, a, b, 30.0, 45.0)
    diagonal = torch.tensor([2, 3])

    def gradient_error(slant: float, tilt: float) -> torch.Tensor:
        z = tsai_shah(image, 100, slant, tilt)
        p = z[diagonal, diagonal] - z[diagonal, diagonal - 1]
        q = z[diagonal, diagonal] - z[diagonal - 1, diagonal]
        return torch.sqrt((p - a) ** 2 + (q - b) ** 2).max()

    matching = gradient_error(30.0, 45.0)
    assert matching < 0.05
    assert gradient_error(*wrong) > max(0.1, 3 * matching)


def test_shapes_and_dtypes() -> None:
    torch.manual_seed(1)
    for shape in [(9, 11), (2, 9, 11), (2, 3, 9, 11)]:
        for dtype in (torch.float32, torch.float64):
            z = tsai_shah(torch.rand(shape, dtype=dtype))
            assert z.shape == shape and z.dtype == dtype
            assert normalize_depth(z).shape == shape and normalize_depth(z).dtype == dtype
    rgb = torch.randint(0, 256, (3, 2, 3, 16, 12), dtype=torch.uint8)
    out = sfs_depth(rgb)
    assert out.shape == (3, 2, 1, 16, 12) and out.dtype == torch.float32
    assert sfs_depth(rgb[0, 0]).shape == (1, 16, 12)
    # float RGB in [0, 1] is the same image as uint8 / 255
    assert torch.allclose(sfs_depth(rgb.float() / 255.0), out, atol=1e-4)
    assert sfs_depth(rgb.double() / 255.0).dtype == torch.float32


def test_a_batch_gives_the_same_as_frame_by_frame_and_is_deterministic() -> None:
    torch.manual_seed(2)
    rgb = torch.randint(0, 256, (5, 3, 32, 40), dtype=torch.uint8)
    batch = sfs_depth(rgb)
    one_by_one = torch.stack([sfs_depth(frame) for frame in rgb])
    assert torch.allclose(batch, one_by_one, atol=1e-6, rtol=0)
    assert torch.equal(sfs_depth(rgb), batch)
    oblique = tsai_shah(scaled_brightness(luminance(rgb)), 7, 20.0, 300.0)
    assert torch.allclose(oblique[3], tsai_shah(scaled_brightness(luminance(rgb[3])), 7, 20.0, 300.0), atol=1e-5)


@pytest.mark.parametrize("light", [(0.0, 0.0), (30.0, 45.0), (80.0, 135.0)])
def test_degenerate_images_stay_finite(light: tuple[float, float]) -> None:
    torch.manual_seed(4)
    checker = ((torch.arange(32)[:, None] + torch.arange(32)[None, :]) % 2).float()
    images = {
        "black": torch.zeros(32, 32),
        "white": torch.ones(32, 32),
        "constant": torch.full((32, 32), 0.4),
        "noise": torch.rand(32, 32),
        "checker": checker,
        "one pixel": torch.rand(1, 1),
        "one row": torch.rand(1, 7),
        "two by two": torch.rand(2, 2),
    }
    for name, image in images.items():
        for iterations in (0, 1, DEFAULT_ITERATIONS, 200):
            z = tsai_shah(image, iterations, *light)
            depth = normalize_depth(z)
            assert torch.isfinite(z).all(), (name, iterations)
            assert torch.isfinite(depth).all() and depth.min() >= 0 and depth.max() <= 1, (name, iterations)
    for value in (0, 255):
        out = sfs_depth(torch.full((2, 3, 16, 16), value, dtype=torch.uint8))
        assert torch.isfinite(out).all() and out.min() >= 0 and out.max() <= 1


def test_normalize_depth_flips_rescales_and_clips_per_image() -> None:
    z = -torch.arange(10000, dtype=torch.float64).reshape(100, 100)  # height falls: depth grows along the rows
    depth = normalize_depth(z)
    assert depth.min() == 0 and depth.max() == 1
    assert depth[0, 0] == 0 and depth[-1, -1] == 1  # larger Z (nearer) -> smaller depth
    for end in (0, 1):  # 1 % clipped at each end (nearest-rank percentiles: 100 or 101 of 10000 pixels)
        assert 100 <= (depth == end).sum() <= 101
    assert torch.all(torch.diff(depth.flatten()) >= 0)
    # invariant under Z -> a Z + b with a > 0; each image of a batch on its own
    batch = torch.stack([z, 3.0 * z + 7.0, -z])
    out = normalize_depth(batch)
    assert torch.allclose(out[0], depth) and torch.allclose(out[1], depth)
    assert torch.allclose(out[2], 1 - depth)
    assert torch.equal(normalize_depth(torch.full((2, 5, 5), 3.0)), torch.full((2, 5, 5), 0.5))


def test_luminance_and_brightness_scaling() -> None:
    pure = torch.zeros(3, 3, 1, 1, dtype=torch.uint8)
    for channel in range(3):
        pure[channel, channel] = 255
    assert torch.allclose(luminance(pure).flatten(), torch.tensor([0.299, 0.587, 0.114]))
    ramp = torch.linspace(0, 0.5, 1000).reshape(1, 10, 100)
    scaled = scaled_brightness(ramp)
    assert scaled.max() == 1.0 and (scaled == 1.0).sum() == 11  # the top 1 % saturates, nothing exceeds 1
    assert torch.equal(scaled_brightness(torch.zeros(4, 4)), torch.zeros(4, 4))


def test_bad_input_is_refused_with_a_clear_message() -> None:
    with pytest.raises(TypeError, match="floating-point"):
        tsai_shah(torch.zeros(4, 4, dtype=torch.uint8))
    with pytest.raises(ValueError, match="NaN"):
        tsai_shah(torch.tensor([[0.5, float("nan")], [0.1, 0.2]]))
    with pytest.raises(ValueError, match="slant"):
        tsai_shah(torch.zeros(4, 4), slant_deg=90.0)
    with pytest.raises(ValueError, match="iterations"):
        tsai_shah(torch.zeros(4, 4), iterations=-1)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, H, W\)"):
        sfs_depth(torch.zeros(4, 16, 16, dtype=torch.uint8))
