"""The frame's footprint mode (relightjax.footprint): a moved light's shadow-edge pixels get the
box filter of the pixel (and the sun's disc) instead of the centre sample."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from relightjax import xla
from relightjax.bake import BakeOptions, bake, surface_from_gbuffer
from relightjax.footprint import FrameFootprint, PixelRays, point_term_footprint, sun_term_footprint
from relightjax.geometry import prepare_geometry
from relightjax.lights import Lighting
from relightjax.raster import rasterize
from relightjax.relight import Relighter
from scenes import concat, look_at_camera, quad

H_ROOF = 1.0
LO = Lighting.create(ambient=[0.4, 0.4, 0.4], suns=[([0.0, 0.3, 1.0], [1.0, 1.0, 1.0])])


def grid_quad(x0, x1, y0, y1, z, n):
    """An ``n x n`` grid of quads (2 n^2 triangles, normal +z) over the rectangle at height z."""
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    b, c, d = a + (n + 1), a + (n + 1) + 1, a + 1
    return V, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def roof_scene(slope: float, tessellate: int = 1):
    """Ground z=0 and, out of the camera's view, a roof at z=H_ROOF over x < -1 + slope * y
    (its edge a straight line); the camera looks straight down at the ground around x = 0."""
    ground = grid_quad(-6, 6, -6, 6, 0.0, tessellate) if tessellate > 1 else \
        quad([[-6, -6, 0], [6, -6, 0], [6, 6, 0], [-6, 6, 0]])
    roof = quad([[-6, -6, H_ROOF], [-1 - 6 * slope, -6, H_ROOF], [-1 + 6 * slope, 6, H_ROOF], [-6, 6, H_ROOF]])
    geom = prepare_geometry(*concat(ground, roof))
    cam = look_at_camera([0.05, 0.0, 5.0], [0.05, 0.0, 0.0], 48, 32, 160.0, up=(0, 1, 0))
    return geom, cam


def relighter(geom, cam, fp, index=None):
    gb = rasterize(geom, cam)
    surf = surface_from_gbuffer(gb, geom, index=index)
    b = bake(gb, geom, LO, BakeOptions(sun_samples=1), surf=surf)  # no bake footprint: cheaper
    photo = np.where(np.asarray(gb.valid)[..., None], 0.5 * np.asarray(b.irradiance), 0.0)
    return Relighter.build(photo, gb, geom, b, surf=surf, camera=cam, footprint=fp), gb


def ground_of_pixels(cam, uv):
    """Ground points (z = 0) seen through pixel coordinates ``uv (..., 2)`` of the pinhole."""
    Kinv = np.linalg.inv(cam.K)
    d = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], -1) @ Kinv.T @ cam.R
    o = cam.center
    t = -o[2] / d[..., 2]
    return o[:2] + t[..., None] * d[..., :2]


def box_filter(cam, shape, lit, n=24):
    """Each pixel's mean of ``lit(xy)`` over an ``n x n`` grid of its footprint on the ground."""
    H, W = shape
    s = (np.arange(n) + 0.5) / n - 0.5
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    uv = np.stack([u[..., None, None] + s[None, None, None, :] + 0 * s[:, None],
                   v[..., None, None] + s[None, None, :, None] + 0 * s[None, :]], -1)
    return lit(ground_of_pixels(cam, uv)).mean((-1, -2))


def sun(theta_deg, diameter=0.0):
    t = math.radians(theta_deg)
    return Lighting.create(ambient=[0.0] * 3, suns=[([-math.sin(t), 0.0, math.cos(t)], [1.0] * 3, diameter)])


def lit_fraction(r, lighting, theta_deg):
    out, aux = r(lighting, return_aux=True)
    return np.asarray(aux["irradiance"])[..., 0] / math.cos(math.radians(theta_deg)), aux


K_EDGE, M_EDGE = 0.137, 4


@pytest.fixture(scope="module")
def edge_scene():
    geom, cam = roof_scene(K_EDGE)
    return (geom, cam, relighter(geom, cam, FrameFootprint(samples=M_EDGE ** 2, budget=4))[0],
            relighter(geom, cam, None)[0])


def test_straight_shadow_edge_gives_the_pixels_box_filtered_coverage(edge_scene):
    # a hard sun at 45 deg: the roof edge x = -1 + k y lands on the ground at x = k y, a
    # slanted straight edge across the image; a pixel's lit fraction is the share of its
    # footprint with x > k y. The edge moves k = 0.137 px per row, less than a sub-column
    # (1/m) across a pixel, so m x m sub-samples are off by at most one sub-column's share,
    # 1/m; an irrational-looking k puts the edge at every phase of the sub-grid, so the
    # quantisation errors average out along the edge (k = 0.2 repeats 5 phases: a bias of 0.025).
    k, m = K_EDGE, M_EDGE
    geom, cam, r_fp, r_c = edge_scene
    analytic = box_filter(cam, (32, 48), lambda xy: (xy[..., 0] > k * xy[..., 1]).astype(float))
    edge = (analytic > 0) & (analytic < 1)
    got, aux = lit_fraction(r_fp, sun(45), 45)
    centre, _ = lit_fraction(r_c, sun(45), 45)
    assert int(aux["footprint_overflow"]) == 0 and int(aux["footprint_pixels"]) >= edge.sum()
    err, err_c = np.abs(got - analytic), np.abs(centre - analytic)
    assert err[edge].max() <= 1 / m + 1e-3, err[edge].max()
    assert err[edge].mean() < 0.5 * err_c[edge].mean(), (err[edge].mean(), err_c[edge].mean())
    # away from the edge one sample is exact (0 or 1), as before
    np.testing.assert_allclose(got[~edge], analytic[~edge], atol=1e-5)
    # the whole edge's lit area: the sub-grid's errors cancel along the edge (0.0003 measured)
    assert abs(got[edge].mean() - analytic[edge].mean()) < 0.01


