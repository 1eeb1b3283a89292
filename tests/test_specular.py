"""The glossy pass (paper section 6) as statements about a plane and a box under a sun."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scenes import box_on_plane

from relightjax.geometry import prepare_geometry
from relightjax.irradiance import Surface, sphere_directions, sun_term
from relightjax.lights import Lighting
from relightjax.specular import SpecularParams, blinn_phong_lobe, glossy_relight, view_directions
from relightjax.specular import specular_pass_jit as specular_pass  # jitted: the tests run on busy CPUs

SUN = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)  # toward the sun: +x, 45 deg up
MIRROR = np.array([-SUN[0], -SUN[1], SUN[2]])


@pytest.fixture(scope="module")
def geom():
    V, F, P = box_on_plane()  # ground z=0 (part 0), unit box [-.5,.5]^2 x [0,1] (part 1)
    return prepare_geometry(V, F, P)


def ground(geom, pts):
    pts = np.asarray(pts, float)
    n = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    return Surface.from_points(geom.to_internal(pts), n)


def params(color=(0.5, 0.5, 0.5), m=50.0):
    return SpecularParams(color=jnp.asarray([color, [0.0, 0.0, 0.0]], jnp.float32),
                          shininess=jnp.asarray([m, 1.0], jnp.float32))


def sun_lighting(irr=(1.0, 1.0, 1.0)):
    return Lighting.create(ambient=(0.3, 0.3, 0.3), suns=[(SUN, irr)])


def test_highlight_peaks_at_mirror_direction(geom):
    dirs = sphere_directions(4000, 1)
    dirs = dirs[dirs[:, 2] > 0]
    surf = ground(geom, np.tile([2.0, 0.0, 0.0], (len(dirs), 1)))  # sunlit ground point
    ls = np.asarray(specular_pass(surf, jnp.asarray(dirs.T), jnp.zeros(len(dirs), jnp.int32), params(),
                                  sun_lighting(), geom))
    best = dirs[np.argmax(ls[0])]
    assert np.degrees(np.arccos(np.clip(best @ MIRROR, -1, 1))) < 3.0
    # the lobe falls off away from the mirror direction and colour scales it linearly
    away = np.degrees(np.arccos(np.clip(dirs @ MIRROR, -1, 1)))
    assert ls[0][away > 45].max() < 0.05 * ls[0].max()  # cos(22.5 deg)^50 = 0.02
    np.testing.assert_allclose(ls[1], ls[0], rtol=1e-6)


@pytest.mark.parametrize("m", [5.0, 50.0, 500.0])
def test_lobe_reflects_about_k_s_at_normal_incidence(m):
    # directional albedo of the normalised lobe: int f cos_v dw = ~1 (<= 1.07) at l = n
    d = sphere_directions(100000, 0)
    d = d[d[:, 2] > 0]
    n = jnp.asarray([[0.0], [0.0], [1.0]])
    f = np.asarray(blinn_phong_lobe(n, n, jnp.asarray(d.T), jnp.float32(m)))
    albedo = np.mean(f * d[:, 2]) * 2 * np.pi
    assert 0.95 < albedo < 1.08


def test_zero_where_shadowed(geom):
    xs = np.linspace(-3.5, 3.5, 29)
    pts = np.array([[x, y, 0.0] for x in xs for y in (-0.2, 0.0, 0.2, 1.5)])
    surf = ground(geom, pts)
    v = jnp.asarray(np.tile(MIRROR, (len(pts), 1)).T, jnp.float32)
    ls = np.asarray(specular_pass(surf, v, jnp.zeros(len(pts), jnp.int32), params(), sun_lighting(), geom))
    lit = np.asarray(sun_term(surf, jnp.asarray(SUN, jnp.float32), geom)) > 0
    # the box's shadow on the ground: x in [-1.5, -0.5], |y| < 0.5 (sun at 45 deg along +x)
    shadow = (pts[:, 0] > -1.5) & (pts[:, 0] < -0.5) & (np.abs(pts[:, 1]) < 0.5)
    assert shadow.sum() >= 6
    assert not lit[shadow].any()
    np.testing.assert_array_equal(ls[:, ~lit], 0.0)
    assert np.all(ls[:, lit] > 0)


def test_point_light_occluded_by_box(geom):
    lighting = Lighting.create(points=[((-3.0, 0.0, 0.5), (5.0, 5.0, 5.0))])
    pts = np.array([[1.5, 0.0, 0.0], [1.5, 2.0, 0.0]])  # behind the box / clear of it
    surf = ground(geom, pts)
    lp = np.array([-3.0, 0.0, 0.5])
    v = np.stack([view_directions(p[None], p + (lp - p) * [-1, -1, 1])[:, 0] for p in pts], 1)  # mirror views
    ls = np.asarray(specular_pass(surf, jnp.asarray(v), jnp.zeros(2, jnp.int32), params(), lighting, geom))
    assert np.all(ls[:, 0] == 0) and np.all(ls[:, 1] > 0)


def test_matte_parts_get_nothing(geom):
    surf = ground(geom, [[2.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    v = jnp.asarray(np.tile(MIRROR, (3, 1)).T, jnp.float32)
    ls = np.asarray(specular_pass(surf, v, jnp.asarray([0, 1, -1], jnp.int32), params(), sun_lighting(), geom))
    assert np.all(ls[:, 0] > 0)
    np.testing.assert_array_equal(ls[:, 1:], 0.0)


def test_gradients_finite_and_match_finite_differences(geom):
    xs = np.linspace(-3.5, 3.5, 15)
    pts = np.array([[x, y, 0.0] for x in xs for y in (0.0, 1.5)])
    surf = ground(geom, pts)
    # views on both sides: some pixels have n.h <= 0 lobes, some are shadowed
    v = np.tile(MIRROR, (len(pts), 1))
    v[::3] = [0.0, 0.0, -1.0]
    v = jnp.asarray(v.T, jnp.float32)
    ids = jnp.asarray(np.arange(len(pts)) % 2, jnp.int32)
    lighting = Lighting.create(ambient=(0.1, 0.1, 0.1), suns=[(SUN, (1.0, 0.9, 0.8))],
                               points=[((2.0, 1.0, 1.0), (3.0, 3.0, 3.0))])

    @eqx.filter_jit
    def loss(p, lt):
        return jnp.sum(specular_pass(surf, v, ids, p, lt, geom))

    with jax.debug_nans(True):
        gp, gl = eqx.filter_grad(lambda a: loss(*a))((params(m=20.0), lighting))
    for leaf in jax.tree_util.tree_leaves((gp, gl)):
        assert np.all(np.isfinite(np.asarray(leaf)))
    # shininess: central difference on the glossy part's exponent
    h = 0.05
    f = lambda m: float(loss(params(m=m), lighting))
    fd = (f(20.0 + h) - f(20.0 - h)) / (2 * h)
    np.testing.assert_allclose(float(gp.shininess[0]), fd, rtol=2e-2, atol=1e-6)
    assert float(gp.shininess[1]) == 0.0  # matte part: no dependence


@pytest.fixture(scope="module")
def tiny_demo():
    from relightjax.bake import BakeOptions
    from relightjax.demo import demo_scene_path
    from relightjax.experiment import scale_scene
    from relightjax.pipeline import prepare
    from relightjax.scene import load_scene

    scene = scale_scene(load_scene(demo_scene_path()), 0.125)
    return prepare(scene, options=BakeOptions(sun_samples=1))


def test_glossy_relight_adds_on_glossy_pixels_only(tiny_demo):
    prep = tiny_demo
    names = prep.scene.mesh.part_names
    lighting = prep.scene.lighting
    img0, aux0 = glossy_relight(prep.relighter, prep, lighting, None)
    np.testing.assert_array_equal(np.asarray(aux0["specular"]), 0.0)
    np.testing.assert_array_equal(np.asarray(img0), np.asarray(prep.relighter(lighting)))
    matte = SpecularParams.create(names, {})
    assert matte.glossy_parts.size == 0
    img1, _ = glossy_relight(prep.relighter, prep, lighting, matte)
    np.testing.assert_array_equal(np.asarray(img1), np.asarray(img0))

    sp = SpecularParams.create(names, {"speaker": {"color": [0.4, 0.4, 0.4], "roughness": 0.3}})
    img, aux = glossy_relight(prep.relighter, prep, lighting, sp)
    spec = np.asarray(aux["specular"])
    speaker = np.asarray(prep.gbuffer.part) == names.index("speaker")
    assert np.all(spec >= 0) and np.all(np.isfinite(spec))
    np.testing.assert_array_equal(spec[~speaker], 0.0)
    np.testing.assert_allclose(np.asarray(img), np.asarray(aux["diffuse"]) + spec, rtol=1e-6)
