"""Numerical stability stress suite (issue 6): every case a statement with a stated bound.

- irradiance near zero, a black original lighting, suns grazing and below the horizon, point
  lights inside a closed box and on a face, zero-intensity lights;
- degenerate geometry: sliver triangles (some collapse in float32), duplicated vertices,
  coincident faces (ties go to the lower triangle id), a non-manifold edge;
- scale: the relit image at scales 1e-3 and 1e4 and 1e5 m away equals the one at scale 1;
  the float32 pipeline against a float64 NumPy re-implementation on the bundled scene (jax's x64
  mode cannot be used: the library pins float32, checked here);
- photos through the pipeline: NaN/Inf EXR pixels, clipped 8-bit pixels, 16-bit PNG, half EXR,
  grey and RGBA files;
- gradients of the relit image w.r.t. every light parameter under ``jax_debug_nans`` (at
  n.s = 0, at shadow edges, below the horizon), against central differences where smooth;
  the light fit under ``jax_debug_nans``.

Rays aimed at shared edges and vertices are tested in test_shadow.py, zero-area triangles in
test_shadow.py and test_irradiance.py, bad input in test_scene.py, test_io.py and
test_cli.py. docs/stability.md lists every case with its test and the measured numbers.
"""

from __future__ import annotations

import dataclasses

import json
import math
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from relightjax import xla
from relightjax.bake import BakeOptions, bake, surface_from_gbuffer, to_internal_points
from relightjax.geometry import prepare_geometry
from relightjax.irradiance import Surface, point_term, soft_sun_term, sun_cone_samples, sun_term
from relightjax.lights import Lighting
from relightjax.raster import rasterize
from relightjax.relight import Relighter
from relightjax.shadow import OFFSET_ULPS, any_hit, occluded_directional_soa
from scenes import box, box_on_plane, concat, look_at_camera, quad

HARD = BakeOptions(sun_samples=1)
SUN_O = ([0.8, 0.4, 1.0], [3.0, 2.8, 2.5])
LO = Lighting.create(ambient=[0.5, 0.6, 0.8], suns=[SUN_O])
# a new lighting: a moved sun casting the box's shadow on the ground, a point light with shadows
LN = Lighting.create(ambient=[0.3, 0.3, 0.35], suns=[([-0.9, 0.2, 0.6], [2.0, 1.5, 1.0])],
                     points=[([0.5, -1.5, 1.2], [4.0, 4.0, 3.0])])

_sun = xla.jit(sun_term, static_argnames=("shadows",))
_point = xla.jit(point_term, static_argnames=("shadows",))
_directional = xla.jit(lambda p, d, g, *a: occluded_directional_soa(p.T, d, g, *a))
_any_hit = xla.jit(any_hit)


def unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def sun_dir(elevation_deg, azimuth_deg=30.0):
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


# the scene and camera of test_relight.py (so a whole-suite run shares their compiled code)
def camera(scale=1.0, offset=0.0, width=96, height=72):
    return look_at_camera(np.array([6.0, -5.0, 4.0]) * scale + offset, np.array([0.0, 0.0, 0.3]) * scale + offset,
                          width, height, 90.0 * width / 96, cx=45.3 * width / 96, cy=37.8 * width / 96)


@pytest.fixture(scope="module")
def world():
    V, F, P = box_on_plane()
    geom = prepare_geometry(V, F, P)
    gb = rasterize(geom, camera())
    albedo = np.random.default_rng(0).uniform(0.2, 0.8, size=(72, 96, 3)).astype(np.float32)
    return geom, gb, albedo


def render(world, lighting, opts=HARD):
    """Our own forward model (a Lambertian photo albedo/pi * I_o): consistent by construction."""
    geom, gb, albedo = world
    b = bake(gb, geom, lighting, opts)
    valid = np.asarray(gb.valid)[..., None]
    return np.where(valid, albedo / np.pi * np.asarray(b.irradiance), 0.25).astype(np.float32), b


@pytest.fixture(scope="module")
def relighter(world):
    geom, gb, _ = world
    photo, b = render(world, LO)
    return Relighter.build(photo, gb, geom, b)


# ---------------------------------------------------------------------------------------------
# 1. irradiance near zero, horizon, point lights on and inside surfaces, zero intensities
# ---------------------------------------------------------------------------------------------

def test_near_zero_irradiance_pixels_take_their_parts_albedo(world):
    geom, gb, _ = world
    dim = Lighting.create(ambient=[1e-6] * 3, suns=[SUN_O])  # full shadow is lit by 1e-6 only
    photo, b = render(world, dim)
    # sensor noise: in deep shadow it dominates, L_o / I_o would be ~1e3 there, not an albedo
    photo = photo + np.random.default_rng(1).uniform(0.0, 2e-3, photo.shape).astype(np.float32)
    r = Relighter.build(photo, gb, geom, b)
    Io, valid = np.asarray(b.irradiance), np.asarray(gb.valid)
    dark = valid & np.all(Io < 1e-5, -1)
    rel = np.asarray(r.reliable).reshape(valid.shape)
    assert dark.sum() > 50 and not rel[dark].any()
    out, aux = r(LN, return_aux=True)
    out, Ir, ratio = np.asarray(out), np.asarray(aux["irradiance"]), np.asarray(aux["ratio"])
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(ratio))
    # the policy: a dark pixel takes the median L_o / I_o of its part's reliable pixels, an albedo
    # within the photo's range [0.2, 0.8] / pi (measured: A in [0.155, 0.168] where the raw
    # L_o / I_o reaches 1980)
    A = out[dark] / np.maximum(Ir[dark], 1e-30)
    lit_here = Ir[dark] > 1e-3
    assert lit_here.sum() > 30
    assert np.all(A[lit_here] >= 0.2 / np.pi) and np.all(A[lit_here] <= 0.8 / np.pi)


