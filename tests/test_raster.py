"""Rasteriser: exact primary visibility, checked against OpenCV projection and Embree ray casts."""

import cv2
import numpy as np
import pytest
import trimesh

from relightjax.geometry import prepare_geometry
from relightjax.raster import rasterize
from scenes import box, box_on_plane, concat, look_at_camera, quad


def embree_ids(V, F, cam):
    m = trimesh.Trimesh(V, F, process=False)
    assert "embree" in type(m.ray).__module__, "Embree ray caster missing (embreex): the reference would be slow"
    o, d = cam.pixel_rays()
    d = d.reshape(-1, 3)
    idx, ray = m.ray.intersects_id(np.broadcast_to(o, d.shape), d, multiple_hits=False)
    ref = -np.ones(len(d), int)
    ref[ray] = idx
    return ref.reshape(cam.height, cam.width)


def clutter_scene(n=40, seed=0):
    rng = np.random.default_rng(seed)
    parts = [quad([[-6, -6, 0], [6, -6, 0], [6, 6, 0], [-6, 6, 0]])]
    for _ in range(n):
        c = rng.uniform(-4, 4, 2)
        s = rng.uniform(0.1, 0.7, 3)
        parts.append(box([c[0] - s[0], c[1] - s[1], 0], [c[0] + s[0], c[1] + s[1], 2 * s[2]]))
    sph = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    parts.append((np.asarray(sph.vertices) + [0, 0, 2.5], np.asarray(sph.faces)))
    return concat(*parts)


@pytest.mark.parametrize("dist", [(), (0.06, -0.03, 0.001, 0.0005, 0.0)])
def test_raster_matches_embree_and_opencv(dist):
    V, F, P = clutter_scene()
    cam = look_at_camera([9, -7, 6], [0, 0, 0.5], 300, 190, 260.0, fy=255.0, cx=140.5, cy=101.2, dist=dist)
    gb = rasterize(prepare_geometry(V, F, P), cam)
    tri = np.asarray(gb.tri_id)
    ref = embree_ids(V, F, cam)
    agree = np.mean(tri == ref)
    assert agree >= 0.999, agree
    # every hit position projects back onto its pixel centre (OpenCV's own projection)
    valid = tri >= 0
    pos = np.asarray(gb.position, np.float64)[valid]
    rvec, _ = cv2.Rodrigues(cam.R)
    uv, _ = cv2.projectPoints(pos, rvec, cam.t, cam.K, cam.dist if cam.dist.size else None)
    vv, uu = np.nonzero(valid)
    err = np.linalg.norm(uv.reshape(-1, 2) - np.stack([uu, vv], -1), axis=1)
    assert np.percentile(err, 99.9) < 0.01
    # geometric normals face the camera, part ids follow the triangles
    to_cam = cam.center - pos
    assert np.all(np.sum(np.asarray(gb.normal)[valid] * to_cam, -1) > 0)
    np.testing.assert_array_equal(np.asarray(gb.part)[valid], P[tri[valid]])
    # barycentrics reproduce the position
    b = np.asarray(gb.bary)[valid]
    corners = V[F[tri[valid]]]
    np.testing.assert_allclose(np.einsum("nk,nkj->nj", b, corners), pos, atol=2e-5 * 12)


def test_ground_plane_behind_camera_no_artefacts():
    # a huge ground plane that passes under and behind a low camera (near-plane crossing)
    V, F, P = concat(quad([[-100, -100, 0], [100, -100, 0], [100, 100, 0], [-100, 100, 0]]),
                     box([-0.5, -0.5, 0], [0.5, 0.5, 1]))
    cam = look_at_camera([0, -3, 0.4], [0, 0, 0.4], 160, 120, 120.0)
    gb = rasterize(prepare_geometry(V, F, P), cam)
    ref = embree_ids(V, F, cam)
    assert np.mean(np.asarray(gb.tri_id) == ref) >= 0.9995
    # the upper half of the image sees the sky (no geometry), not a reflected ground
    assert np.all(np.asarray(gb.tri_id)[:5] == -1)
    d = np.asarray(gb.depth)
    assert np.all(d[np.asarray(gb.tri_id) >= 0] > 0)


