"""The shadow-ray index (:mod:`relightjax.accel`) gives the brute-force answer, faster.

- bit-for-bit the brute-force sun term on cluttered scenes (open ground, closed boxes, a closed
  sphere, an open box), grazing and steep suns, image packets and runs of samples;
- watertight on shared edges and vertices exactly like the brute-force directional test;
- the closed-part cull: which parts count as closed, and inside a closed room every sample is in
  shadow (the cull keeps the faces a ray leaves through, whichever way the room is wound);
- sky visibility and a whole relit frame agree with the brute-force path.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from relightjax import xla
from relightjax.accel import MIN_TRIANGLES, SB, TB, build_index, occluded_directional_indexed
from relightjax.bake import BakeOptions, bake, surface_from_gbuffer
from relightjax.geometry import prepare_geometry
from relightjax.irradiance import Surface, point_term, sky_visibility, sphere_directions, sun_term
from relightjax.lights import Lighting
from relightjax.raster import rasterize
from relightjax.relight import Relighter
from scenes import box, concat, look_at_camera, quad
from test_shadow import grid_targets, SUN_DIRS

_sun = xla.jit(sun_term)
_occ = xla.jit(occluded_directional_indexed)
_sky = xla.jit(sky_visibility)


def unit(v):
    v = np.asarray(v, np.float64)
    return (v / np.linalg.norm(v)).astype(np.float32)


def clutter_scene(seed=0):
    rng = np.random.default_rng(seed)
    parts = [quad([[-6, -6, 0], [6, -6, 0], [6, 6, 0], [-6, 6, 0]])]
    for _ in range(30):
        c = rng.uniform(-4, 4, 2)
        s = rng.uniform(0.1, 0.7, 3)
        parts.append(box([c[0] - s[0], c[1] - s[1], 0], [c[0] + s[0], c[1] + s[1], 2 * s[2]]))
    sph = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    parts.append((np.asarray(sph.vertices) + [0.5, -0.3, 2.5], np.asarray(sph.faces)))
    v, f = box([-5, 3, 0], [-3, 5, 2.5])  # an open box (roof removed): must not be culled
    roof = np.abs(v[f].mean(1)[:, 2] - 2.5) < 1e-9
    parts.append((v, f[~roof]))
    V, F, P = concat(*parts)
    return V, F, P


@pytest.fixture(scope="module")
def clutter():
    V, F, P = clutter_scene()
    geom = prepare_geometry(V, F, P)
    cam = look_at_camera([9, -10, 8], [0, 0, 0.8], 160, 120, 150.0)
    gb = rasterize(geom, cam)
    return geom, gb, surface_from_gbuffer(gb)


def test_clutter_is_big_enough_for_the_index(clutter):
    geom, gb, surf = clutter
    assert geom.num_triangles >= MIN_TRIANGLES
    assert surf.index is None  # no geometry given: no index
    assert surface_from_gbuffer(gb, geom).index is not None
    assert surface_from_gbuffer(gb, geom, index=False).index is None


@pytest.mark.parametrize("elevation", [2.0, 25.0, 60.0, 90.0])
@pytest.mark.parametrize("tiles", [True, False])
def test_sun_term_equals_brute_force_bit_for_bit(clutter, elevation, tiles):
    geom, gb, surf = clutter
    idx_surf = surf.with_index(geom, gb.shape if tiles else None, force=True)
    for az in (10.0, 135.0, 260.0):
        e, a = np.radians(elevation), np.radians(az)
        d = jnp.asarray(unit([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)]))
        ref = np.asarray(_sun(surf, d, geom))
        got = np.asarray(_sun(idx_surf, d, geom))
        shadowed = np.asarray(surf.valid) & (ref == 0) & (np.asarray(d) @ np.asarray(surf.normal) > 0)
        assert shadowed.sum() > 20  # real shadows on screen
        np.testing.assert_array_equal(got, ref)


def test_watertight_on_edges_and_vertices_like_brute_force():
    # the seam targets of test_shadow (20x20 jittered grid, 800 triangles), rays toward +z
    geom, on_edge, on_vertex = grid_targets(20, 0.25)
    targets = np.concatenate([on_edge, on_vertex])
    for s in SUN_DIRS:
        s = unit(s)
        p = (targets - np.float32(0.3) * s).astype(np.float32)
        surf = Surface.from_points(p, np.broadcast_to(s, p.shape), offset=False)
        idx = build_index(surf, geom)
        occ = np.asarray(_occ(idx, jnp.asarray(s)))
        assert occ.all(), f"{(~occ).sum()} of {occ.size} seam rays leak through the index"


def test_closed_part_orientation():
    v, f = box([0, 0, 0], [1, 1, 1])
    parts = [v, f], [v + 3, f[:, ::-1]], [v + 6, f[:-1]], quad([[-9, -9, 0], [9, -9, 0], [9, 9, 0], [-9, 9, 0]])
    V, F, P = concat(*parts)
    geom = prepare_geometry(V, F, P)
    o = np.asarray(geom.orient)
    P = np.asarray(P)
    assert np.all(o[P == 0] == 1) and np.all(o[P == 1] == -1)  # outward, inward wound
    assert np.all(o[P == 2] == 0) and np.all(o[P == 3] == 0)  # a face missing, a quad


@pytest.mark.parametrize("inward", [False, True])
def test_inside_a_closed_room_everything_is_in_shadow(inward):
    # a closed box room with a closed box inside, camera inside: no sun ray escapes, whatever
    # the winding of the walls (the cull keeps the faces a ray leaves the solid through)
    rv, rf = box([-3, -3, 0], [3, 3, 3])
    rf = rf[:, ::-1] if inward else rf
    sub = trimesh.creation.icosphere(subdivisions=3, radius=0.6)
    V, F, P = concat((rv, rf), (np.asarray(sub.vertices) + [0.5, 0.5, 1.0], np.asarray(sub.faces)))
    geom = prepare_geometry(V, F, P)
    assert geom.num_triangles >= MIN_TRIANGLES
    o = np.asarray(geom.orient)
    assert np.all(o[np.asarray(P) == 0] == (-1 if inward else 1)) and np.all(o[np.asarray(P) == 1] == 1)
    cam = look_at_camera([-2.5, -2.5, 2.5], [1, 1, 0.5], 96, 72, 60.0)
    gb = rasterize(geom, cam)
    surf = surface_from_gbuffer(gb, geom)
    assert surf.index is not None and np.asarray(surf.valid).all()
    for d in (unit([0.3, 0.2, 1.0]), unit([-0.7, 0.5, 0.2]), unit([0.1, 0.1, -1.0])):
        term = np.asarray(_sun(surf, jnp.asarray(d), geom))
        assert np.all(term == 0), f"{np.sum(term > 0)} samples inside a closed room see the sun"


def test_sky_visibility_equals_brute_force(clutter):
    geom, gb, surf = clutter
    dirs = jnp.asarray(sphere_directions(24, 3))
    ref = np.asarray(_sky(surf, dirs, geom))
    got = np.asarray(_sky(surf.with_index(geom, gb.shape, force=True), dirs, geom))
    assert np.mean(ref[np.asarray(surf.valid)] < 0.9) > 0.05  # real occlusion on screen
    np.testing.assert_array_equal(got, ref)


def test_relit_frame_equals_brute_force(clutter, monkeypatch):
    import relightjax.accel as accel

    geom, gb, _ = clutter
    rng = np.random.default_rng(0)
    photo = rng.uniform(0.1, 0.9, gb.shape + (3,)).astype(np.float32)
    lo = Lighting.create(ambient=(0.3, 0.3, 0.35), suns=[(unit([0.4, -0.3, 0.8]), (3.0, 2.9, 2.7), 0.53)])
    new = Lighting.create(ambient=(0.2, 0.25, 0.3), suns=[(unit([-0.6, 0.2, 0.5]), (2.0, 2.0, 1.8), 0.0)])
    out = []
    for use in (True, False):
        monkeypatch.setattr(accel, "MIN_TRIANGLES", 0 if use else 10**9)
        baked = bake(gb, geom, lo, BakeOptions(sun_samples=8))
        r = Relighter.build(photo, gb, geom, baked)
        assert (r.surf.index is not None) == use
        out.append((np.asarray(baked.irradiance), np.asarray(r(new))))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])


def test_blocks_cover_every_triangle_once(clutter):
    geom, gb, surf = clutter
    idx = build_index(surf, geom, gb.shape)
    ids = np.asarray(idx.bid).reshape(-1)
    assert idx.bid.shape[1] == TB and idx.num_blocks % SB == 0
    np.testing.assert_array_equal(np.sort(ids[ids >= 0]), np.arange(geom.num_triangles))


_point = xla.jit(point_term)


@pytest.mark.parametrize("tiles", [True, False])
def test_point_term_equals_brute_force_bit_for_bit(clutter, tiles):
    geom, gb, surf = clutter
    idx_surf = surf.with_index(geom, gb.shape if tiles else None, force=True)
    # above the clutter, low and among the boxes, inside the sphere's bounding box, far away
    for lw in ([0.5, 0.5, 3.0], [2.0, -1.0, 0.4], [0.5, -0.3, 2.5], [-30.0, 20.0, 25.0], [0.0, 0.0, -2.0]):
        L = jnp.asarray(geom.to_internal(np.asarray(lw)))
        ref = np.asarray(_point(surf, L, geom))
        got = np.asarray(_point(idx_surf, L, geom))
        np.testing.assert_array_equal(got, ref)
    assert np.sum((ref == 0) & np.asarray(surf.valid)) > 20


def test_point_light_watertight_on_edges_like_brute_force():
    from test_shadow import LIGHTS

    geom, on_edge, _ = grid_targets(20, 0.25)
    for light in LIGHTS:
        light = np.asarray(light, np.float32)
        p = (light + np.float32(1.7) * (on_edge - light)).astype(np.float32)
        n = -(p - light) / np.linalg.norm(p - light, axis=1, keepdims=True)  # facing the light
        surf = Surface.from_points(p, n, offset=False)
        from relightjax.accel import occluded_toward_point_indexed

        occ = np.asarray(xla.jit(occluded_toward_point_indexed)(build_index(surf, geom), jnp.asarray(light)))
        assert occ.all(), f"{(~occ).sum()} of {occ.size} seam rays toward a point light leak"


@pytest.mark.parametrize("n_boxes", [3, 30])  # 38 triangles: the unrolled path; 362: the scan
def test_brute_force_culls_change_nothing_that_is_used(n_boxes):
    # the closed-part cull (boxes are closed) and the height cull of the brute-force pass give
    # the uncull result on every sample that faces the sun
    import dataclasses

    rng = np.random.default_rng(5)
    parts = [quad([[-6, -6, 0], [6, -6, 0], [6, 6, 0], [-6, 6, 0]])]
    for _ in range(n_boxes):
        c, s = rng.uniform(-3, 3, 2), rng.uniform(0.2, 0.8, 3)
        parts.append(box([c[0] - s[0], c[1] - s[1], 0], [c[0] + s[0], c[1] + s[1], 2 * s[2]]))
    V, F, P = concat(*parts)
    geom = prepare_geometry(V, F, P)
    assert np.all(np.asarray(geom.orient)[np.asarray(P) > 0] == 1) and np.all(np.asarray(geom.orient)[np.asarray(P) == 0] == 0)
    plain = dataclasses.replace(geom, orient=jnp.zeros_like(geom.orient), short_loop=0)
    assert geom.short_loop == 2 + 6 * n_boxes  # the ground, half of every box
    gb = rasterize(geom, look_at_camera([8, -9, 7], [0, 0, 0.5], 96, 72, 80.0))
    surf = surface_from_gbuffer(gb)
    for d in (unit([0.3, 0.2, 1.0]), unit([-0.8, 0.4, 0.25]), unit([0.05, -0.9, 0.1])):
        a = np.asarray(_sun(surf, jnp.asarray(d), geom))
        b = np.asarray(_sun(surf, jnp.asarray(d), plain))
        assert np.sum((a == 0) & np.asarray(surf.valid) & (np.asarray(surf.normal).T @ d > 0)) > 10
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("use_index", [True, False])
def test_odd_sized_image_is_stored_padded_and_relights_the_same(clutter, use_index, monkeypatch):
    """An odd width x odd height image: the Relighter stores its samples padded to a multiple
    of relight.PAD (invalid padding; the index maps the padding to an empty slot), and the
    frame equals what the unpadded samples give: A * (I_a sky + E max(0, n.s) V)."""
    import relightjax.accel as accel
    from relightjax.relight import PAD

    monkeypatch.setattr(accel, "MIN_TRIANGLES", 0 if use_index else 10**9)
    geom, _, _ = clutter
    cam = look_at_camera([9, -10, 8], [0, 0, 0.8], 159, 119, 150.0)
    gb = rasterize(geom, cam)
    N = 159 * 119
    photo = np.random.default_rng(1).uniform(0.1, 0.9, gb.shape + (3,)).astype(np.float32)
    lo = Lighting.create(ambient=(0.3, 0.3, 0.35), suns=[(unit([0.4, -0.3, 0.8]), (3.0, 2.9, 2.7), 0.0)])
    new = Lighting.create(ambient=(0.2, 0.25, 0.3), suns=[(unit([-0.6, 0.2, 0.5]), (2.0, 2.0, 1.8), 0.0)])
    r = Relighter.build(photo, gb, geom, bake(gb, geom, lo, BakeOptions(sun_samples=1, footprint=1)))
    assert r.samples.size % PAD == 0 and r.samples.size > N and r.surf.size == N
    assert (r.surf.index is not None) == use_index
    assert not np.asarray(r.samples.valid)[N:].any()
    rel = np.asarray(r.reliable).reshape(gb.shape)
    # the original lighting returns the photo (A = L_o / I_o, then A * I_o: two float32 roundings)
    np.testing.assert_allclose(np.asarray(r(lo))[rel], photo[rel], rtol=3e-7 * 4)
    surf = surface_from_gbuffer(gb, geom, index=False)
    term = np.asarray(_sun(surf, new.sun_direction[0], geom))
    shadowed = np.asarray(surf.valid) & (term == 0) & (np.asarray(new.sun_direction[0]) @ np.asarray(surf.normal) > 0)
    assert shadowed.sum() > 20
    Ir = (np.asarray(new.ambient)[:, None] * np.asarray(r.sky)[None, :N]
          + np.asarray(new.sun_irradiance[0])[:, None] * term[None])
    np.testing.assert_allclose(np.asarray(r.irradiance(new)), Ir, rtol=1e-6, atol=1e-7)
    valid = np.asarray(gb.valid)
    got = np.asarray(r(new))
    want = np.asarray(r.albedo)[:, :N].T.reshape(gb.shape + (3,)) * Ir.T.reshape(gb.shape + (3,))
    np.testing.assert_allclose(got[valid], want[valid], rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(got[~valid], photo[~valid])


def test_bisected_tile_packets_equal_brute_force_bit_for_bit(clutter, monkeypatch):
    """accel.SPLIT_LEVELS (tiles cut along their largest 3D extent, benchmarks/packets.py) only
    regroups the samples: the same bits as brute force, sun and point light."""
    import relightjax.accel as accel

    geom, gb, surf = clutter
    monkeypatch.setattr(accel, "SPLIT_LEVELS", 2)
    idx_surf = surf.with_index(geom, gb.shape, force=True)
    assert idx_surf.index.pvalid.shape[1] == accel.PT * accel.PT // 4
    for e, a in ((25.0, 135.0), (60.0, 10.0)):
        e, a = np.radians(e), np.radians(a)
        d = jnp.asarray(unit([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)]))
        np.testing.assert_array_equal(np.asarray(_sun(idx_surf, d, geom)), np.asarray(_sun(surf, d, geom)))
    L = jnp.asarray(geom.to_internal(np.array([2.0, -1.0, 0.4])))
    np.testing.assert_array_equal(np.asarray(_point(idx_surf, L, geom)), np.asarray(_point(surf, L, geom)))


@pytest.mark.parametrize("elevation", [3.0, 40.0])
def test_light_space_packets_equal_brute_force_bit_for_bit(clutter, monkeypatch, elevation):
    """Packets formed in light space (relightjax.lightspace): cached for the sun at build time
    (accel.LIGHT_DIR) and re-formed per frame inside the query (resort=True) only regroup the
    samples: the same bits as brute force (so does the query that stops a packet once all its
    samples are occluded, accel.EARLY_EXIT); and they are what they claim, light-space compact:
    their light-space boxes cover less area in all than the screen tiles' do."""
    import functools

    from relightjax import accel
    from relightjax.shadow import occluded_directional_soa, orthonormal_basis

    geom, gb, surf = clutter
    e, a = np.radians(elevation), np.radians(135.0)
    d = jnp.asarray(unit([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)]))
    tiles = surf.with_index(geom, gb.shape, force=True)
    monkeypatch.setattr(accel, "LIGHT_DIR", np.asarray(d))
    cached = surf.with_index(geom, gb.shape, force=True)
    monkeypatch.setattr(accel, "LIGHT_DIR", None)
    active = np.asarray(surf.valid) & (np.asarray(d) @ np.asarray(surf.normal) > 0)
    brute = np.asarray(xla.jit(occluded_directional_soa)(surf.position, d, geom, surf.tri, jnp.asarray(active)))
    resort = xla.jit(functools.partial(occluded_directional_indexed, resort=True))
    early = xla.jit(functools.partial(occluded_directional_indexed, early_exit=True, worklist=False))  # EARLY_EXIT
    for name, occ in (("cached", _occ(cached.index, d)), ("per frame", resort(tiles.index, d)),
                      ("tiles, early exit", early(tiles.index, d))):
        occ = np.asarray(occ)
        assert occ[active].sum() > 20 and not occ[~active].any(), name
        np.testing.assert_array_equal(occ[active], brute[active], err_msg=name)
    np.testing.assert_array_equal(np.asarray(_sun(cached, d, geom)), np.asarray(_sun(surf, d, geom)))

    e1, e2 = (np.asarray(u) for u in orthonormal_basis(d))

    def box_area(index):
        p = np.asarray(index.ppos)
        act = np.asarray(index.pvalid) & (np.einsum("knp,k->np", np.asarray(index.pnrm), np.asarray(d)) > 0)
        q = [np.einsum("knp,k->np", p, u) for u in (e1, e2)]
        ext = [np.where(act, c, -np.inf).max(1) - np.where(act, c, np.inf).min(1) for c in q]
        return float(np.sum(np.where(act.any(1), ext[0] * ext[1], 0.0)))

    ratio = box_area(cached.index) / box_area(tiles.index)
    print(f"light-space / screen-tile box area at {elevation} deg: {ratio:.3f}")
    assert ratio < (0.8 if elevation < 10 else 1.0)