def test_black_original_lighting_gives_finite_output(world):
    geom, gb, _ = world
    black = Lighting.create(ambient=[0, 0, 0], suns=[(SUN_O[0], [0, 0, 0])],
                            points=[([0.5, -1.5, 1.2], [0, 0, 0])])
    photo, b = render(world, black)
    valid = np.asarray(gb.valid)
    assert np.all(np.asarray(b.irradiance) == 0)
    r = Relighter.build(photo, gb, geom, b)
    assert not np.asarray(r.reliable).any()  # nothing to learn the albedo from
    out, aux = r(LN, return_aux=True)
    out, ratio = np.asarray(out), np.asarray(aux["ratio"])
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(ratio))
    # no reliable pixel anywhere: the fallback albedo is 0 (black stays black), background is kept
    assert np.all(out[valid] == 0) and np.array_equal(out[~valid], photo[~valid])


# was a bug (I_o = 0 everywhere gave d = 1e-33 and an Inf ratio for I_r > 3.4e5): fixed in relight.py
def test_ratio_stays_finite_when_the_original_is_black_and_the_new_light_is_strong(world):
    geom, gb, _ = world
    photo, b = render(world, Lighting.create(ambient=[0, 0, 0]))
    r = Relighter.build(photo, gb, geom, b)
    out, aux = r(Lighting.create(ambient=[1e6, 1e6, 1e6]), return_aux=True)
    assert np.all(np.isfinite(np.asarray(out)))
    assert np.all(np.isfinite(np.asarray(aux["ratio"])))


