"""Irradiance terms (:mod:`relightjax.irradiance`) against closed-form radiometry.

- a sun on tilted planes: ``E max(0, cos theta)`` plus ambient; zero on the back side;
- a point light on a plane: ``I h / r^3`` in world units at any scale and 1e5 m away;
- soft shadows: the penumbra of a straight edge is the circular-segment law of a uniform disc,
  and an unoccluded surface gets the cap-averaged cosine ``cos(theta_c) (1 + cos a) / 2``;
- sky visibility: 1 on an open plane, ``1 - (1 - d / sqrt(d^2 + H^2)) / 2`` beside a wall;
- no NaN/Inf for lights on surfaces, grazing suns and degenerate triangles.

Monte Carlo tolerances are set from the sample counts (measured over many seeds in the
comments), not tuned to the seed used here.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from relightjax import xla
from relightjax.bake import BakeOptions, bake_surface
from relightjax.geometry import prepare_geometry
from relightjax.irradiance import (Surface, point_term, sky_visibility, soft_sun_term, sphere_directions,
                                   sun_cone_samples, sun_term)
from relightjax.lights import Lighting
from scenes import concat, quad

_sun = xla.jit(sun_term, static_argnames=("shadows",))
_point = xla.jit(point_term, static_argnames=("shadows",))
_soft = xla.jit(soft_sun_term)
_sky = xla.jit(sky_visibility)

UP = np.array([0.0, 0.0, 1.0])


def unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def ground_quad(half=1.0, z=0.0):
    return quad([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])


def ground_tri(xy):
    """Triangle of :func:`ground_quad` under each point: faces (0,1,2) hold y <= x, (0,2,3) y >= x."""
    return np.where(xy[:, 1] <= xy[:, 0], 0, 1)


def positions_world(geom, surf):
    """The (offset) shading points of ``surf`` in world units, float64."""
    return geom.to_world(np.asarray(surf.position).T)


def rgb_last(I, N):
    I = np.asarray(I)
    assert I.shape in ((N, 3), (3, N))
    return I if I.shape == (N, 3) else I.T


# ---------------------------------------------------------------------------------------------
# 4. sun on tilted planes, point light in world units, back sides
# ---------------------------------------------------------------------------------------------

TILTS_DEG = [0, 15, 40, 65, 85, 110, 130, 180]  # 130 and 180 face away from the sun


def tilted_planes():
    """One unit quad per tilt ``tau`` about the x axis, normal (0, -sin tau, cos tau), side by
    side along x (3 m apart). The sun below has no x component, so a shadow ray keeps its x and
    can never reach another plane."""
    parts, pts, nrm, tri = [], [], [], []
    g = np.linspace(-0.4, 0.4, 5)
    for k, tau in enumerate(np.radians(TILTS_DEG)):
        c = np.array([3.0 * k, 0.0, 0.0])
        u, w = np.array([1.0, 0, 0]), np.array([0, math.cos(tau), math.sin(tau)])
        parts.append(quad([c - 0.5 * u - 0.5 * w, c + 0.5 * u - 0.5 * w, c + 0.5 * u + 0.5 * w, c - 0.5 * u + 0.5 * w]))
        a, b = np.meshgrid(g, g)
        a, b = a.ravel(), b.ravel()
        pts.append(c + a[:, None] * u + b[:, None] * w)
        nrm.append(np.tile(np.cross(u, w), (len(a), 1)))
        tri.append(2 * k + np.where(b <= a, 0, 1))  # the quad's triangles split along its diagonal
    V, F, _ = concat(*parts)
    return V, F, np.concatenate(pts), np.concatenate(nrm), np.concatenate(tri)


def test_sun_on_tilted_planes_is_E_cos_plus_ambient():
    V, F, P, N_, tri = tilted_planes()
    geom = prepare_geometry(V, F)
    surf = Surface.from_points(geom.to_internal(P), N_, tri)
    s = unit([0.0, -0.5, 0.8660254037844386])  # elevation 60 deg: n.s = cos(tau - 30 deg)
    E, ambient = np.array([2.0, 1.5, 1.0]), np.array([0.2, 0.3, 0.4])
    lighting = Lighting.create(ambient=ambient, suns=[(s, E)])
    I, sky, suns, points = bake_surface(surf, geom, lighting, BakeOptions(sun_samples=1))
    cos = np.maximum(N_ @ s, 0.0)
    assert np.sum(cos == 0) == 2 * 25 and np.sum(cos > 0.1) == 6 * 25  # front and back planes present
    # float32: unit vectors rounded to 6e-8 per component and a 3-term dot product give an
    # absolute error < 3e-7 on cos; rtol 1e-5 (atol 1e-6 for the zeros) leaves > 10x margin
    np.testing.assert_allclose(np.asarray(suns[0]), cos, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(sky), 1.0)  # constant ambient: sky = 1
    np.testing.assert_allclose(rgb_last(I, len(P)), ambient[None] + E[None] * cos[:, None], rtol=1e-5, atol=1e-6)
    # the unshadowed term is the same cosine (nothing occludes these planes)
    np.testing.assert_array_equal(np.asarray(_sun(surf, jnp.asarray(s.astype(np.float32)), geom, shadows=False)),
                                  np.asarray(suns[0]))


SCENE_FRAMES = [(1.0, 0.0), (1e-3, 0.0), (1e4, 0.0), (1.0, 1e5), (1e-3, 1e5), (1e4, 1e5)]


def point_light_scene(scale, offset):
    V, F = ground_quad()
    geom = prepare_geometry(V * scale + offset, F)
    g = np.linspace(-0.93, 0.91, 9)
    X, Y = np.meshgrid(g, g)
    xy = np.stack([X.ravel(), Y.ravel()], 1)
    P = np.concatenate([xy, np.zeros((len(xy), 1))], 1) * scale + offset
    L = np.array([0.2, -0.1, 0.8]) * scale + offset  # h = 0.8 (scaled), r up to ~1.5 h
    return geom, P, L, ground_tri(xy)


@pytest.mark.parametrize("scale, offset", SCENE_FRAMES)
def test_point_light_is_I_h_over_r3_in_world_units(scale, offset):
    geom, P, L, tri = point_light_scene(scale, offset)
    Lint = jnp.asarray(geom.to_internal(L))  # host-side recentring, as the docs prescribe
    n = np.tile(UP, (len(P), 1))
    # on the plane itself (no offset, unshadowed): the textbook I cos / r^2 = I h / r^3
    on_plane = Surface.from_points(geom.to_internal(P), n, tri, offset=False)
    d = L - P
    r = np.linalg.norm(d, axis=1)
    # tolerance: the internal frame is exact to one float32 rounding (6e-8 relative, whatever the
    # scale or the translation), r^2, rsqrt, the division and scale^2 add a few ulps: ~1e-6;
    # rtol 1e-5 is 10x that (measured 3e-7)
    np.testing.assert_allclose(np.asarray(_point(on_plane, Lint, geom, shadows=False)), d[:, 2] / r**3, rtol=1e-5)
    # the bake's shading points (offset off the plane, shadow rays on): the same law at the
    # actual points (the offset moves them a few float32 spacings toward the light)
    surf = Surface.from_points(geom.to_internal(P), n, tri)
    Pa = positions_world(geom, surf)
    d = L - Pa
    r = np.linalg.norm(d, axis=1)
    np.testing.assert_allclose(np.asarray(_point(surf, Lint, geom)), d[:, 2] / r**3, rtol=1e-5)


@pytest.mark.parametrize("scale, offset", SCENE_FRAMES)
def test_baked_point_light_is_I_h_over_r3_in_world_units(scale, offset):
    # the same law through the public path: a Lighting in world coordinates, bake_surface
    geom, P, L, tri = point_light_scene(scale, offset)
    surf = Surface.from_points(geom.to_internal(P), np.tile(UP, (len(P), 1)), tri)
    intensity = np.array([3.0, 2.0, 1.0])
    I, _, _, points = bake_surface(surf, geom, Lighting.create(points=[(L, intensity)]), BakeOptions())
    d = L - positions_world(geom, surf)
    law = d[:, 2] / np.linalg.norm(d, axis=1) ** 3
    np.testing.assert_allclose(np.asarray(points[0]), law, rtol=1e-5)  # tolerance as above
    np.testing.assert_allclose(rgb_last(I, len(P)), law[:, None] * intensity[None], rtol=1e-5)


def test_back_side_gets_nothing():
    V, F = ground_quad()
    geom = prepare_geometry(V, F)
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.9, 0.9, (64, 2))
    P = np.concatenate([xy, np.zeros((64, 1))], 1)
    tri = ground_tri(xy)
    down = Surface.from_points(geom.to_internal(P), np.tile(-UP, (64, 1)), tri)  # the underside
    up = Surface.from_points(geom.to_internal(P), np.tile(UP, (64, 1)), tri)
    for s in ([0.3, 0.1, 0.9], [0.0, 0.0, 1.0], [-0.7, 0.2, 0.1]):  # suns above
        s = jnp.asarray(unit(s).astype(np.float32))
        for shadows in (True, False):
            assert np.all(np.asarray(_sun(down, s, geom, shadows=shadows)) == 0)
        assert np.all(np.asarray(_sun(up, s, geom)) > 0)
    above = jnp.asarray(geom.to_internal([0.1, 0.2, 0.7]))
    below = jnp.asarray(geom.to_internal([0.1, 0.2, -0.7]))
    for shadows in (True, False):
        assert np.all(np.asarray(_point(down, above, geom, shadows=shadows)) == 0)
        assert np.all(np.asarray(_point(up, below, geom, shadows=shadows)) == 0)
    assert np.all(np.asarray(_point(up, above, geom)) > 0) and np.all(np.asarray(_point(down, below, geom)) > 0)


# ---------------------------------------------------------------------------------------------
# 5. soft shadows
# ---------------------------------------------------------------------------------------------

def visible_fraction_uniform_disc(x, rho):
    """Fraction of a uniform disc of radius ``rho`` on the lit side of a straight edge whose
    shadow line is at signed distance ``x`` (> 0: the point is outside the geometric shadow):
    one minus the circular segment beyond distance x from the centre,
    ``1 - (acos(u) - u sqrt(1 - u^2)) / pi`` with ``u = x / rho`` clipped to [-1, 1]."""
    u = np.clip(np.asarray(x) / rho, -1.0, 1.0)
    return 1.0 - (np.arccos(u) - u * np.sqrt(1.0 - u * u)) / np.pi


def test_penumbra_of_a_straight_edge_is_the_circular_segment_law():
    # occluder: a horizontal slab (quad) at height h over x < 0; ground z = 0; sun at zenith with
    # angular diameter alpha. From a ground point at x the sun's disc of directions, projected
    # onto the slab plane, is a disc of radius rho = h tan(alpha / 2) around (x, y, h); the slab
    # edge x = 0 cuts it at distance x from the centre.
    h, alpha, K = 1.0, 2.0, 1024
    half = math.radians(alpha) / 2
    slab = quad([[-2, -2, h], [0, -2, h], [0, 2, h], [-2, 2, h]])
    V, F, _ = concat(quad([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]]), slab)
    geom = prepare_geometry(V, F)
    rho = h * math.tan(half)
    x = np.linspace(-1.25, 1.25, 101) * rho
    xy = np.concatenate([np.stack([x, np.full_like(x, y)], 1) for y in (0.37, -0.81)])
    surf = Surface.from_points(geom.to_internal(np.concatenate([xy, np.zeros((len(xy), 1))], 1)),
                               np.tile(UP, (len(xy), 1)), ground_tri(xy))
    dirs = sun_cone_samples(UP, alpha, K, seed=7)
    soft = np.asarray(_soft(surf, jnp.asarray(dirs), geom))
    unoccluded = (1 + math.cos(half)) / 2  # the cap-averaged cosine (next test)
    f = visible_fraction_uniform_disc(xy[:, 0], rho)
    # Tolerance 0.03: the estimator's error for K = 1024 stratified samples (32 x 32 strata of the
    # cap), measured over 500 seeds: max over these points 0.0078 on average, 0.0155 at worst
    # (for K = 256: 0.022 / 0.040, too close to 0.03). The model error of a uniform disc (the cap
    # is uniform in solid angle, cos^3 denser at its rim in the tangent plane) is < 5e-4.
    err = soft / unoccluded - f
    assert np.max(np.abs(err)) < 0.03, np.max(np.abs(err))
    # exactly: with every sample direction w, the point is lit iff x + (h - z) w_x / w_z >= 0;
    # only a sample grazing the edge within float32 rounding (~1e-6 m) may differ, each worth 1/K
    w = dirs.astype(np.float64)
    z = positions_world(geom, surf)[:, 2]
    lit = (xy[:, :1] + (h - z)[:, None] * (w[None, :, 0] / w[None, :, 2])) >= 0
    replica = np.mean(lit * w[None, :, 2], axis=1)
    assert np.max(np.abs(soft - replica)) <= 2.0 / K, np.max(np.abs(soft - replica)) * K
    # outside the penumbra: fully lit / fully dark, exactly
    dark, bright = xy[:, 0] < -1.01 * rho, xy[:, 0] > 1.01 * rho
    assert dark.sum() == bright.sum() == 2 * 10
    assert np.all(soft[dark] == 0)
    np.testing.assert_allclose(soft[bright], np.mean(w[:, 2]), rtol=1e-6)


def test_unoccluded_soft_sun_is_the_cap_averaged_cosine():
    # For directions uniform in solid angle over a cap of half-angle a around d, and a surface
    # normal n at angle theta_c from d with the whole cap above the horizon:
    #   mean(n.w) = n . (int_cap w dw) / Omega,  int_cap w dw = d * 2 pi int_0^a cos t sin t dt
    #             = d pi sin^2 a,  Omega = 2 pi (1 - cos a)
    #   => mean(n.w) = cos(theta_c) sin^2 a / (2 (1 - cos a)) = cos(theta_c) (1 + cos a) / 2.
    # alpha = 20 deg makes (1 + cos a) / 2 = 0.9924, 76x the tolerance away from plain cos.
    alpha, K = 20.0, 16384
    half = math.radians(alpha) / 2
    V, F = ground_quad()
    geom = prepare_geometry(V, F)
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.9, 0.9, (16, 2))
    surf = Surface.from_points(geom.to_internal(np.concatenate([xy, np.zeros((16, 1))], 1)),
                               np.tile(UP, (16, 1)), ground_tri(xy))
    for theta_c in (0.0, 30.0, 60.0):
        t = math.radians(theta_c)
        d = np.array([math.sin(t) * math.cos(1.0), math.sin(t) * math.sin(1.0), math.cos(t)])
        soft = np.asarray(_soft(surf, jnp.asarray(sun_cone_samples(d, alpha, K, seed=11)), geom))
        # tolerance 1e-4: stratified K = 16384 (128^2) has error <= 1.8e-5 over 100 seeds at 60 deg
        # (the along-axis part averages exactly, only the jitter in azimuth remains: ~ sin a / K)
        np.testing.assert_allclose(soft, math.cos(t) * (1 + math.cos(half)) / 2, atol=1e-4, rtol=0)


# ---------------------------------------------------------------------------------------------
# 6. sky visibility
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("K", [5, 64, 1000])
def test_sky_visibility_is_one_on_an_open_plane(K):
    V, F = ground_quad()
    geom = prepare_geometry(V, F)
    rng = np.random.default_rng(K)
    xy = rng.uniform(-0.95, 0.95, (50, 2))
    surf = Surface.from_points(geom.to_internal(np.concatenate([xy, np.zeros((50, 1))], 1)),
                               np.tile(UP, (50, 1)), ground_tri(xy))
    dirs = sphere_directions(K, seed=3)
    assert np.any(dirs[:, 2] > 0)  # the estimate is a ratio over the upper hemisphere's samples
    # exactly 1: visible samples add the same cosines to numerator and denominator
    np.testing.assert_array_equal(np.asarray(_sky(surf, jnp.asarray(dirs), geom)), 1.0)


def test_sky_visibility_beside_a_long_wall():
    # A wall x = 0, 0 <= z <= H, |y| <= 20 (40 m long, effectively infinite: the part of an
    # infinite wall beyond |y| = Y0 blocks ~ H^2 d / (6 pi Y0^3) < 3e-5 of the cosine-weighted
    # sky here). For an upward-facing point at distance d the wall hides the directions with
    # w_x > 0 below the plane through the wall's top edge, tilted by beta = atan(H / d); its
    # projection on the unit disc (Nusselt) is the half disc minus a half ellipse of semi-axes
    # 1 and cos(beta): area pi (1 - cos beta) / 2, so the visible cosine-weighted fraction is
    #   1 - (1 - d / sqrt(d^2 + H^2)) / 2      (1/2 at the foot of the wall).
    H, K = 1.0, 4096
    V, F = quad([[0, -20, 0], [0, 20, 0], [0, 20, H], [0, -20, H]])
    geom = prepare_geometry(V, F)
    d = np.array([1e-3, 0.25, 0.5, 1.0, 2.0, 4.0])
    P = np.concatenate([np.stack([-d, np.full_like(d, y), np.zeros_like(d)], 1) for y in (0.0, 1.3)])
    surf = Surface.from_points(geom.to_internal(P), np.tile(UP, (len(P), 1)))
    dirs = sphere_directions(K, seed=5)
    sky = np.asarray(_sky(surf, jnp.asarray(dirs), geom))
    Pa = positions_world(geom, surf)
    dist, Heff = -Pa[:, 0], H - Pa[:, 2]  # the offset raises the points by a few float32 spacings
    expected = 1 - (1 - dist / np.sqrt(dist**2 + Heff**2)) / 2
    # Tolerance 0.01: a 4096-point rotated Fibonacci sphere (~2048 above the horizon) integrates
    # this indicator with error <= 0.0045 over 200 rotations (1024 points: up to 0.011)
    np.testing.assert_allclose(sky, expected, atol=0.01, rtol=0)
    assert abs(sky[0] - 0.5) < 0.01  # the foot of the wall sees half the (cosine-weighted) sky
    # exactly, sample by sample: a direction is blocked iff it reaches the wall's rectangle
    w = dirs.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = dist[:, None] / w[None, :, 0]
        blocked = (w[None, :, 0] > 0) & (np.abs(Pa[:, 1:2] + t * w[None, :, 1]) <= 20) & (t * w[None, :, 2] <= Heff[:, None])
    c = np.maximum(w[:, 2], 0)[None, :]
    replica = np.sum(c * ~blocked, 1) / np.sum(c, 1)
    # only directions within float32 rounding of the wall's edges may differ: allow two samples
    # (weight cos / sum(cos) <= 1 / 1000 each)
    assert np.max(np.abs(sky - replica)) <= 2e-3, np.max(np.abs(sky - replica))


# ---------------------------------------------------------------------------------------------
# 8. no NaN / Inf
# ---------------------------------------------------------------------------------------------

def test_irradiance_is_finite_for_lights_on_surfaces_and_degenerate_triangles():
    ground = ground_quad()
    # zero-area triangles above the ground: repeated corner, all corners equal, collinear along x
    degen = (np.array([[0.1, 0.1, 0.5], [0.1, 0.1, 0.5], [0.4, 0.3, 0.5],
                       [-0.3, 0.2, 0.4], [-0.3, 0.2, 0.4], [-0.3, 0.2, 0.4],
                       [-0.5, -0.2, 0.6], [0.0, -0.2, 0.6], [0.5, -0.2, 0.6]]), np.arange(9).reshape(3, 3))
    V, F, _ = concat(ground, degen)
    geom = prepare_geometry(V, F)
    assert np.all(np.asarray(geom.normal)[2:] == 0)
    Vi = geom.to_internal(V)
    xy = np.array([[0.1, 0.1], [-0.3, 0.2], [0.0, -0.2], [0.5, -0.2], [0.7, -0.6], [-0.8, 0.9]])
    P = np.concatenate([xy, np.zeros((len(xy), 1))], 1)
    n = np.tile(UP, (len(P), 1))
    surf = Surface.from_points(geom.to_internal(P), n, ground_tri(xy))
    on_plane = Surface.from_points(geom.to_internal(P), n, offset=False)  # exactly on the plane, no ignore
    # the degenerate triangles sit right above the first points: they must not shadow them
    for s in (UP, unit([0.3, 0.0, 1.0]), unit([1.0, 0.0, 0.0]), unit([0.0, 1.0, 0.0])):  # incl. grazing
        s32 = jnp.asarray(s.astype(np.float32))
        np.testing.assert_allclose(np.asarray(_sun(surf, s32, geom)), max(s[2], 0.0), atol=1e-7)
        assert np.all(np.isfinite(np.asarray(_sun(on_plane, s32, geom))))
    lights = {"on the ground plane": geom.to_internal([0.6, 0.6, 0.0]), "at a ground corner": Vi[0],
              "at a degenerate triangle": Vi[2], "at a shading point": np.asarray(surf.position)[:, 0],
              "at an unoffset point": geom.to_internal(P[1])}
    for name, L in lights.items():
        for sf in (surf, on_plane):
            for shadows in (True, False):
                v = np.asarray(_point(sf, jnp.asarray(np.float32(L)), geom, shadows=shadows))
                assert np.all(np.isfinite(v)) and np.all(v >= 0), name
    # a light exactly at a surface point gives no light there (cos = 0 at r = 0), not Inf
    v = np.asarray(_point(surf, jnp.asarray(np.asarray(surf.position)[:, 0]), geom))
    assert v[0] == 0
    # soft sun and sky with degenerate triangles right above: no NaN, and nothing occluded
    soft = np.asarray(_soft(surf, jnp.asarray(sun_cone_samples(UP, 5.0, 64, 0)), geom))
    np.testing.assert_allclose(soft, (1 + math.cos(math.radians(2.5))) / 2, atol=1e-3)
    np.testing.assert_array_equal(np.asarray(_sky(surf, jnp.asarray(sphere_directions(256, 0)), geom)), 1.0)
    assert np.all(np.isfinite(np.asarray(_sky(on_plane, jnp.asarray(sphere_directions(256, 0)), geom))))