def test_empty_view_and_scale_invariance():
    V, F, P = box_on_plane()
    ids = [np.asarray(rasterize(prepare_geometry(V * s + off, F, P),
                                look_at_camera(np.array([6, -5, 4]) * s + off, np.array([0, 0, 0.3]) * s + off,
                                               64, 48, 60.0)).tri_id)
           for s, off in [(1.0, 0.0), (1e-3, 0.0), (1e4, 0.0), (1.0, 1e5)]]
    for other in ids[1:]:
        assert np.mean(other == ids[0]) >= 0.999
    away = look_at_camera([6, -5, 4], [20, -5, 4], 32, 24, 30.0)
    assert np.all(np.asarray(rasterize(prepare_geometry(V, F, P), away).tri_id) == -1)


def closed_room(n=6, half=5.0):
    """A closed box room (each wall an n x n grid of quads) with a few boxes standing inside."""
    parts = []
    g = np.linspace(-half, half, n + 1)
    for axis in range(3):
        for side in (-half, half):
            for i in range(n):
                for j in range(n):
                    c = np.zeros((4, 3))
                    u, v = [a for a in range(3) if a != axis]
                    c[:, axis] = side
                    c[:, u] = [g[i], g[i + 1], g[i + 1], g[i]]
                    c[:, v] = [g[j], g[j], g[j + 1], g[j + 1]]
                    parts.append(quad(c))
    for c in ([2.0, 1.0], [-2.5, -1.5], [1.0, -3.0]):
        parts.append(box([c[0] - 0.5, c[1] - 0.5, -half], [c[0] + 0.5, c[1] + 0.5, -half + 1.5]))
    return concat(*parts)


