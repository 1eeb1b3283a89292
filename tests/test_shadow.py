"""Shadow rays (:mod:`relightjax.shadow`): each test is a statement of geometry.

- watertightness: rays through every shared edge and every interior vertex of a triangulated
  plane (regular and jittered grids; 32 triangles = the unrolled path, 800 = the block scan);
- agreement with Embree (trimesh's ``intersects_any``) on random rays in a cluttered mesh;
- a box's hard shadow on the ground equals the analytic shadow polygon;
- the offsets scale with the scene: the same shadow image at scales 1e-3, 1, 1e4 and 1e5 away,
  and no shadow acne;
- no NaN/Inf, and degenerate (zero-area) triangles never occlude.

All rays are built in the geometry's internal frame (``Geometry.to_internal``, host float64 then
one cast), as the library's callers do.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from relightjax import xla
from relightjax.bake import surface_from_gbuffer
from relightjax.geometry import prepare_geometry
from relightjax.irradiance import Surface, sun_term
from relightjax.raster import rasterize
from relightjax.shadow import UNROLL_MAX, any_hit, occluded_directional_soa, occluded_toward_point_soa
from scenes import box, box_on_plane, concat, look_at_camera, quad

_any_hit = xla.jit(any_hit)
# (N, 3) points, as the tests build them; the library takes (3, N)
_directional = xla.jit(lambda p, d, g, *a: occluded_directional_soa(p.T, d, g, *a))
_toward = xla.jit(lambda p, q, g, *a: occluded_toward_point_soa(p.T, q, g, *a))
_sun = xla.jit(sun_term, static_argnames=("shadows",))


def frame_free(geom):
    """The same triangles with ``centre``/``scale`` reset: the shadow functions never read them,
    but they are static fields (part of the jit cache key), so without this every grid of one
    size would compile again."""
    return dataclasses.replace(geom, centre=(0.0, 0.0, 0.0), scale=1.0)


def _xla_contracts_fma() -> bool:
    """True where XLA:CPU fuses ``a*b - c*d`` into ``fma(a, b, -c*d)``: then ``a*b - c*d`` is no
    longer the exact negation of ``c*d - a*b``, which is what the library's watertightness
    argument (module docstring of relightjax.shadow) relies on."""
    f = xla.jit(lambda a, b, c, d: a * b - c * d)  # one kernel, as for the edges of a mesh
    a, b, c, d = (jnp.asarray(x) for x in np.random.default_rng(0).uniform(-1, 1, (4, 4096)).astype(np.float32))
    return bool(np.any(np.asarray(f(a, b, c, d)) != -np.asarray(f(c, d, a, b))))


FMA_CONTRACTION = _xla_contracts_fma()


# ---------------------------------------------------------------------------------------------
# 1. watertightness
# ---------------------------------------------------------------------------------------------

def grid_plane(n: int, jitter: float = 0.0, seed: int = 0):
    """The plane z = 0 over [-1, 1]^2 as an n x n grid of quads, two triangles each (2 n^2
    triangles, shared edges and vertices, normals +z). ``jitter`` moves every interior vertex by
    up to that fraction of a cell in x and y (so no shared edge is axis-aligned).
    Returns ``(V, F, interior)`` with ``interior`` the mask of vertices surrounded by triangles."""
    g = np.linspace(-1.0, 1.0, n + 1)
    X, Y = np.meshgrid(g, g, indexing="ij")
    V = np.stack([X, Y, np.zeros_like(X)], -1).reshape(-1, 3)
    interior = (np.abs(V[:, 0]) < 1) & (np.abs(V[:, 1]) < 1)
    rng = np.random.default_rng(seed)
    V[interior, :2] += jitter * (2.0 / n) * rng.uniform(-1, 1, (int(interior.sum()), 2))
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V, F, interior


# 32 triangles take the unrolled path, 800 the scan over blocks; the jittered grids have the
# same topology, so they reuse the compiled code of their size
GRIDS = [(4, 0.0), (4, 0.25), (20, 0.0), (20, 0.25)]
EDGE_PARAMS = np.array([0.1, 0.3, 0.5, 0.7, 0.9], np.float32)
SUN_DIRS = [(0.3, 0.2, 1.0), (-0.5, 0.7, 0.6), (0.9, -0.1, 0.35)]  # tilted, toward +z
LIGHTS = [(0.2, 0.1, 1.5), (-1.3, 0.4, 0.8)]  # above the plane, one outside its footprint


@functools.lru_cache(maxsize=None)
def grid_targets(n: int, jitter: float):
    """Geometry, and target points exactly on the surface's seams, computed in float32 from the
    internal float32 vertices: ``(geom, edge_points (E*5, 3), interior_vertices (Vi, 3))``."""
    V, F, interior = grid_plane(n, jitter, seed=n)
    geom = prepare_geometry(V, F)
    assert np.all(np.asarray(geom.normal)[:, 2] > 0.99)  # no triangle folded by the jitter
    corners = [np.asarray(c) for c in (geom.v0, geom.v1, geom.v2)]
    vert = np.full((len(V), 3), np.nan, np.float32)
    for k in range(3):
        vert[F[:, k]] = corners[k]
    for k in range(3):  # premise: a shared vertex has bit-identical coordinates in every triangle
        np.testing.assert_array_equal(vert[F[:, k]], corners[k])
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    shared = uniq[count == 2]
    assert len(shared) == 3 * n * n - 2 * n  # every interior edge of the grid, once
    a, b = vert[shared[:, 0]], vert[shared[:, 1]]
    on_edge = (a[:, None, :] + EDGE_PARAMS[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3)
    return frame_free(geom), on_edge.astype(np.float32), vert[interior]


@functools.lru_cache(maxsize=None)
def leaks(kind: str, n: int, jitter: float):
    """Number of rays (toward +z, through a seam from below) that miss the plane:
    ``(edge_leaks, edge_rays, vertex_leaks, vertex_rays)``. Every such ray crosses the surface
    in exact arithmetic, and every target is well inside the union of the triangles around it,
    so a watertight test has zero misses."""
    geom, on_edge, on_vertex = grid_targets(n, jitter)
    targets = np.concatenate([on_edge, on_vertex])
    ne, N = len(on_edge), len(targets)
    rng = np.random.default_rng(100 + n)
    misses = []
    if kind == "any_hit":
        # a random direction per ray, never axis-aligned, from a random distance below
        d = rng.normal(size=(N, 3))
        d[:, 2] = np.abs(d[:, 2]) + 0.3
        d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
        L = rng.uniform(0.05, 0.5, N).astype(np.float32)
        o = (targets - L[:, None] * d).astype(np.float32)
        hit = _any_hit(jnp.asarray(o), jnp.asarray(d), jnp.asarray(2 * L), geom)
        misses.append(~np.asarray(hit))
    elif kind == "directional":
        for s in SUN_DIRS:
            s = (np.asarray(s) / np.linalg.norm(s)).astype(np.float32)
            p = (targets - np.float32(0.3) * s).astype(np.float32)  # below, along -direction
            misses.append(~np.asarray(_directional(jnp.asarray(p), jnp.asarray(s), geom)))
    elif kind == "toward_point":
        for light in LIGHTS:
            light = np.asarray(light, np.float32)
            p = (light + np.float32(1.7) * (targets - light)).astype(np.float32)  # below, same line
            misses.append(~np.asarray(_toward(jnp.asarray(p), jnp.asarray(light), geom)))
    m = np.concatenate([x[None] for x in misses])
    return (int(m[:, :ne].sum()), m[:, :ne].size, int(m[:, ne:].sum()), m[:, ne:].size)


RAY_KINDS = ["any_hit", "directional", "toward_point"]


def test_grid_sizes_cover_both_code_paths():
    assert 2 * 4 * 4 <= UNROLL_MAX < 2 * 20 * 20


def ray_count(n: int) -> int:
    """Rays per call in the seam tests of an n x n grid; the other tests on meshes of the same
    triangle count pad their rays to it, to reuse the compiled code."""
    _, on_edge, on_vertex = grid_targets(n, 0.0)
    return len(on_edge) + len(on_vertex)


def padded(x, n):
    """``x`` repeated (cyclically) to ``ray_count(n)`` rows."""
    return np.resize(np.asarray(x, np.float32), (ray_count(n),) + np.shape(x)[1:])


@pytest.mark.parametrize("kind", RAY_KINDS)
def test_grid_interiors_hit_and_miss_exactly(kind):
    # the baseline for the seam tests: rays through triangle centroids all hit; the same rays
    # started above the plane, or stopped before it, all miss (both code paths)
    for n, jitter in GRIDS[1::2]:
        geom, _, _ = grid_targets(n, jitter)
        c = padded((geom.v0 + geom.v1 + geom.v2) / 3, n)
        s = (np.array([0.2, -0.4, 1.0]) / np.linalg.norm([0.2, -0.4, 1.0])).astype(np.float32)
        light = np.array([0.3, -0.2, 1.2], np.float32)
        below, above = c - 0.25 * s, c + 0.25 * s
        if kind == "any_hit":
            run = lambda p, tmax: np.asarray(_any_hit(jnp.asarray(p), jnp.asarray(np.broadcast_to(s, p.shape)),
                                                      jnp.full(len(p), tmax, jnp.float32), geom))
            assert run(below, np.inf).all() and run(below, 0.3).all()
            assert not run(above, np.inf).any() and not run(below, 0.2).any()
        elif kind == "directional":
            run = lambda p: np.asarray(_directional(jnp.asarray(p), jnp.asarray(s), geom))
            assert run(below).all() and not run(above).any()
        else:
            run = lambda p: np.asarray(_toward(jnp.asarray(p), jnp.asarray(light), geom))
            assert run(light + 1.5 * (c - light)).all() and not run(light + 0.5 * (c - light)).any()


def _report(kind, which):
    col = 0 if which == "edge" else 2
    bad = []
    for n, jitter in GRIDS:
        r = leaks(kind, n, jitter)
        if r[col]:
            bad.append(f"{n}x{n} grid, jitter {jitter}: {r[col]} of {r[col + 1]} rays")
    return bad


@pytest.mark.parametrize("kind", RAY_KINDS)
def test_watertight_on_shared_edges(kind):
    # FMA_CONTRACTION says whether this machine's XLA contracts x*y - z*w (it did here): the edge
    # functions are antisymmetrised explicitly, f(a, b) - f(b, a), so this holds either way
    # zero leaks allowed: 5 points on every shared edge (computed in float32 from the float32
    # internal vertices, so within rounding of the edge), aimed at from below
    bad = _report(kind, "edge")
    assert not bad, f"{kind}: rays through shared edges that miss both triangles: {bad}"


@pytest.mark.parametrize("kind", [
    "directional",
    pytest.param("any_hit", marks=pytest.mark.xfail(strict=True, reason=(
        "known limitation (issue 6): the triple products round before the sign test, so around a "
        "vertex all spokes can round to the same side and a ray through the vertex misses its fan"))),
    pytest.param("toward_point", marks=pytest.mark.xfail(strict=True, reason=(
        "known limitation (issue 6): the cone test is a linear form n.D in the ray direction, "
        "exact on shared edges but not through a vertex"))),
])
def test_watertight_at_vertices(kind):
    # zero leaks allowed: rays aimed at every interior vertex (the union of its fan covers a
    # neighbourhood of it, so a ray within rounding of the vertex must hit)
    bad = _report(kind, "vertex")
    assert not bad, f"{kind}: rays through interior vertices that miss every triangle: {bad}"


# ---------------------------------------------------------------------------------------------
# 2. agreement with Embree
# ---------------------------------------------------------------------------------------------

def clutter(n_boxes: int, sphere_subdivisions: int | None, seed: int = 0):
    rng = np.random.default_rng(seed)
    parts = [quad([[-6, -6, 0], [6, -6, 0], [6, 6, 0], [-6, 6, 0]])]
    for _ in range(n_boxes):
        c = rng.uniform(-4, 4, 2)
        s = rng.uniform(0.1, 0.7, 3)
        parts.append(box([c[0] - s[0], c[1] - s[1], 0], [c[0] + s[0], c[1] + s[1], 2 * s[2]]))
    if sphere_subdivisions is not None:
        sph = trimesh.creation.icosphere(subdivisions=sphere_subdivisions, radius=1.0)
        parts.append((np.asarray(sph.vertices) + [0.5, -0.3, 2.5], np.asarray(sph.faces)))
    return concat(*parts)


@pytest.mark.parametrize("n_boxes, sphere, expect_unrolled", [(6, None, True), (40, 4, False)])
def test_any_hit_matches_embree(n_boxes, sphere, expect_unrolled):
    V, F, P = clutter(n_boxes, sphere)
    assert (len(F) <= UNROLL_MAX) == expect_unrolled  # 74 triangles, and 5602
    geom = prepare_geometry(V, F, P)
    mesh = trimesh.Trimesh(V, F, process=False)
    assert "embree" in type(mesh.ray).__module__, "Embree ray caster missing (embreex)"
    rng = np.random.default_rng(1)
    N = 50000
    lo, hi = V.min(0) - [1, 1, 0.5], V.max(0) + [1, 1, 1.0]
    o = rng.uniform(lo, hi, (N, 3))
    d = rng.normal(size=(N, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ref_any = mesh.ray.intersects_any(o, d)
    # first-hit distance for segments: any_hit(tmax) must equal (first hit < tmax)
    loc, ray, _ = mesh.ray.intersects_location(o, d, multiple_hits=False)
    t_first = np.full(N, np.inf)
    t_first[ray] = np.linalg.norm(loc - o[ray], axis=1)
    tmax_w = rng.uniform(0, 12, N)
    ref_seg = t_first < tmax_w
    oi, di = jnp.asarray(geom.to_internal(o)), jnp.asarray(d.astype(np.float32))
    got_any = np.asarray(_any_hit(oi, di, jnp.full(N, jnp.inf, jnp.float32), geom))
    got_seg = np.asarray(_any_hit(oi, di, jnp.asarray((tmax_w / geom.scale).astype(np.float32)), geom))
    assert 0.2 < ref_any.mean() < 0.8 and 0.1 < ref_seg.mean() < ref_any.mean()  # a real mix of both
    # Both tests are float32; they disagree only on rays that pass within float32 rounding
    # (~1e-7 relative) of an edge or start/end within rounding of a surface: for 5e4 random
    # rays the expected count is ~1e-3, so the bound 1e-4 (at most 4 rays) is loose.
    assert np.mean(got_any != ref_any) < 1e-4, np.sum(got_any != ref_any)
    assert np.mean(got_seg != ref_seg) < 1e-4, np.sum(got_seg != ref_seg)


# ---------------------------------------------------------------------------------------------
# 3. a box's hard shadow is the analytic shadow polygon
# ---------------------------------------------------------------------------------------------

def shadow_margin(xy, z, s, lo=-0.5, hi=0.5, top=1.0):
    """Signed distance (m; > 0 inside) of ground points ``xy (N, 2)`` at height ``z (N,)`` from
    the shadow of the box [lo, hi]^2 x [0, top] under the sun direction ``s``.

    Seen from height z the box's shadow is the convex hull of its cross-section (the base square)
    and its top square translated by ``v = -(top - z) s_xy / s_z``, i.e. the Minkowski sum of the
    square with the segment [0, v]: support h(u) = (hi-lo)/2 (|ux| + |uy|) + max(0, u.v) (square
    centred at the origin). The margin is min over the sum's edge normals (±x, ±y, ±v_perp) of
    h(u) - u.p: exact inside (distance to the boundary), a lower bound of the distance outside.
    """
    half = (hi - lo) / 2
    v = -(top - z)[:, None] * (np.asarray(s[:2]) / s[2])[None, :]
    vp = np.stack([-v[:, 1], v[:, 0]], 1) / np.linalg.norm(v, axis=1, keepdims=True)
    normals = [np.array([1.0, 0]), np.array([-1.0, 0]), np.array([0, 1.0]), np.array([0, -1.0])]
    out = np.full(len(xy), np.inf)
    for u in normals:
        u = np.broadcast_to(u, xy.shape)
        out = np.minimum(out, half * (np.abs(u[:, 0]) + np.abs(u[:, 1])) + np.maximum(0, np.sum(u * v, 1))
                         - np.sum(u * xy, 1))
    for u in (vp, -vp):
        out = np.minimum(out, half * (np.abs(u[:, 0]) + np.abs(u[:, 1])) - np.sum(u * xy, 1))
    return out


def sun_dir(elevation_deg, azimuth_deg):
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


SUNS = [(20, 30), (35, -120), (50, 200), (70, 80)]


def test_box_shadow_is_the_analytic_polygon():
    V, F, P = box_on_plane()  # ground quad [-4, 4]^2 (triangles 0, 1), box [-0.5, 0.5]^2 x [0, 1]
    geom = prepare_geometry(V, F, P)
    rng = np.random.default_rng(3)
    xy = rng.uniform(-3.6, 3.6, (100000, 2))
    pts = np.concatenate([xy, np.zeros((len(xy), 1))], 1)
    tri = np.where(xy[:, 1] <= xy[:, 0], 0, 1)  # the ground quad's triangles (0,1,2) and (0,2,3)
    surf = Surface.from_points(geom.to_internal(pts), np.tile([0.0, 0.0, 1.0], (len(xy), 1)), tri)
    z = geom.to_world(np.asarray(surf.position).T)[:, 2]  # each point's height after the offset
    assert np.all((z > 0) & (z < 2e-4))
    # Band: the analytic polygon is evaluated at each point's own (offset) height, so only float32
    # rounding separates the two: internal coordinates ~1 ulp (6e-8 x 5.7 m = 3e-7 m), light-space
    # edge functions a few ulps of O(1) products (~1e-6 internal = 6e-6 m). 1e-4 m is > 10x that.
    band = 1e-4
    foot = np.all(np.abs(xy) < 0.5 + band, axis=1)  # under the box: excluded
    for elev, az in SUNS:
        s = sun_dir(elev, az)
        term = np.asarray(_sun(surf, jnp.asarray(s.astype(np.float32)), frame_free(geom)))
        m = shadow_margin(xy, z, s)
        inside, outside = (m > band) & ~foot, (m < -band) & ~foot
        assert inside.sum() > 500 and outside.sum() > 10000
        assert np.all(term[inside] == 0), (elev, az, np.sum(term[inside] != 0))
        # lit points get exactly max(0, n.s) with n = +z
        np.testing.assert_allclose(term[outside], s[2], rtol=1e-6, err_msg=f"sun {elev}, {az}")
        # and the points within the band are few (the band is thin, not a hiding place)
        assert np.mean(np.abs(m) <= band) < 1e-3


# ---------------------------------------------------------------------------------------------
# 7. offsets scale with the scene: the same shadow image at any scale, no acne
# ---------------------------------------------------------------------------------------------

SCALES = [(1.0, 0.0), (1e-3, 0.0), (1e4, 0.0), (1.0, 1e5)]


@functools.lru_cache(maxsize=None)
def box_shadow_image(scale: float, offset: float):
    V, F, P = box_on_plane()
    geom = prepare_geometry(V * scale + offset, F, P)
    cam = look_at_camera(np.array([4.0, -3.5, 3]) * scale + offset, np.array([-0.3, -0.3, 0.2]) * scale + offset,
                         96, 72, 90.0)
    gb = rasterize(geom, cam)
    surf = surface_from_gbuffer(gb)
    s = sun_dir(35, 50).astype(np.float32)  # the shadow falls to the camera's left, in view
    term = np.asarray(_sun(surf, jnp.asarray(s), frame_free(geom))).reshape(gb.shape)
    # world positions in units of the unscaled scene, from the internal frame in float64 (the
    # float32 world positions of the G-buffer carry 8 mm of rounding 1e5 m away)
    pos = (geom.to_world(np.asarray(gb.position_internal).reshape(-1, 3)) - offset) / scale
    return term, np.asarray(gb.part), np.asarray(gb.normal), pos.reshape(gb.shape + (3,)), s


def test_shadow_image_is_scale_free_and_has_no_acne():
    ref_term, ref_part, _, _, s = box_shadow_image(1.0, 0.0)
    ref_shadow = (ref_term == 0)
    for scale, offset in SCALES:
        term, part, normal, pos, s = box_shadow_image(scale, offset)
        # same image: >= 99.9 % of pixels classified alike (only pixels whose ray grazes a
        # silhouette or a shadow boundary within float32 rounding may differ)
        assert np.mean((term == 0) == ref_shadow) >= 0.999, (scale, offset)
        assert np.mean(part == ref_part) >= 0.999
        cos = np.sum(normal * s, -1)
        # no acne: every ground pixel clearly outside the analytic shadow (band 1e-3 box sizes,
        # far more than rounding and the normal offset, 64 float32 spacings) is lit, exactly cos
        ground = part == 0
        m = shadow_margin(pos[ground][:, :2], pos[ground][:, 2], s.astype(np.float64))
        lit = ground.copy()
        lit[ground] = m < -1e-3
        assert lit.sum() > 1000
        assert np.mean(term[lit] == 0) == 0.0, (scale, offset, np.sum(term[lit] == 0))
        np.testing.assert_allclose(term[lit], cos[lit], rtol=1e-6)
        shadow = ground.copy()
        shadow[ground] = m > 1e-3
        assert shadow.sum() > 100 and np.all(term[shadow] == 0)
        # the box's own sun-facing faces cannot be shadowed by the (convex) box: no self-acne
        sunny_box = (part == 1) & (cos > 1e-3)
        assert sunny_box.sum() > 100 and np.all(term[sunny_box] > 0), (scale, offset)


@pytest.mark.parametrize("elevation", [10.0, 45.0])
def test_thin_fin_on_a_large_ground_casts_its_whole_shadow(elevation):
    """A fin 2 mm tall and 0.5 mm thick standing on a 200 m ground: the offset of the shadow-ray
    origins is local to each sample (float32 spacings at its own coordinates), not a fraction
    of the scene (2e-5 radii = 2.8 mm here, which lifted every ground origin above the fin and
    lit its whole shadow). Ground pixels in the analytic shadow band are shadowed, those
    clearly outside it are lit with exactly max(0, n.s)."""
    th, h = 0.25e-3, 2e-3
    V, F, P = concat(quad([[-100, -100, 0], [100, -100, 0], [100, 100, 0], [-100, 100, 0]]),
                     box([-th, -0.5, 0], [th, 0.5, h]))
    geom = prepare_geometry(V, F, P)
    cam = look_at_camera([0.01, 0, 0.05], [0.01, 0, 0], 96, 72, 120.0, up=(0, 1, 0))
    gb = rasterize(geom, cam)
    e = math.radians(elevation)
    s = np.array([-math.cos(e), 0.0, math.sin(e)], np.float32)
    term = np.asarray(_sun(surface_from_gbuffer(gb, geom), jnp.asarray(s), geom)).reshape(gb.shape)
    part = np.asarray(gb.part)
    x = geom.to_world(np.asarray(gb.position_internal).reshape(-1, 3))[:, 0].reshape(gb.shape)
    ground = part == 0
    end = th + h / math.tan(e)  # the band th < x < end is in the fin's shadow
    shadow = ground & (x > th + 2e-4) & (x < end - 2e-4)
    lit = ground & ((x < -th - 2e-4) | (x > end + 2e-4))
    assert shadow.sum() > 20 and lit.sum() > 1000
    assert np.all(term[shadow] == 0), np.mean(term[shadow] == 0)
    np.testing.assert_allclose(term[lit], float(s[2]), rtol=1e-6)
    assert np.all(term[(part == 1) & (np.asarray(gb.normal)[..., 2] > 0.5)] > 0)  # the fin's top is lit


# ---------------------------------------------------------------------------------------------
# 8. robustness: no NaN/Inf, degenerate triangles never occlude
# ---------------------------------------------------------------------------------------------

def degenerate_triangles(count: int):
    """Zero-area triangles spread over [-0.9, 0.9]^2 at heights 0.3..0.7: a repeated vertex,
    all three corners equal, and three collinear corners along x (exactly collinear after the
    cast: the corners share y and z)."""
    rng = np.random.default_rng(5)
    V, F = [], []
    for i in range(count):
        c = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(0.3, 0.7)])
        kind = i % 3
        if kind == 0:
            tri = [c, c, c + [0.3, 0.2, 0.0]]
        elif kind == 1:
            tri = [c, c, c]
        else:
            tri = [c - [0.3, 0, 0], c + [0.1, 0, 0], c + [0.3, 0, 0]]
        F.append(np.arange(3) + len(V))
        V.extend(tri)
    return np.array(V), np.array(F)


@pytest.mark.parametrize("n", [4, 20])  # the triangle counts of the grids: unrolled, and scanned
def test_degenerate_triangles_never_occlude(n):
    ground = quad([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    Vd, Fd = degenerate_triangles(2 * n * n - 2)
    V, F, P = concat(ground, (Vd, Fd))
    geom = prepare_geometry(V, F, P)
    assert np.all(np.asarray(geom.normal)[2:] == 0)  # premise: flagged degenerate
    # rays aimed exactly at points of every degenerate triangle (corners, midpoints), from just
    # above the ground upward: only the ground could be hit, and it lies behind the origins
    Vi = geom.to_internal(Vd).reshape(-1, 3, 3)
    targets = padded(np.concatenate([Vi[:, 0], Vi[:, 2], (Vi[:, 0] + Vi[:, 2]) / 2]), n)
    N = len(targets)
    s = (np.array([0.1, 0.05, 1.0]) / np.linalg.norm([0.1, 0.05, 1.0])).astype(np.float32)
    origins = (targets - 0.1 * s).astype(np.float32)  # 0.15 m below
    assert np.all(geom.to_world(origins)[:, 2] > 0.1)  # above the ground
    # toward a light above: segments through the targets, ending 10 % beyond them, still above
    # the ground (targets at heights >= 0.3, the light at 2)
    light = geom.to_internal([0.0, 0.0, 2.0])
    towards = (light + np.float32(1.1) * (targets - light)).astype(np.float32)
    assert np.all(geom.to_world(towards)[:, 2] > 0.1)
    geom = frame_free(geom)  # (shares the grid tests' compiled code)
    hit = np.asarray(_any_hit(jnp.asarray(origins), jnp.asarray(np.broadcast_to(s, (N, 3))),
                              jnp.full(N, jnp.inf, jnp.float32), geom))
    assert hit.dtype == bool and not hit.any()
    assert not np.asarray(_directional(jnp.asarray(origins), jnp.asarray(s), geom)).any()
    assert not np.asarray(_toward(jnp.asarray(towards), jnp.asarray(light), geom)).any()
    # and the same rays do see real triangles: the ground, aimed at from above
    down = np.asarray(_any_hit(jnp.asarray(origins), jnp.asarray(np.broadcast_to(-s, (N, 3))),
                               jnp.full(N, jnp.inf, jnp.float32), geom))
    assert down.all()


def test_no_nan_for_degenerate_rays_and_points_on_surfaces():
    V, F, P = box_on_plane()
    geom = prepare_geometry(V, F, P)
    Vi = geom.to_internal(V).astype(np.float32)
    # origins exactly on triangle planes (no offset, no ignore), at vertices and on the ground
    pts = np.concatenate([Vi, geom.to_internal([[0.3, -2.0, 0.0], [2.0, 1.0, 0.0], [0.5, 0.0, 0.5]])]).astype(np.float32)
    N = len(pts)
    dirs = np.tile(np.array([[0.0, 0.0, 1.0]], np.float32), (N, 1))
    rays = {
        "zero direction, tmax 0": (np.zeros((N, 3), np.float32), np.zeros(N, np.float32)),
        "zero direction, tmax inf": (np.zeros((N, 3), np.float32), np.full(N, np.inf, np.float32)),
        "unit direction, tmax 0": (dirs, np.zeros(N, np.float32)),
        "grazing along the ground": (np.tile(np.array([[1.0, 0, 0]], np.float32), (N, 1)), np.full(N, np.inf, np.float32)),
    }
    for name, (d, tmax) in rays.items():
        h = np.asarray(_any_hit(jnp.asarray(pts), jnp.asarray(d), jnp.asarray(tmax), geom))
        assert h.dtype == bool and h.shape == (N,), name
        if "tmax 0" in name or "zero direction" in name:
            assert not h.any(), name  # an empty segment / a zero direction hits nothing
    for s in ([0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]):  # incl. in-plane
        occ = np.asarray(_directional(jnp.asarray(pts), jnp.asarray(np.float32(s)), geom))
        assert occ.dtype == bool and occ.shape == (N,)
    # point lights on a surface: on the ground's plane, at a box corner, at the query points
    for light in [geom.to_internal([[1.5, 1.5, 0.0]])[0], Vi[-1], pts[0]]:
        occ = np.asarray(_toward(jnp.asarray(pts), jnp.asarray(np.float32(light)), geom))
        assert occ.dtype == bool and occ.shape == (N,)
    # a point at the light itself is never shadowed (the segment is empty)
    assert not np.asarray(_toward(jnp.asarray(pts[:1]), jnp.asarray(pts[0]), geom)).any()