@pytest.mark.parametrize("elevation", [3.0, 40.0])
def test_worklist_equals_brute_force_and_batched_bit_for_bit(clutter, monkeypatch, elevation):
    """The flat (packet, block) work list (accel.WORKLIST, the sun default, relightjax/worklist.py)
    tests the same candidate pairs as the batched packets (worklist=False): the same bits as brute
    force and as the batched path, also when the scene's candidate (packet, superblock) pairs overflow the segment
    capacity many times over (they are then taken in more segments, never dropped)."""
    import functools

    from relightjax import accel
    from relightjax.shadow import occluded_directional_soa

    geom, gb, surf = clutter
    e, a = np.radians(elevation), np.radians(135.0)
    d = jnp.asarray(unit([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)]))
    tiles = surf.with_index(geom, gb.shape, force=True)
    active = np.asarray(surf.valid) & (np.asarray(d) @ np.asarray(surf.normal) > 0)
    brute = np.asarray(xla.jit(occluded_directional_soa)(surf.position, d, geom, surf.tri, jnp.asarray(active)))
    batched = np.asarray(xla.jit(functools.partial(occluded_directional_indexed, worklist=False))(tiles.index, d))
    np.testing.assert_array_equal(batched[active], brute[active])
    assert brute[active].sum() > 20
    _assert_worklist_equals(occluded_directional_indexed, tiles.index, d, active, brute, batched, monkeypatch)
    assert accel.WORKLIST  # the default for suns: sun_term through the index is brute force's
    np.testing.assert_array_equal(np.asarray(xla.jit(sun_term)(tiles, d, geom)), np.asarray(_sun(surf, d, geom)))