def test_camera_inside_a_room_matches_embree_and_bins_nothing_behind_it():
    from relightjax.raster import TILE, tile_pair_count

    V, F, P = closed_room()
    cam = look_at_camera([0.3, -0.2, -3.6], [4, 1, -4.2], 160, 120, 90.0)
    geom = prepare_geometry(V, F, P)
    gb = rasterize(geom, cam)
    ref = embree_ids(V, F, cam)
    assert np.all(ref >= 0)  # a closed room: every pixel sees a wall
    assert np.mean(np.asarray(gb.tri_id) == ref) >= 0.999
    count = np.asarray(tile_pair_count(geom, cam))
    z = (V[F] - cam.center) @ cam.R[2]  # (T, 3) camera-space depth of the corners
    behind = np.all(z <= 0, 1)
    assert behind.sum() > len(F) // 4 and np.all(count[behind] == 0)
    # a triangle crossing the camera plane is binned to the tiles its visible part can reach,
    # not the whole screen: the floor (below the camera, seen below the horizon) never reaches
    # the top row of tiles
    ntiles = -(-160 // TILE) * -(-120 // TILE)
    floor = np.all(V[F][..., 2] == -5.0, 1)
    crossing = floor & ~behind & np.any(z <= 0, 1)
    assert crossing.sum() > 0 and np.all(count[crossing] < ntiles)
    assert count.sum() < 0.2 * len(F) * ntiles


def test_pair_list_padded_to_its_bucket_bins_the_same_and_shares_one_program():
    """The (triangle, tile) pair list is compiled for ``size_bucket(total)`` entries: the padding
    sorts after every real pair and counts in no tile, so the binning equals the exact-length one
    entry for entry, and poses of one scene at one size whose totals share a bucket share the
    binning and tile programs."""
    import jax

    from relightjax import raster
    from traced import traced

    V, F, P = box_on_plane()
    geom = prepare_geometry(V, F, P)
    totals, programs = [], []
    poses = ([4.0, -5.0, 3.0], [4.5, -5.5, 3.2], [2.0, -3.0, 1.5])  # 127, 120 and 192 pairs
    for eye in poses:
        cam = look_at_camera(eye, [0.0, 0.0, 0.3], 160, 120, 140.0)
        _, _, _, (c0, r0, nc, count), ntx, nty = raster._setup(geom, cam)
        total = int(np.sum(np.asarray(count)))
        bucket = raster.size_bucket(total)
        assert total <= bucket <= max(64, 1.25 * total)
        nt = ntx * nty
        exact = raster._bin_pairs(c0, r0, nc, count, ntx, total=total, ntiles=nt)
        padded = raster._bin_pairs(c0, r0, nc, count, ntx, total=bucket, ntiles=nt + 7)  # 7 extra tiles
        np.testing.assert_array_equal(np.asarray(padded[0])[:total], np.asarray(exact[0]))
        np.testing.assert_array_equal(np.asarray(padded[1])[:nt], np.asarray(exact[1]))
        np.testing.assert_array_equal(np.asarray(padded[2])[:nt], np.asarray(exact[2]))
        assert not np.asarray(padded[2])[nt:].any() and int(np.sum(np.asarray(padded[2]))) == total
        totals.append(total)
        programs.append(bucket)
    # the first two poses differ in their pair counts but not in their bucket: one program
    assert totals[0] != totals[1] and programs[0] == programs[1]
    jax.clear_caches()
    with traced() as names:
        for eye in poses[:2]:
            rasterize(geom, look_at_camera(eye, [0.0, 0.0, 0.3], 160, 120, 140.0))
    assert names.count("_raster_tiles") == 1, names


def test_lists_padded_to_their_buckets_rasterise_the_same_and_share_programs(monkeypatch):
    """The rasteriser compiles its triangle list for ``size_bucket(T)`` entries (zero-area
    triangles, binned to no tile), its pair list for ``size_bucket(pairs)`` and its tile list for
    ``size_bucket(tiles)`` (extra tiles that count no pair): the G-buffer equals the one from
    exact-length lists in every field, bit for bit; two scenes of different triangle counts and
    frames in one bucket trace the per-triangle, coefficient and assembly programs once, and two
    image widths whose tile and pair counts share buckets trace the per-triangle, binning and
    tile programs once."""
    import jax

    from relightjax import raster
    from traced import traced

    (V0, F0, P0), (V1, F1, P1) = clutter_scene(40), clutter_scene(41)
    geoms = [prepare_geometry(V0, F0, P0), prepare_geometry(2.0 * V1 + [1.0, -0.5, 0.0], F1, P1)]
    T = [g.num_triangles for g in geoms]
    assert T[0] != T[1] and raster.size_bucket(T[0]) == raster.size_bucket(T[1]) > T[1]
    assert geoms[0].scale != geoms[1].scale and geoms[0].centre != geoms[1].centre
    cam = look_at_camera([9, -7, 6], [0, 0, 0.5], 176, 120, 140.0)  # 88 tiles in a list of 96
    assert raster.size_bucket(11 * 8) == 96
    padded = rasterize(geoms[0], cam)
    assert np.asarray(padded.valid).mean() > 0.4  # 49% of the pixels see geometry
    with monkeypatch.context() as m:  # every list at its exact length (as before the buckets)
        m.setattr(raster, "size_bucket", lambda n: max(n, 1))
        exact = rasterize(geoms[0], cam)
    for name in ("tri_id", "bary", "depth", "position", "position_internal", "normal", "part"):
        np.testing.assert_array_equal(np.asarray(getattr(padded, name)), np.asarray(getattr(exact, name)), err_msg=name)
    assert np.asarray(raster.tile_pair_count(geoms[0], cam)).shape == (T[0],)
    jax.clear_caches()
    with traced() as names:
        for g in geoms:
            rasterize(g, cam)
    for program in ("_triangle_tile_ranges", "_camera_coeffs", "_assemble"):
        assert names.count(program) == 1, (program, names)
    jax.clear_caches()
    with traced() as names:
        for width in (176, 192):  # 88 and 96 tiles, 5,962 and 6,059 pairs: buckets 96 and 6,144
            rasterize(geoms[0], look_at_camera([9, -7, 6], [0, 0, 0.5], width, 120, 140.0))
    for program in ("_triangle_tile_ranges", "_bin_pairs", "_raster_tiles"):
        assert names.count(program) == 1, (program, names)