def ground_points(n=256, half=4.0, seed=0):
    """Points on the z = 0 quad of box_on_plane away from the box, their triangle ids."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.95 * half, 0.95 * half, (4 * n, 2))
    xy = xy[np.max(np.abs(xy), 1) > 0.8][:n]  # outside the box's footprint
    P = np.concatenate([xy, np.zeros((len(xy), 1))], 1)
    return P, np.where(xy[:, 1] <= xy[:, 0], 0, 1)  # faces (0,1,2): y <= x, (0,2,3): y >= x


ELEVATIONS_DEG = [-3.0, -1.0, -0.1, -1e-3, -1e-5, 0.0, 1e-5, 1e-3, 0.1, 1.0, 3.0]


def test_sun_through_the_horizon_is_finite_continuous_and_zero_below():
    V, F = quad([[-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0]])
    geom = prepare_geometry(V, F)
    P, tri = ground_points()
    surf = Surface.from_points(geom.to_internal(P), np.tile([0.0, 0.0, 1.0], (len(P), 1)), tri)
    terms = []
    for el in ELEVATIONS_DEG:
        d = jnp.asarray(sun_dir(el).astype(np.float32))
        t = np.asarray(_sun(surf, d, geom))
        assert np.all(np.isfinite(t))
        # exactly max(0, n.s) = max(0, s_z) of the float32 direction: the plane never shadows itself,
        # even for a sun 1e-5 degrees above it
        np.testing.assert_array_equal(t, np.float32(max(0.0, float(d[2]))))
        terms.append(t)
    terms = np.array(terms)
    assert np.all(terms[np.array(ELEVATIONS_DEG) <= 0] == 0)  # zero at and below the horizon
    # continuous: a step in elevation changes the term by at most the change of sin(elevation)
    steps = np.abs(np.diff(terms, axis=0)).max(1)
    dsin = np.abs(np.diff(np.sin(np.radians(ELEVATIONS_DEG))))
    assert np.all(steps <= dsin * (1 + 1e-5) + 1e-7)
    # the real sun's disc straddling the horizon: a fraction of it is up, the term is
    # between 0 and sin(elevation + radius), zero once the whole disc is down
    radius = 0.53 / 2
    for el in (-0.3, -radius, 0.0, radius, 0.3):
        dirs = jnp.asarray(sun_cone_samples(sun_dir(el), 0.53, 64, 0))
        soft = np.asarray(xla.jit(soft_sun_term)(surf, dirs, geom))
        hi = max(0.0, math.sin(math.radians(el + radius)))
        assert np.all(np.isfinite(soft)) and np.all(soft >= 0) and np.all(soft <= hi + 1e-7), el
        if el + radius <= 0:
            assert np.all(soft == 0)


def test_sun_below_the_horizon_relights_the_ground_with_ambient_only(world, relighter):
    _, gb, _ = world
    ground = np.asarray(gb.part) == 0
    below = Lighting.create(ambient=[0.3, 0.3, 0.35], suns=[(sun_dir(-2.0, 40.0), [2.0, 1.5, 1.0])])
    none = Lighting.create(ambient=[0.3, 0.3, 0.35], suns=[(sun_dir(-2.0, 40.0), [0.0, 0.0, 0.0])])
    grazing = Lighting.create(ambient=[0.3, 0.3, 0.35], suns=[([1.0, 0.0, 0.0], [2.0, 1.5, 1.0])])  # n.s = 0
    a, b, c = (np.asarray(relighter(lt)) for lt in (below, none, grazing))
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(c))
    np.testing.assert_array_equal(a[ground], b[ground])
    np.testing.assert_array_equal(c[ground], b[ground])


def test_point_light_inside_a_closed_box_and_on_its_face(world, relighter):
    geom, gb, _ = world
    valid = np.asarray(gb.valid)
    amb = [0.2, 0.25, 0.3]
    inside = Lighting.create(ambient=amb, points=[([0.0, 0.0, 0.5], [5.0, 5.0, 5.0])])
    out, aux = relighter(inside, return_aux=True)
    assert np.all(np.isfinite(np.asarray(out)))
    # the closed box hides the light from every visible point: irradiance is the ambient exactly
    np.testing.assert_array_equal(np.asarray(aux["irradiance"])[valid], np.broadcast_to(np.float32(amb), (valid.sum(), 3)))
    # a light exactly on the centre of the box's +x face (seen by the camera)
    L = np.array([0.5, 0.0, 0.5])
    term = np.asarray(_point(relighter.surf, to_internal_points(geom, jnp.asarray(L, jnp.float32)), geom))
    assert np.all(np.isfinite(term)) and np.all(term >= 0)
    # bounded by the inverse square law at the actual shading points (cos <= 1)
    Pw = geom.to_world(np.asarray(relighter.surf.position).T)
    r2 = np.sum((Pw - L) ** 2, 1)
    assert np.all(term <= (1 + 1e-4) / r2)
    face = (np.asarray(gb.part) == 1).reshape(-1) & (np.asarray(gb.normal).reshape(-1, 3)[:, 0] > 0.99)
    assert face.sum() > 20 and np.all(term[face] == 0)  # the light lies in the face's plane: n.l <= 0
    lit_ground = (np.asarray(gb.part) == 0).reshape(-1) & (term > 0)
    assert lit_ground.sum() > 100  # the ground in front of the face is lit
    out = np.asarray(relighter(Lighting.create(ambient=amb, points=[(L, [5.0, 5.0, 5.0])])))
    assert np.all(np.isfinite(out))


def test_zero_intensity_lights_change_nothing(world, relighter):
    base = Lighting.create(ambient=[0.3, 0.3, 0.35], suns=[([-0.9, 0.2, 0.6], [2.0, 1.5, 1.0])])
    extra = Lighting.create(ambient=[0.3, 0.3, 0.35], suns=[([-0.9, 0.2, 0.6], [2.0, 1.5, 1.0]),
                                                              ([0.3, -0.8, 0.5], [0.0, 0.0, 0.0])],
                            points=[([0.5, -1.5, 1.2], [0.0, 0.0, 0.0])])
    np.testing.assert_array_equal(np.asarray(relighter(extra)), np.asarray(relighter(base)))
    # the original lighting may hold a zero-irradiance sun too: the bake and the identity hold
    geom, gb, _ = world
    lo0 = Lighting.create(ambient=[0.5, 0.6, 0.8], suns=[SUN_O, ([0.3, -0.8, 0.5], [0.0, 0.0, 0.0])])
    photo, b = render(world, lo0)
    r = Relighter.build(photo, gb, geom, b)
    rel = np.asarray(r.reliable).reshape(photo.shape[:2])
    out = np.asarray(r(lo0))
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[rel], photo[rel], rtol=2e-6)
    # and a zero intensity has the finite gradient of its unit term (one sun and one point light:
    # the structure of the gradient tests below, so the compiled gradient is shared)
    zero = Lighting.create(ambient=[0.3, 0.3, 0.35], suns=[([0.3, -0.8, 0.5], [0.0, 0.0, 0.0])],
                           points=[([0.5, -1.5, 1.2], [0.0, 0.0, 0.0])])
    with jax.debug_nans(True):
        g = jax.grad(lambda lt: jnp.sum(relighter(lt)))(zero)
    for leaf in jax.tree_util.tree_leaves(g):
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert np.all(np.asarray(g.point_intensity) > 0) and np.all(np.asarray(g.sun_irradiance) > 0)


# ---------------------------------------------------------------------------------------------
# 2. degenerate geometry
# ---------------------------------------------------------------------------------------------

def sliver_ground(half=4.0):
    """The z = 0 quad as a fan of slivers from corner (-half, -half): 96 ordinary ones plus
    clusters whose apex angles are 1e-6 and 1e-10 of a turn (the latter collapse to zero area
    in float32 internal coordinates, while the float64 normal is still defined)."""
    t = np.linspace(0.0, 1.0, 49)
    t = np.unique(np.concatenate([t, 0.37 + 1e-6 * np.arange(6), 0.71 + 1e-10 * np.arange(4)]))
    right = np.stack([np.full_like(t, half), -half + 2 * half * t, np.zeros_like(t)], 1)   # x = half
    top = np.stack([half - 2 * half * t[1:], np.full_like(t[1:], half), np.zeros_like(t[1:])], 1)  # y = half
    rim = np.concatenate([right, top])
    V = np.concatenate([[[-half, -half, 0.0]], rim])
    F = np.stack([np.zeros(len(rim) - 1, int), np.arange(1, len(rim)), np.arange(2, len(rim) + 1)], 1)
    return V, F


def test_sliver_triangles_render_and_shadow_like_a_plain_quad():
    Vs, Fs = sliver_ground()
    V, F, P = concat((Vs, Fs), box([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0]))
    geom = prepare_geometry(V, F, P)
    ref_geom = prepare_geometry(*box_on_plane())
    assert geom.num_triangles > 96  # the scanned (blocked) shadow path
    A32 = np.linalg.norm(np.cross(np.asarray(geom.v1) - np.asarray(geom.v0), np.asarray(geom.v2) - np.asarray(geom.v0)), axis=1)
    assert np.sum(A32[: len(Fs)] == 0) >= 2  # premise: some slivers collapsed in float32
    cam = camera()
    gb, ref = rasterize(geom, cam), rasterize(ref_geom, cam)
    # no holes, no extra hits: every pixel sees the same part as with two big triangles
    np.testing.assert_array_equal(np.asarray(gb.part), np.asarray(ref.part))
    ground = np.asarray(gb.part) == 0
    np.testing.assert_allclose(np.asarray(gb.normal)[ground], np.broadcast_to([0, 0, 1.0], (ground.sum(), 3)), atol=1e-6)
    s = jnp.asarray(unit([-0.9, 0.2, 0.6]).astype(np.float32))
    t = np.asarray(_sun(surface_from_gbuffer(gb), s, geom)).reshape(ground.shape)
    t_ref = np.asarray(_sun(surface_from_gbuffer(ref), s, ref_geom)).reshape(ground.shape)
    assert np.all(np.isfinite(t))
    # the same shadow (only pixels within rounding of the shadow line may differ) and no acne
    assert np.mean((t == 0) == (t_ref == 0)) >= 0.999
    lit = ground & (t_ref > 0)
    np.testing.assert_allclose(t[lit & (t > 0)], t_ref[lit & (t > 0)], rtol=1e-6)
    # watertight through the slivers: rays from below at random points of the ground all hit
    rng = np.random.default_rng(2)
    xy = rng.uniform(-3.9, 3.9, (512, 2))
    below = geom.to_internal(np.concatenate([xy, np.full((512, 1), -0.5)], 1))
    up = jnp.asarray(unit([0.1, 0.05, 1.0]).astype(np.float32))
    assert np.all(np.asarray(_directional(jnp.asarray(below), up, geom)))


def test_duplicated_vertices_change_nothing(world):
    V, F, P = box_on_plane()
    soup = V[F].reshape(-1, 3)  # every triangle its own corners, plus unused copies
    soup = np.concatenate([soup, soup[::7]])
    geom_s = prepare_geometry(soup, np.arange(3 * len(F)).reshape(-1, 3), P)
    geom, gb, _ = world
    gb_s = rasterize(geom_s, camera())
    np.testing.assert_array_equal(np.asarray(gb_s.tri_id), np.asarray(gb.tri_id))
    photo, b = render(world, LO)
    b_s = bake(gb_s, geom_s, LO, HARD)
    out = np.asarray(Relighter.build(photo, gb, geom, b)(LN))
    out_s = np.asarray(Relighter.build(photo, gb_s, geom_s, b_s)(LN))
    np.testing.assert_array_equal(out_s, out)


@pytest.mark.parametrize("offset", [0.0, 1e5])
def test_coincident_faces_tie_to_the_lower_id_without_acne(offset):
    g = quad([[-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0]])
    copies = [g, (g[0], g[1][:, [1, 2, 0]]), (g[0], g[1][:, ::-1])]  # exact, corners rotated, reversed
    V, F, P = concat(*copies, box([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0]))
    geom = prepare_geometry(V + offset, F, P)
    cam = camera(offset=offset, width=64, height=48)
    gbs = [rasterize(geom, cam) for _ in range(2)]
    ids = np.asarray(gbs[0].tri_id)
    np.testing.assert_array_equal(np.asarray(gbs[1].tri_id), ids)  # deterministic
    ground = (ids >= 0) & (ids < 6)
    assert ground.sum() > 1000 and np.all(ids[ground] < 2)  # the first copy wins every pixel
    s = unit([-0.9, 0.2, 0.6]).astype(np.float32)
    t = np.asarray(_sun(surface_from_gbuffer(gbs[0]), jnp.asarray(s), geom)).reshape(ids.shape)
    # no z-fighting acne: the coincident copies never shadow the ground outside the box's shadow
    ref_V, ref_F, ref_P = box_on_plane()
    ref_geom = prepare_geometry(ref_V + offset, ref_F, ref_P)
    t_ref = np.asarray(_sun(surface_from_gbuffer(rasterize(ref_geom, cam)), jnp.asarray(s), ref_geom)).reshape(ids.shape)
    assert np.mean((t == 0) == (t_ref == 0)) >= 0.999
    assert np.all(t[ground & (t_ref > 0)] > 0)


def test_non_manifold_edge_is_watertight():
    # the ground's diagonal, from (-4, -4, 0) to (4, 4, 0), is shared by the two ground triangles
    # and three fins standing on it: five triangles on one edge
    V, F = quad([[-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0]])
    tops = np.array([[-1.0, 1.0, 2.0], [1.0, -1.0, 2.0], [0.3, 0.3, 3.0]])
    V = np.concatenate([V, tops])
    F = np.concatenate([F, [[0, 2, 4], [0, 2, 5], [2, 0, 6]]])
    geom = prepare_geometry(V, F)
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), 1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    assert count.max() == 5  # premise: non-manifold
    a, b = np.asarray(geom.v0)[0], np.asarray(geom.v2)[0]  # the diagonal's corners, float32 internal
    u = np.linspace(0.02, 0.98, 97, dtype=np.float32)
    on_edge = (a[None] + u[:, None] * (b - a)[None]).astype(np.float32)
    for s in ([0.3, -0.2, 1.0], [-0.6, 0.5, 0.7], [0.05, 0.9, 0.45]):
        s = unit(s).astype(np.float32)
        below = (on_edge - np.float32(0.3) * s).astype(np.float32)
        assert np.all(np.asarray(_directional(jnp.asarray(below), jnp.asarray(s), geom))), s
    # general rays from above, aimed at the edge from random directions: each hits the ground or a fin
    rng = np.random.default_rng(3)
    d = rng.normal(size=(len(on_edge), 3))
    d[:, 2] = -np.abs(d[:, 2]) - 0.3
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    o = (on_edge - np.float32(0.4) * d).astype(np.float32)
    assert np.all(np.asarray(_any_hit(jnp.asarray(o), jnp.asarray(d), jnp.full(len(o), 0.8, jnp.float32), geom)))
    # the camera view: no holes along the edge, finite irradiance
    cam = camera(width=64, height=48)
    gb = rasterize(geom, cam)
    hole_ref = rasterize(prepare_geometry(*quad([[-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0]])), cam)
    assert np.all(np.asarray(gb.valid)[np.asarray(hole_ref.valid)])
    b = bake(gb, geom, LN, HARD)
    assert np.all(np.isfinite(np.asarray(b.irradiance)))


# ---------------------------------------------------------------------------------------------
# 3. scale and precision
# ---------------------------------------------------------------------------------------------

SCALES = [(1e-3, 0.0), (1e4, 0.0), (1.0, 1e5)]


def scaled_relit(scale, offset, with_point):
    V, F, P = box_on_plane()
    geom = prepare_geometry(V * scale + offset, F, P)
    gb = rasterize(geom, camera(scale, offset, 64, 48))
    albedo = np.random.default_rng(0).uniform(0.2, 0.8, size=(48, 64, 3)).astype(np.float32)

    def lighting(lt):  # the same irradiances at every scale: point intensities scale with r^2
        # positions in float64 on the host, kept as a float32 pair (hi, lo) as Lighting.create does
        p64 = np.asarray(lt.point_position, np.float64) * scale + offset
        hi = p64.astype(np.float32)
        return Lighting(ambient=lt.ambient, sun_direction=lt.sun_direction, sun_irradiance=lt.sun_irradiance,
                        sun_angular_diameter_deg=lt.sun_angular_diameter_deg, point_position=jnp.asarray(hi),
                        point_intensity=lt.point_intensity * np.float32(scale**2),
                        point_position_lo=jnp.asarray((p64 - hi).astype(np.float32)))

    points = [([1.5, -2.0, 1.8], [6.0, 6.0, 6.0])] if with_point else []
    lo = Lighting.create(ambient=[0.5, 0.6, 0.8], suns=[SUN_O], points=points)
    ln = LN if with_point else Lighting.create(ambient=LN.ambient, suns=[(LN.sun_direction[0], LN.sun_irradiance[0])])
    b = bake(gb, geom, lighting(lo), HARD)
    photo = np.where(np.asarray(gb.valid)[..., None], albedo / np.pi * np.asarray(b.irradiance), 0.25)
    return np.asarray(Relighter.build(photo.astype(np.float32), gb, geom, b)(lighting(ln)))


@pytest.mark.parametrize("scale, offset, with_point", [(s, o, w) for w in (False, True) for s, o in SCALES])
def test_relit_image_is_the_same_at_any_scale_and_far_away(scale, offset, with_point):
    ref = scaled_relit(1.0, 0.0, with_point)
    out = scaled_relit(scale, offset, with_point)
    assert np.all(np.isfinite(out))
    rel = np.abs(out - ref) / np.maximum(np.abs(ref), 1e-6)
    # pixels whose ray grazes a silhouette or a shadow line may flip; the others agree to float32
    # rounding of the internal frame (measured: suns alone bit for bit, with the point light
    # max 3.0e-7; 1e5 m away the point light is off: 38 % of the pixels beyond 1e-4, max 4.9e-3)
    assert np.mean(rel.max(-1) > 1e-4) <= 2e-3, np.sort(rel.max(-1).ravel())[-10:]
    assert np.median(rel) <= 1e-6


# --- float32 against a float64 NumPy re-implementation -------------------------------------

def _nearest_hit64(o, d, V0, V1, V2, tmax, skip=None):
    """float64 Moller-Trumbore over every triangle: nearest t (N,) and triangle (N,), -1 none."""
    N = o.shape[0]
    d = np.broadcast_to(d, (N, 3))
    tmax = np.broadcast_to(tmax, (N,))
    best_t, best_i = np.full(N, np.inf), np.full(N, -1)
    for i in range(len(V0)):
        e1, e2 = V1[i] - V0[i], V2[i] - V0[i]
        p = np.cross(d, e2)
        det = p @ e1
        ok = np.abs(det) > 1e-300
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - V0[i]
        u = np.sum(s * p, 1) * inv
        q = np.cross(s, e1)
        v = np.sum(d * q, 1) * inv
        t = (q @ e2) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < tmax)
        if skip is not None:
            hit &= skip != i
        better = hit & (t < best_t)
        best_t[better], best_i[better] = t[better], i
    return best_t, best_i


class Float64Reference:
    """The relight pipeline for hard suns and point lights in float64 NumPy: primary rays,
    hit points and geometric normals, the library's shadow-ray offset (same rule, so only the
    precision differs), shadow rays, ``I = I_a + sum E max(0, n.s) V + sum I max(0, n.l) V / r^2``."""

    def __init__(self, mesh, cam, geom):
        T = mesh.vertices[mesh.faces]
        self.V = (T[:, 0], T[:, 1], T[:, 2])
        C, D = cam.pixel_rays()
        D = D.reshape(-1, 3)
        t, self.tri = _nearest_hit64(np.broadcast_to(C, D.shape), D, *self.V, np.inf)
        self.valid = self.tri >= 0
        P = C + np.where(self.valid, t, 0.0)[:, None] * D
        n = np.cross(self.V[1] - self.V[0], self.V[2] - self.V[0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        N = np.where(self.valid[:, None], n[np.maximum(self.tri, 0)], 0.0)
        self.N = np.where(np.sum(N * D, 1, keepdims=True) > 0, -N, N)
        # the library's rule: OFFSET_ULPS float32 spacings of max(|p|, |own plane offset|) in
        # the internal frame (its snap onto the own plane is a no-op for these exact hits)
        mag = np.max(np.abs((P - np.asarray(geom.centre)) / geom.scale), 1)
        w = np.abs(np.asarray(geom.plane, np.float64))[np.maximum(self.tri, 0)]
        mag = np.maximum(mag, w)[:, None]
        self.P = P + OFFSET_ULPS * np.finfo(np.float32).eps * mag * geom.scale * self.N

    def sun(self, s):
        s = unit(s)
        _, hit = _nearest_hit64(self.P, s, *self.V, np.inf, skip=self.tri)
        return np.where(self.valid & (hit < 0), np.maximum(self.N @ s, 0.0), 0.0)

    def point(self, p):
        L = np.asarray(p, np.float64) - self.P
        r = np.linalg.norm(L, axis=1)
        _, hit = _nearest_hit64(self.P, L / r[:, None], *self.V, r, skip=self.tri)
        return np.where(self.valid & (hit < 0), np.maximum(np.sum(self.N * L, 1) / r, 0.0) / r**2, 0.0)

    def terms(self, lt):
        return ([self.sun(np.asarray(d, np.float64)) for d in lt.sun_direction]
                + [self.point(np.asarray(p, np.float64)) for p in lt.point_position])

    def irradiance(self, lt, terms):
        I = np.asarray(lt.ambient, np.float64)[None] * self.valid[:, None]
        for t, rgb in zip(terms, list(lt.sun_irradiance) + list(lt.point_intensity)):
            I = I + t[:, None] * np.asarray(rgb, np.float64)[None]
        return I


@pytest.fixture(scope="module")
def tiny_demo():
    from relightjax.demo import demo_scene_path
    from relightjax.experiment import scale_scene
    from relightjax.pipeline import prepare
    from relightjax.scene import load_scene

    scene = scale_scene(load_scene(demo_scene_path()), 0.2)  # 128 x 96
    # pixel centres only (footprint=1): the float64 reference samples them too
    return prepare(scene, options=dataclasses.replace(HARD, footprint=1))


def _targets():
    from relightjax.demo import demo_scene_path
    from relightjax.scene import load_lighting

    folder = os.path.join(os.path.dirname(demo_scene_path()), "targets")
    return {n: load_lighting(os.path.join(folder, n + ".yaml")) for n in ("sun_moved", "sunset", "point_light")}


def test_float32_pipeline_agrees_with_a_float64_reimplementation(tiny_demo):
    prep = tiny_demo
    geom, relighter = prep.geometry, prep.relighter
    ref = Float64Reference(prep.scene.mesh, prep.scene.camera, geom)
    N = ref.valid.size
    tri32 = np.asarray(prep.gbuffer.tri_id).reshape(-1)
    same = (tri32 == ref.tri) & ref.valid
    assert np.mean(tri32 != ref.tri) <= 1e-3  # primary visibility (measured: 0 of 12288 differ)
    lo = prep.scene.lighting
    lo_t64 = ref.terms(lo)
    Io64 = ref.irradiance(lo, lo_t64)
    Io32 = np.asarray(prep.bake.irradiance).reshape(-1, 3)
    flips_o = (np.asarray(prep.bake.sun_terms).reshape(lo.num_suns, N) > 0) != (np.array(lo_t64) > 0)
    L = prep.scene.photo.reshape(-1, 3).astype(np.float64)
    reliable = np.asarray(relighter.reliable) & same & ~flips_o.any(0)
    np.testing.assert_allclose(Io32[reliable], Io64[reliable], rtol=1e-6)  # measured 6.8e-8
    report = {}
    for name, lt in _targets().items():
        out32 = np.asarray(relighter(lt)).reshape(-1, 3)
        t64 = ref.terms(lt)
        t32 = ([np.asarray(_sun(relighter.surf, d, geom)) for d in lt.sun_direction]
               + [np.asarray(_point(relighter.surf, to_internal_points(geom, p), geom)) for p in lt.point_position])
        flips = np.any([(a > 0) != (b > 0) for a, b in zip(t32, t64)], 0)
        ok = reliable & ~flips
        assert np.mean(flips[same]) <= 1e-3, name  # shadow-state flips (measured: none)
        relit64 = L * ref.irradiance(lt, t64) / Io64
        rel = np.abs(out32[ok] - relit64[ok]) / np.abs(relit64[ok])
        report[name] = float(rel.max())
        # measured max relative difference: suns 1.6e-7, the point light 1.3e-6 (1/r^2 of float32
        # positions); the bounds are ~6x and ~8x those
        assert rel.max() <= (1e-5 if lt.num_points else 1e-6), (name, rel.max())
        assert ok.sum() >= 0.95 * N
    print("float32 vs float64, max relative difference of the relit image:", report)


X64_SCRIPT = textwrap.dedent("""
    import json, os, sys
    import jax
    jax.config.update("jax_enable_x64", True)  # before any array exists
    import numpy as np
    from relightjax.bake import BakeOptions
    from relightjax.demo import demo_scene_path
    from relightjax.experiment import scale_scene
    from relightjax.pipeline import prepare
    from relightjax.scene import load_lighting, load_scene
    scene = scale_scene(load_scene(demo_scene_path()), 0.2)
    prep = prepare(scene, options=BakeOptions(sun_samples=1, footprint=1))
    lt = load_lighting(os.path.join(os.path.dirname(demo_scene_path()), "targets", "point_light.yaml"))
    out = prep.relighter(lt)
    np.save(sys.argv[1], np.asarray(out))
    print(json.dumps({"x64": bool(jax.config.jax_enable_x64), "geometry": str(prep.geometry.v0.dtype),
                      "bake": str(prep.bake.irradiance.dtype), "relit": str(out.dtype)}))