def disc_lit(xy, theta_deg, diameter_deg, n=4096, seed=1):
    """The exact lit fraction of a uniform sun disc (uniform in solid angle) at ground points
    ``xy (..., 2)`` under the roof edge x = -1 (slope 0), by dense sampling of the disc."""
    rng = np.random.default_rng(seed)
    half = math.radians(diameter_deg) / 2
    cos_t = 1 - rng.random(n) * (1 - math.cos(half))
    sin_t = np.sqrt(1 - cos_t ** 2)
    phi = 2 * math.pi * rng.random(n)
    t = math.radians(theta_deg)
    c = np.array([-math.sin(t), 0.0, math.cos(t)])
    e1 = np.array([math.cos(t), 0.0, math.sin(t)])
    e2 = np.array([0.0, 1.0, 0.0])
    d = cos_t[:, None] * c + sin_t[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    reach = xy[..., 0:1] + H_ROOF * d[:, 0] / d[:, 2]  # where the ray crosses the roof's height
    return (reach > -1).mean(-1)


# the geometry and rays as arguments, not as constants of a closure: XLA folding a closure's
# arrays took 5.0 s to compile the lamp's footprint term against 2.2 s with them as arguments
_sun_fp = xla.jit(lambda s, d, a, geom, shape, rays, fp: sun_term_footprint(s, d / jnp.linalg.norm(d), a, geom, shape,
                                                                            rays, fp), static_argnums=(4, 6))
_point_fp = xla.jit(point_term_footprint, static_argnums=(3, 5))


def footprint_terms(geom, cam, fp, lights, index=None):
    """``[(term (H, W), refined, overflow)]`` of new lights of one kind straight from
    :mod:`relightjax.footprint` (no bake, no Relighter: one compile): ``lights`` suns
    ``(direction, diameter)`` or point lights' internal-frame positions ``(3,)`` arrays."""
    gb = rasterize(geom, cam)
    surf = surface_from_gbuffer(gb, geom, index=index)
    rays = PixelRays.of_camera(cam, geom)
    outs = [_sun_fp(surf, jnp.asarray(x[0], jnp.float32), jnp.float32(x[1]), geom, gb.shape, rays, fp)
            if isinstance(x, tuple) else _point_fp(surf, jnp.asarray(x, jnp.float32), geom, gb.shape, rays, fp)
            for x in lights]
    return [(np.asarray(o[0]).reshape(gb.shape), int(o[1]), int(o[2])) for o in outs]


def test_soft_sun_penumbra_follows_the_disc_lit_fraction():
    # a 4 deg sun at 45 deg over the roof edge x = -1 (slope 0): the penumbra on the ground is
    # ~H * 0.07 / cos^2 = 0.14 wide, ~4.5 pixels (0.031 per pixel). 64 sub-samples pair 8 x 8
    # sub-pixels with 8 x 8 strata of the disc; the penumbra is in the mask (widened 3 px) and
    # follows the box-filtered disc fraction to within the strata's error.
    geom, cam = roof_scene(0.0)
    theta, diam = 45.0, 4.0
    row = box_filter(cam, (1, 48), lambda xy: disc_lit(xy, theta, diam), n=8)[0]
    d = sun(theta).sun_direction[0]
    fp = FrameFootprint(samples=64, budget=2, penumbra_px=3)
    (term, _, overflow), (hard, _, _) = footprint_terms(geom, cam, fp, [(d, diam), (d, 0.0)])
    got = term / math.cos(math.radians(theta))
    pen = (row > 0.02) & (row < 0.98)
    assert pen.sum() >= 4  # the penumbra is several pixels wide
    assert overflow == 0
    err = np.abs(got[16] - row)
    assert err[pen].max() < 0.06, (got[16][pen], row[pen])
    # the diameter changes the frame: a hard sun's edge is a step (same compiled function)
    assert np.abs(hard[16] / math.cos(math.radians(theta)) - row)[pen].max() > 0.2


@pytest.mark.parametrize("light", [((-0.6, 0.0, 0.8), 3.0), np.array([-0.4, 0.05, 0.35])], ids=["soft_sun", "point"])
def test_index_and_brute_force_agree(light):
    geom, cam = roof_scene(0.2, tessellate=12)
    assert geom.num_triangles >= 256
    fp = FrameFootprint(samples=4, budget=4, penumbra_px=2)
    [(a, na, _)] = footprint_terms(geom, cam, fp, [light], index=True)
    [(b, nb, _)] = footprint_terms(geom, cam, fp, [light], index=False)
    assert na == nb > 0
    np.testing.assert_array_equal(a, b)


def test_original_lighting_still_returns_the_photo_and_everything_is_finite(edge_scene):
    r = edge_scene[2]
    photo = np.asarray(r.photo)[:, :r.num_samples].T.reshape(32, 48, 3)
    out, aux = r(LO, return_aux=True)
    np.testing.assert_array_equal(np.asarray(out), photo)
    assert int(aux["footprint_pixels"]) == 0
    for lt in (sun(45, 2.0), sun(89.9, 10.0), sun(0.0, 20.0)):  # grazing, and a huge disc
        out, aux = r(lt, return_aux=True)
        assert np.all(np.isfinite(np.asarray(out))) and np.all(np.isfinite(np.asarray(aux["irradiance"])))


@pytest.mark.parametrize("samples,budget,penumbra", [(3, 16, 2), (4, 0, 2), (4, 16, -1)])
def test_bad_options_are_one_sentence(samples, budget, penumbra):
    with pytest.raises(ValueError, match="frame footprint"):
        FrameFootprint(samples=samples, budget=budget, penumbra_px=penumbra)