def _assert_worklist_equals(query, index, light, active, brute, batched, monkeypatch):
    """``query(index, light, worklist=True)`` gives the batched path's bits (``batched``), with the
    default capacity and with the candidate (packet, superblock) pairs overflowing a capacity of 3
    many times over in chunks of 5 pairs: every packet holding an occluded sample has at least one
    candidate pair, so more such packets than 4x the capacity means the list overflows it."""
    import functools

    from relightjax import worklist

    P = index.pvalid.shape[1]
    shadowed_packets = np.unique(np.asarray(index.inv)[active & brute] // P).size
    for cap, chunk in ((None, None), (3, 5)):
        if cap is not None:
            assert shadowed_packets > 4 * cap, (shadowed_packets, cap)
            monkeypatch.setattr(worklist, "CAP", cap)
            monkeypatch.setattr(worklist, "CHUNK", chunk)
        occ = np.asarray(xla.jit(functools.partial(query, worklist=True))(index, light))
        assert not occ[~active].any()
        np.testing.assert_array_equal(occ, batched, err_msg=f"cap {cap}, chunk {chunk}")


@pytest.mark.parametrize("where", ["among the boxes", "above the clutter", "inside the sphere", "far away"])
def test_point_worklist_equals_brute_force_and_batched_bit_for_bit(clutter, monkeypatch, where):
    """Point lights through the flat (packet, block) work list (accel.WORKLIST_POINT, the default,
    relightjax/worklist.py): the candidate pairs are the batched packets' (the same cone cull), so
    the same bits as brute force and as the batched path (worklist=False), for lights inside
    the scene (among the boxes, above them, inside the closed sphere: all in shadow) and one far away, also when the candidate (packet, superblock) pairs overflow the
    segment capacity many times over and the chunks hold 5 pairs."""
    import functools

    from relightjax import accel
    from relightjax.accel import occluded_toward_point_indexed
    from relightjax.shadow import occluded_toward_point_soa

    geom, gb, surf = clutter
    lw = {"among the boxes": [2.0, -1.0, 0.4], "above the clutter": [-2.0, 1.0, 3.0],
          "inside the sphere": [0.5, -0.3, 2.5], "far away": [-30.0, 20.0, 25.0]}[where]
    L = jnp.asarray(geom.to_internal(np.asarray(lw)))
    tiles = surf.with_index(geom, gb.shape, force=True)
    p = np.asarray(surf.position)
    active = np.asarray(surf.valid) & (np.einsum("kn,kn->n", np.asarray(surf.normal), p - np.asarray(L)[:, None]) < 0)
    brute = np.asarray(xla.jit(occluded_toward_point_soa)(surf.position, L, geom, surf.tri))
    batched = np.asarray(xla.jit(functools.partial(occluded_toward_point_indexed, worklist=False))(tiles.index, L))
    np.testing.assert_array_equal(batched[active], brute[active])
    assert brute[active].sum() > 20
    assert (~brute[active]).sum() > 20 or where == "inside the sphere"  # there every sample is in its shadow
    _assert_worklist_equals(occluded_toward_point_indexed, tiles.index, L, active, brute, batched, monkeypatch)
    assert accel.WORKLIST_POINT  # the default: point_term through the index is brute force's
    np.testing.assert_array_equal(np.asarray(_point(tiles, L, geom)), np.asarray(_point(surf, L, geom)))


@pytest.mark.parametrize("inward", [False, True])
def test_point_closed_cull_in_a_closed_room_equals_brute_force(inward):
    """The point lights' closed-part cull (accel.POINT_CLOSED_CULL, off by default: on the 102k
    spheres 2 of 540k samples at the terminator differ, where brute force's rounding lets the
    segment hit the back face next to its own triangle; docs/performance.md) keeps the
    faces a segment can cross last before the light, from the light's winding number in each
    closed part: a closed room (either winding) with a closed sphere in it, the camera inside,
    lights in the room (the sphere casts a shadow), inside the sphere and outside the room (all
    in shadow): bit for bit brute force, work list and batched, and it culls what it should (the
    far half of a convex part seen from outside, nothing from inside)."""
    import functools

    from relightjax.accel import occluded_toward_point_indexed
    from relightjax.shadow import occluded_toward_point_soa
    from relightjax.worklist import closed_keep

    rv, rf = box([-3, -3, 0], [3, 3, 3])
    rf = rf[:, ::-1] if inward else rf
    sub = trimesh.creation.icosphere(subdivisions=3, radius=0.6)
    V, F, P = concat((rv, rf), (np.asarray(sub.vertices) + [0.5, 0.5, 1.0], np.asarray(sub.faces)))
    geom = prepare_geometry(V, F, P)
    gb = rasterize(geom, look_at_camera([-2.5, -2.5, 2.5], [1, 1, 0.5], 96, 72, 60.0))
    surf = surface_from_gbuffer(gb)
    idx = surf.with_index(geom, gb.shape, force=True).index
    brute = xla.jit(occluded_toward_point_soa)
    ind = {(wl, cc): xla.jit(functools.partial(occluded_toward_point_indexed, worklist=wl, closed_cull=cc))
           for wl in (True, False) for cc in (True, False)}
    part = np.asarray(P)[np.where(np.asarray(idx.bid) >= 0, np.asarray(idx.bid), 0)]
    real = np.asarray(idx.bid) >= 0
    for lw, where in (([1.6, 1.7, 1.2], "room"), ([0.5, 0.5, 1.0], "sphere"), ([9.0, 7.0, 5.0], "outside")):
        L = jnp.asarray(geom.to_internal(np.asarray(lw)))
        p = np.asarray(surf.position)
        active = np.asarray(surf.valid) & (np.einsum("kn,kn->n", np.asarray(surf.normal), p - np.asarray(L)[:, None]) < 0)
        b = np.asarray(brute(surf.position, L, geom, surf.tri))
        assert b[active].sum() > 20 and ((~b[active]).sum() > 20) == (where == "room"), where
        for k, f in ind.items():
            np.testing.assert_array_equal(np.asarray(f(idx, L))[active], b[active], err_msg=f"{where}, {k}")
        sl = np.einsum("knt,k->nt", np.asarray(idx.bn), np.asarray(L)) - np.asarray(idx.bw)
        keep = np.asarray(closed_keep(idx.bv, idx.bcull, idx.bpart, jnp.asarray(sl), L))
        # from outside a closed part its light-facing half stays; from inside, all of it (convex)
        kept_sphere, kept_room = keep[real & (part == 1)].mean(), keep[real & (part == 0)].mean()
        assert (kept_sphere == 1) if where == "sphere" else (0.3 < kept_sphere < 0.7), (where, kept_sphere)
        assert (kept_room == 0.5) if where == "outside" else (kept_room == 1), (where, kept_room)
