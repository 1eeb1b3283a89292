"""Relighting: identities of the ratio method and the unreliable-pixel policy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from relightjax.bake import BakeOptions, bake
from relightjax.geometry import prepare_geometry
from relightjax.lights import Lighting
from relightjax.raster import rasterize
from relightjax.relight import Relighter
from scenes import box_on_plane, look_at_camera

SUN_O = ([0.8, 0.4, 1.0], [3.0, 2.8, 2.5], 0.53)
LO = Lighting.create(ambient=[0.5, 0.6, 0.8], suns=[SUN_O])


@pytest.fixture(scope="module")
def world():
    V, F, P = box_on_plane()
    geom = prepare_geometry(V, F, P)
    cam = look_at_camera([6, -5, 4], [0, 0, 0.3], 96, 72, 90.0, cx=45.3, cy=37.8)
    gb = rasterize(geom, cam)
    rng = np.random.default_rng(0)
    albedo = rng.uniform(0.2, 0.8, size=(72, 96, 3)).astype(np.float32)
    return geom, gb, albedo


def render(world, lighting, opts):
    """Our own forward model: a Lambertian photo albedo/pi * I (consistent by construction)."""
    geom, gb, albedo = world
    b = bake(gb, geom, lighting, opts)
    valid = np.asarray(gb.valid)[..., None]
    return np.where(valid, albedo / np.pi * np.asarray(b.irradiance), 0.25), b


def make(world, lighting=LO, opts=BakeOptions(sun_samples=16), **kw):
    geom, gb, _ = world
    photo, b = render(world, lighting, opts)
    return Relighter.build(photo, gb, geom, b, **kw), photo, b


def test_original_lighting_returns_the_photo(world):
    r, photo, _ = make(world)
    out = np.asarray(r(LO))
    rel = np.asarray(r.reliable).reshape(out.shape[:2])
    assert rel[np.asarray(world[1].valid)].mean() > 0.95
    # A = L_o / I_o then A * I_o: two float32 roundings
    np.testing.assert_allclose(out[rel], photo[rel], rtol=3e-7 * 4)
    np.testing.assert_array_equal(out[~np.asarray(world[1].valid)], photo[~np.asarray(world[1].valid)])


def test_moved_sun_matches_forward_model(world):
    hard = BakeOptions(sun_samples=1)
    r, _, _ = make(world, opts=hard)
    ln = Lighting.create(ambient=[0.3, 0.3, 0.35], suns=[([-0.9, 0.2, 0.6], [2.0, 1.5, 1.0])],
                         points=[([0.5, -1.5, 1.2], [4.0, 4.0, 3.0])])
    expected, _ = render(world, ln, hard)
    out, aux = r(ln, return_aux=True)
    rel = np.asarray(aux["reliable"])
    # float32: the ratio of two irradiances each good to ~1e-6
    np.testing.assert_allclose(np.asarray(out)[rel], expected[rel], rtol=2e-5, atol=1e-7)


def test_intensity_change_reuses_baked_soft_shadows(world):
    opts = BakeOptions(sun_samples=16)
    r, photo, b = make(world, opts=opts)
    brighter = Lighting.create(ambient=[0.5, 0.6, 0.8], suns=[(SUN_O[0], [6.0, 5.6, 5.0], SUN_O[2])])
    expected, _ = render(world, brighter, opts)  # same samples, same seed: same soft term
    out = np.asarray(r(brighter))
    rel = np.asarray(r.reliable).reshape(out.shape[:2])
    np.testing.assert_allclose(out[rel], expected[rel], rtol=2e-6)


def test_zero_irradiance_gives_no_nan_and_is_flagged(world):
    dark = Lighting.create(ambient=[0, 0, 0], suns=[([0.8, 0.4, 1.0], [3.0, 3.0, 3.0])])
    r, photo, b = make(world, lighting=dark, opts=BakeOptions(sun_samples=1))
    Io = np.asarray(b.irradiance)
    valid = np.asarray(world[1].valid)
    zero = valid & np.all(Io == 0, -1)
    assert zero.sum() > 50  # the box shadow and the box's unlit faces
    ln = Lighting.create(ambient=[1, 1, 1], suns=[([-0.5, -0.5, 1.0], [3.0, 3.0, 3.0])])
    out, aux = r(ln, return_aux=True)
    out, ratio, rel = np.asarray(out), np.asarray(aux["ratio"]), np.asarray(aux["reliable"])
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(ratio))
    assert not rel[zero].any()
    # unreliable pixels take their part's median albedo: bounded by the brightest albedo
    Ir = np.asarray(aux["irradiance"])
    assert np.all(out[zero] <= 0.8 / np.pi * Ir[zero] * (1 + 1e-5))
    assert np.all(out[zero] >= 0.2 / np.pi * Ir[zero] * (1 - 1e-5))
    # the regularised ratio is 1 where neither lighting reaches (no light, no change)
    none = zero & np.all(Ir == 0, -1)
    np.testing.assert_allclose(ratio[none], 1.0)


def test_clipped_and_invalid_photo_pixels(world):
    geom, gb, _ = world
    photo, b = render(world, LO, BakeOptions(sun_samples=4))
    photo = photo.copy()
    photo[10:14, 40:44] = 1.0  # saturated
    invalid = np.zeros(photo.shape[:2], bool)
    invalid[30:33, 50:53] = True
    photo[invalid] = 0.0  # io sets NaN pixels to 0 and flags them
    r = Relighter.build(photo, gb, geom, b, clip_level=0.991, photo_invalid=invalid)
    rel = np.asarray(r.reliable).reshape(photo.shape[:2])
    valid = np.asarray(gb.valid)
    assert not rel[10:14, 40:44][valid[10:14, 40:44]].any()
    assert not rel[invalid & valid].any()
    out = np.asarray(r(LO))
    assert np.all(np.isfinite(out))
    # a clipped pixel's albedo is at least what its clipped value implies
    sel = valid[10:14, 40:44]
    assert np.all(out[10:14, 40:44][sel] >= 1.0 - 1e-5)


def test_ratio_is_not_clamped(world):
    r, _, b = make(world, opts=BakeOptions(sun_samples=4))
    four = Lighting.create(ambient=[2.0, 2.4, 3.2], suns=[SUN_O])  # 4x the ambient
    _, aux = r(four, return_aux=True)
    ratio = np.asarray(aux["ratio"])
    valid = np.asarray(world[1].valid)
    assert ratio[valid].max() > 3.0  # shadowed pixels see only ambient: ratio ~ 4


def test_gradients_of_relit_image_are_finite_and_exact(world):
    r, _, _ = make(world, opts=BakeOptions(sun_samples=4))

    def total(amb, e, d):
        lt = Lighting(ambient=amb, sun_direction=d[None], sun_irradiance=e[None],
                      sun_angular_diameter_deg=jnp.zeros(1), point_position=jnp.zeros((0, 3)),
                      point_intensity=jnp.zeros((0, 3)))
        return jnp.sum(r(lt))

    amb = jnp.array([0.4, 0.5, 0.6])
    e = jnp.array([2.0, 2.0, 2.0])
    d = jnp.array([-0.6, 0.3, 0.74])
    d = d / jnp.linalg.norm(d)
    with jax.debug_nans(True):
        ga, ge, gd = jax.grad(total, argnums=(0, 1, 2))(amb, e, d)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in (ga, ge, gd))
    # the image is linear in the light's RGB: the gradient is the sum of A * unit term
    A = np.asarray(r.albedo).T
    valid = np.asarray(r.surf.valid)
    np.testing.assert_allclose(np.asarray(ga), (A * np.asarray(r.sky)[:, None])[valid].sum(0), rtol=1e-4)
    # hard visibility is piecewise constant in the direction: the gradient is the shading
    # term's, sum over lit pixels of A.E n (a finite difference would be dominated by pixels
    # whose shadow flips, each worth 1/(2h))
    lt = Lighting(ambient=amb, sun_direction=d[None], sun_irradiance=e[None],
                  sun_angular_diameter_deg=jnp.zeros(1), point_position=jnp.zeros((0, 3)),
                  point_intensity=jnp.zeros((0, 3)))
    Ir = np.asarray(r.irradiance(lt)).T
    lit = valid & ((Ir - np.asarray(amb)[None] * np.asarray(r.sky)[:, None])[:, 0] > 1e-6)
    n = np.asarray(r.surf.normal).T
    expected = ((A[lit] * np.asarray(e)[None]).sum(1)[:, None] * n[lit]).sum(0)
    np.testing.assert_allclose(np.asarray(gd), expected, rtol=1e-3, atol=1e-3 * np.abs(expected).max())


def test_vmap_over_frames_equals_single_calls(world):
    r, _, _ = make(world, opts=BakeOptions(sun_samples=4))
    frames = [Lighting.create(ambient=[0.4, 0.4, 0.4], suns=[([np.cos(a), np.sin(a), 0.8], [2.0, 2.0, 2.0])])
              for a in (0.3, 1.5, 2.7)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *frames)
    many = jax.vmap(lambda lt: r(lt))(batch)
    for i, lt in enumerate(frames):
        np.testing.assert_allclose(np.asarray(many[i]), np.asarray(r(lt)), rtol=1e-6, atol=1e-8)


def test_per_vertex_variant_converges_to_per_pixel(world):
    from relightjax.vertex import build_vertex_relighter

    geom, gb, _ = world
    cam = look_at_camera([6, -5, 4], [0, 0, 0.3], 96, 72, 90.0, cx=45.3, cy=37.8)
    opts = BakeOptions(sun_samples=4)
    photo, b = render(world, LO, opts)
    ln = Lighting.create(ambient=[0.4, 0.45, 0.5], suns=[([-0.9, 0.2, 0.6], [2.0, 1.5, 1.0])])
    per_pixel = np.asarray(Relighter.build(photo, gb, geom, b)(ln))
    valid = np.asarray(gb.valid)
    errs = []
    for level in (2, 4, 6):
        vr = build_vertex_relighter(photo, gb, geom, cam, LO, opts, min_level=min(2, level), max_level=level)
        out = np.asarray(vr(ln))
        assert np.all(np.isfinite(out))
        errs.append(np.mean(np.abs(out - per_pixel)[valid]) / np.mean(per_pixel[valid]))
    # refinement where I_o changes fast makes the interpolated ratio approach the per-pixel one;
    # the new lighting's shadows are not refined for (the paper's limitation), so it stays above 0
    assert errs[2] < errs[0]
    assert errs[2] < 0.15
    # the original lighting is reproduced at the vertices: the interpolated ratio is 1 everywhere
    vr = build_vertex_relighter(photo, gb, geom, cam, LO, opts, max_level=4)
    np.testing.assert_allclose(np.asarray(vr(LO))[valid], photo[valid], rtol=1e-5)


@pytest.mark.parametrize("original", ["with a sun", "ambient only"])
@pytest.mark.parametrize("field", ["sun_direction", "sun_irradiance", "ambient", "point_position"])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_light_parameter_is_an_error_whatever_the_original(world, original, field, value):
    # one rule through the Python API: before, a NaN sun direction reached the image as NaN when
    # the original lighting had a sun and contributed nothing when it had none
    import equinox as eqx

    from relightjax.errors import NumericalError

    lo = LO if original == "with a sun" else Lighting.create(ambient=[0.9, 0.9, 0.9])
    r, _, _ = make(world, lighting=lo, opts=BakeOptions(sun_samples=1))
    good = Lighting.create(ambient=[0.3, 0.3, 0.3], suns=[([-0.7, 0.3, 0.6], [2.0, 2.0, 1.5])],
                           points=[([0.0, -1.5, 1.0], [3.0, 3.0, 3.0])])
    assert np.all(np.isfinite(np.asarray(r(good))))
    x = np.array(getattr(good, field))
    x.reshape(-1)[0] = value
    bad = eqx.tree_at(lambda lt: getattr(lt, field), good, jnp.asarray(x, jnp.float32))
    with pytest.raises(NumericalError, match="NaN or Inf"):
        jax.block_until_ready(r(bad))
    if field == "sun_direction" and value != value:  # and inside a caller's own jit (once is enough)
        with pytest.raises(Exception, match="NaN or Inf"):
            jax.block_until_ready(jax.jit(lambda lt: r.irradiance(lt))(bad))


def test_session_runs_with_strict_dtype_promotion():
    # conftest.py: mixing float32 with int arrays must raise in the tests, not promote silently
    with pytest.raises(Exception, match="implicit dtype promotion"):
        jnp.ones(3, jnp.float32) * jnp.arange(3)