""")


def test_x64_mode_cannot_make_the_pipeline_float64(tiny_demo, tmp_path):
    # float32 is pinned (geometry.py, lights.py, irradiance.Surface, relight.py cast explicitly),
    # so with jax_enable_x64 the pipeline still runs in float32 and gives the same image bit for
    # bit: a float64 comparison needs the NumPy re-implementation above
    p = subprocess.run([sys.executable, "-c", X64_SCRIPT, str(tmp_path / "relit.npy")], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout.strip().splitlines()[-1])
    assert info == {"x64": True, "geometry": "float32", "bake": "float32", "relit": "float32"}
    out32 = np.asarray(tiny_demo.relighter(_targets()["point_light"]))
    np.testing.assert_array_equal(np.load(tmp_path / "relit.npy"), out32)


# ---------------------------------------------------------------------------------------------
# 4. photos through the pipeline
# ---------------------------------------------------------------------------------------------

def _write_bundle(folder, scene, image_name):
    import shutil

    import yaml

    shutil.copy(scene.mesh_path, folder / "scene.glb")
    cam = scene.camera
    d = {"mesh": "scene.glb", "image": image_name,
         "camera": {"width": cam.width, "height": cam.height, "K": cam.K.tolist(),
                    "world_to_camera": cam.world_to_camera.tolist()},
         "lighting": scene.lighting.to_dict()}
    p = folder / f"{os.path.splitext(image_name)[0]}.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def test_photo_files_through_the_pipeline(tiny_demo, tmp_path):
    import OpenImageIO as oiio

    from relightjax.io import write_image
    from relightjax.pipeline import clip_level_of
    from relightjax.scene import load_scene

    prep = tiny_demo
    photo = prep.scene.photo
    H, W = photo.shape[:2]
    ln = _targets()["sunset"]

    def relight(name):
        s = load_scene(_write_bundle(tmp_path, prep.scene, name))
        r = Relighter.build(s.photo, prep.gbuffer, prep.geometry, prep.bake, clip_level=clip_level_of(s),
                            photo_invalid=s.photo_invalid)
        out = np.asarray(r(ln))
        assert out.shape == (H, W, 3) and np.all(np.isfinite(out)), name
        return s, r, out

    # EXR with NaN and Inf pixels: flagged, unreliable, relit finite
    bad = photo.copy()
    bad[10:13, 20:24] = np.nan
    bad[40, 50] = [np.inf, 0.1, 0.1]
    bad[41, 50] = [-np.inf, 0.1, 0.1]
    write_image(tmp_path / "nan.exr", bad)
    s, r, out_nan = relight("nan.exr")
    flagged = s.photo_invalid
    assert flagged.sum() == 14 and not np.asarray(r.reliable).reshape(H, W)[flagged].any()
    write_image(tmp_path / "ref.exr", photo)
    _, _, out_ref = relight("ref.exr")
    np.testing.assert_array_equal(out_nan[~flagged], out_ref[~flagged])  # nothing else changes
    # half EXR: the half rounding (relative 2^-11 = 4.9e-4, measured exactly that) and no more
    write_image(tmp_path / "half.exr", photo, bit_depth=16)
    _, _, out_half = relight("half.exr")
    np.testing.assert_allclose(out_half, out_ref, rtol=1e-3, atol=1e-6)
    # 8-bit PNG with a saturated patch: clipped pixels are unreliable and keep at least their value
    sat = np.clip(photo * 1.0, 0, 1)
    sat[60:66, 30:40] = 1.0
    write_image(tmp_path / "sat.png", sat)
    s, r, _ = relight("sat.png")
    assert clip_level_of(s) is not None
    rel = np.asarray(r.reliable).reshape(H, W)
    assert not rel[60:66, 30:40].any()
    # 16-bit PNG: within the 16-bit sRGB quantisation of the float photo (half a step of 1/65535
    # in sRGB is < 9e-5 relative in linear above 0.02; measured 5.9e-5), where not clipped
    write_image(tmp_path / "p16.png", photo, bit_depth=16)
    _, r16, out16 = relight("p16.png")
    ok = np.asarray(r16.reliable).reshape(H, W) & (photo.max(-1) < 0.9) & (photo.min(-1) > 0.02)
    assert ok.mean() > 0.5
    np.testing.assert_allclose(out16[ok], out_ref[ok], rtol=3e-4)
    # grey single-channel EXR: replicated to RGB
    write_image(tmp_path / "grey.exr", photo[..., 1:2])
    s, _, _ = relight("grey.exr")
    np.testing.assert_array_equal(s.photo, np.repeat(photo[..., 1:2], 3, -1))
    # RGBA EXR: the alpha channel is dropped, the relit image is the RGB one exactly
    rgba = np.concatenate([photo, np.full((H, W, 1), 0.5, np.float32)], -1)
    out = oiio.ImageOutput.create(str(tmp_path / "rgba.exr"))
    spec = oiio.ImageSpec(W, H, 4, oiio.FLOAT)
    spec.channelnames = ("R", "G", "B", "A")
    assert out.open(str(tmp_path / "rgba.exr"), spec) and out.write_image(np.ascontiguousarray(rgba)) and out.close()
    _, _, out_rgba = relight("rgba.exr")
    np.testing.assert_array_equal(out_rgba, out_ref)


# ---------------------------------------------------------------------------------------------
# 5. gradients
# ---------------------------------------------------------------------------------------------

GRAD_CASES = {
    # the new sun casts the box's shadow on the ground (shadow edges in the image)
    "shadow-edges": (unit([-0.6, 0.3, 0.74]), [0.9, -1.6, 1.3]),
    # n.s = 0 on the ground and on the box's top and +-y faces; the point light in the ground plane
    "grazing": (np.array([1.0, 0.0, 0.0]), [2.0, -1.5, 0.0]),
    # the sun below the horizon (only box faces facing it are lit); the light inside the box
    "below-horizon": (unit([0.6, -0.5, -0.2]), [0.0, 0.0, 0.5]),
}


def _lt(amb, sd, se, pp, pi):
    return Lighting(ambient=amb, sun_direction=sd, sun_irradiance=se, sun_angular_diameter_deg=jnp.zeros(sd.shape[0]),
                    point_position=pp, point_intensity=pi)


@pytest.mark.parametrize("case", list(GRAD_CASES))
def test_relit_gradients_are_finite_and_match_finite_differences(world, relighter, case):
    geom, gb, _ = world
    s, p = GRAD_CASES[case]
    x0 = {"amb": jnp.array([0.4, 0.5, 0.6]), "sd": jnp.asarray(s, jnp.float32)[None],
          "se": jnp.array([[2.0, 1.8, 1.6]]), "pp": jnp.asarray(p, jnp.float32)[None], "pi": jnp.array([[3.0, 3.0, 2.5]])}
    wimg = jnp.asarray(np.random.default_rng(4).uniform(0.5, 1.5, gb.shape + (3,)).astype(np.float32))

    def loss(x, mask):
        return jnp.sum(wimg * mask * relighter(_lt(**x)))

    loss_j = xla.jit(loss)
    ones = jnp.ones(gb.shape + (1,), jnp.float32)
    with jax.debug_nans(True):
        g = jax.grad(loss)(x0, ones)
    for k, v in g.items():
        assert np.all(np.isfinite(np.asarray(v))), k

    # pixels whose state (lit or not) changes within +-h of x0 are where the relit image is not
    # smooth (hard shadows, the max(0, cos) kink); the central difference is taken without them
    surf = relighter.surf

    def lit(x):
        st = [np.asarray(_sun(surf, x["sd"][0], geom)) > 0,
              np.asarray(_point(surf, to_internal_points(geom, x["pp"][0]), geom)) > 0]
        return np.stack(st)

    def shifted(k, i, h):
        x = dict(x0)
        x[k] = x0[k].at[(0, i) if x0[k].ndim == 2 else i].add(h)
        return x

    H = {"amb": 0.05, "se": 0.05, "pi": 0.05, "sd": 2e-3, "pp": 5e-3}
    base = lit(x0)
    if case == "shadow-edges":  # premise: lit ground pixels next to shadowed ones
        sun_lit = base[0].reshape(gb.shape)
        ground = np.asarray(gb.part) == 0
        edge = sum(np.sum(ground & np.roll(ground, 1, a) & (sun_lit != np.roll(sun_lit, 1, a))) for a in (0, 1))
        assert edge > 20  # measured: 37 neighbouring pairs straddle the shadow line
    for k, h in H.items():
        smooth = np.ones(base.shape[1], bool)
        for i in range(3):
            for sgn in (1, -1):
                smooth &= np.all(lit(shifted(k, i, sgn * h)) == base, 0)
        mask = jnp.asarray(smooth.reshape(gb.shape)[..., None].astype(np.float32))
        with jax.debug_nans(True):
            gk = np.asarray(jax.grad(loss)(x0, mask)[k]).reshape(-1)
        fd = np.array([(float(loss_j(shifted(k, i, h), mask)) - float(loss_j(shifted(k, i, -h), mask))) / (2 * h)
                       for i in range(3)])
        # float32 sums of ~7e3 pixels (|loss| ~ 3e3-6e3): rounding ~1e-7 |loss| / h, truncation
        # ~h^2 |f'''| for the direction and position; measured |grad - fd| <= 5.6e-4 of the
        # largest component (docs/stability.md), the bound is 9x that
        scale = max(np.abs(fd).max(), 1e-3)
        np.testing.assert_allclose(gk, fd, rtol=5e-3, atol=5e-3 * scale, err_msg=f"{case}: {k}")
        assert smooth.mean() > 0.5, (case, k)


def test_light_fit_runs_under_debug_nans():
    from relightjax.calibrate import card_pixels, crude_estimate, fit_lighting
    from relightjax.reference import shapes

    sun = unit([-0.55, -0.35, 0.76])
    true = Lighting.create(ambient=[0.6, 0.7, 0.9], suns=[(sun, [3.0, 2.9, 2.7])])
    card = shapes.calibration_card_gnomon(0.0, 0.0, size=0.3)
    V, F, P = concat(quad([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]]),
                     (np.asarray(card.vertices), np.asarray(card.faces)))
    geom = prepare_geometry(V, F, P)
    cam = look_at_camera([0.1, -1.2, 0.9], [0.0, 0.02, 0.06], 96, 72, 110.0, cx=47.65, cy=35.4)
    gb = rasterize(geom, cam)
    photo = 0.8 / np.pi * np.asarray(bake(gb, geom, true, HARD).irradiance)
    data = card_pixels(photo, gb, [1], albedo=[0.8] * 3, camera=cam, geom=geom)
    with jax.debug_nans(True):
        crude = crude_estimate(data, geom)
        fit = fit_lighting(data, geom, init=crude.lighting, n_starts=1, irls_rounds=1)
    assert fit.result == "successful"
    for leaf in jax.tree_util.tree_leaves(fit.lighting):
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert np.isfinite(fit.sun_std_deg) and np.isfinite(fit.residual_rms)
    assert np.all(np.isfinite(np.asarray(fit.ambient_std))) and np.all(np.isfinite(np.asarray(fit.sun_std)))
    # (accuracy is test_calibrate.py's business; this card is coarse, 96 x 72 without supersampling)
