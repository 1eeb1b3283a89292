"""Our per-frame relighting next to what a user would pick instead, measured in the same run.

On one scene and one sun-moved frame (the scene's sun turned 20 degrees, see
``relightjax.bench.sun_moved``):

(i)   ours, shadow test alone: ``relightjax.irradiance.sun_term`` jitted on the Relighter's
      ``surf`` (every G-buffer pixel, offset origins, own triangle skipped), and ours, the whole
      sun-moved frame and the intensity-only frame (``relightjax bench``); also the same frame
      function compiled with ``jax.jit`` instead of ``eqx.filter_jit`` (``ours_plain_jit``);
(ii)  trimesh + Embree: ``trimesh.Trimesh(...).ray.intersects_any`` (the embreex intersector,
      asserted) on the same offset origins and direction, for the valid pixels; and embreex's
      ``OCCLUDED`` query called directly (origins pre-transformed: Embree's kernel without
      trimesh's conversions);
(iii) NumPy: Moller-Trumbore any-hit, a Python loop over triangles, vectorised over the pixels
      (float32, chunks of 2^16 pixels); per-triangle constants of the common direction hoisted;
      extrapolated linearly from the first triangles when the whole would take > 20 s;
(iv)  Mitsuba 3 ``Scene.ray_test`` on exactly our shadow rays (shadow rays alone), and its
      ``direct`` integrator, 1 spp, llvm variant (skipped if it does not work here),
      rendering the hard-shadow irradiance of a white copy of the scene (a ``directional``
      emitter + ``constant`` sky) at the same resolution: camera rays included, i.e. the whole
      frame; ``mi.render`` timed after a warm-up, ``dr.eval`` + ``dr.sync_thread``;
(v)   the memory-bandwidth floor of the intensity-only frame (bytes it must read and write,
      counted in ``bandwidth_floor``) over the measured copy bandwidth.

Prints a table on stderr and the JSON on stdout (and to ``--json``). Ratios are peer / ours (> 1: we are faster).

    python benchmarks/peers.py [SCENE.yaml] [--frames 20] [--scale-mp 1.0] [--json out.json]
    python benchmarks/peers.py --synthetic 5x5 --scale-mp 1.0   # ground + 5 icospheres (102k tris)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from relightjax.bake import BakeOptions
from relightjax.bench import (bench_scene, machine_info, public, scaled_scene, synthetic_scene, time_calls,
                              write_json)
from relightjax.demo import demo_scene_path
from relightjax.irradiance import sun_term
from relightjax.scene import load_lighting, load_scene
from relightjax.shadow import occluded_directional_soa

NUMPY_BUDGET_S = 20.0
NUMPY_CHUNK = 1 << 16


# ------------------------------------------------------------------------------------- (i) ours
_sun = jax.jit(sun_term)
_occ = jax.jit(occluded_directional_soa)


def ours_shadow(r, d, frames):
    """Time ``sun_term`` (through the Relighter's shadow index when it has one) and return the
    occlusion mask of the brute-force test (the index gives the same on pixels facing the sun)."""
    dj = jnp.asarray(d, jnp.float32)
    t = time_calls(lambda: _sun(r.surf, dj, r.geom), frames)
    t["index"] = r.surf.index is not None
    if r.surf.index is not None:
        from relightjax.accel import occluded_directional_indexed

        occ = np.asarray(jax.jit(occluded_directional_indexed)(r.surf.index, dj))
    else:
        occ = np.asarray(_occ(r.surf.position, dj, r.geom, r.surf.tri))
    return t, occ


def ours_plain_jit(r, lights, frames):
    """The Relighter's frame function compiled with ``jax.jit`` instead of ``eqx.filter_jit``
    (equinox adds a marker output, after which XLA:CPU no longer writes the ``(H, W, 3)`` result
    in place but transposes and copies it: a measurement for a possible core change)."""
    from relightjax import relight as rl

    raw = getattr(getattr(rl, "_relight", None), "__wrapped__", None)
    if raw is None:
        return {"skipped": "relightjax.relight._relight is no longer an eqx.filter_jit function"}
    f = jax.jit(raw, static_argnums=2)
    out = {}
    for case in ("sun_moved", "intensity_only"):
        L = lights[case]
        same = bool(np.array_equal(np.asarray(f(r, L, False)), np.asarray(r(L))))
        out[case] = {**time_calls(lambda: f(r, L, False), frames), "equal_to_relighter": same}
    return out


def ours_light_packets(r, lights, d, frames, rounds=3):
    """Ours with the shadow index's packets re-formed in light space per frame
    (``accel.RESORT``, ``relightjax.lightspace.relayout``: a ``jnp.argsort`` of one key per sample
    slot inside the jitted frame) against the default screen tiles: the whole sun-moved frame and
    the shadow test alone, each variant a jitted function of its own, timed alternately
    ``rounds`` times (median of the rounds' medians, min of all) so load changes hit both."""
    from relightjax import accel
    from relightjax import relight as rl

    raw = getattr(rl._relight, "__wrapped__", None)
    if raw is None or r.surf.index is None:
        return {"skipped": "no shadow index or relight._relight is not a jax.jit function"}

    def traced_with(flag, fn):
        def g(*a):
            old = accel.RESORT
            accel.RESORT = flag
            try:
                return fn(*a)
            finally:
                accel.RESORT = old
        return jax.jit(g)

    L = lights["sun_moved"]
    dj = jnp.asarray(d, jnp.float32)
    fns = {}
    for name, flag in (("tiles", False), ("light_space", True)):
        fns[f"frame_{name}"] = (traced_with(flag, lambda r_, L_: raw(r_, L_, False)), (r, L))
        fns[f"shadow_{name}"] = (traced_with(flag, lambda s_, d_, g_: sun_term(s_, d_, g_)), (r.surf, dj, r.geom))
    ref_img, ref_sh = np.asarray(r(L)), np.asarray(_sun(r.surf, dj, r.geom))
    out = {"equal_to_default": {k: bool(np.array_equal(np.asarray(f(*a)), ref_img if k.startswith("frame") else ref_sh))
                                for k, (f, a) in fns.items()}}
    med = {k: [] for k in fns}
    mins = {k: [] for k in fns}
    for _ in range(rounds):
        for k, (f, a) in fns.items():
            t = time_calls(lambda f=f, a=a: f(*a), frames)
            med[k].append(t["median_ms"])
            mins[k].append(t["min_ms"])
    for k in fns:
        out[k] = {"median_ms": float(np.median(med[k])), "min_ms": float(np.min(mins[k])), "round_medians_ms": med[k]}
    for part in ("frame", "shadow"):
        out[f"{part}_light_space_over_tiles"] = out[f"{part}_light_space"]["median_ms"] / out[f"{part}_tiles"]["median_ms"]
    return out


# ------------------------------------------------------------------------------ (ii) Embree
def embree_peer(r, d, valid, occ_ours, frames):
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    g = r.geom
    V = np.stack([np.asarray(g.v0), np.asarray(g.v1), np.asarray(g.v2)], 1).reshape(-1, 3)
    tm = trimesh.Trimesh(vertices=V, faces=np.arange(len(V)).reshape(-1, 3), process=False)
    if not isinstance(tm.ray, RayMeshIntersector):
        raise AssertionError(f"trimesh did not pick the Embree intersector (got {type(tm.ray)}); install embreex")
    O = np.ascontiguousarray(np.asarray(r.surf.position).T[valid], np.float32)
    D = np.ascontiguousarray(np.broadcast_to(np.asarray(d, np.float32), O.shape))
    t0 = time.perf_counter()
    tm.ray.intersects_any(O[:1], D[:1])  # builds the BVH (cached on the mesh)
    build_s = time.perf_counter() - t0
    n = max(1, min(frames, 5))
    hit = tm.ray.intersects_any(O, D)
    t = time_calls(lambda: tm.ray.intersects_any(O, D), n, warmup=0)
    sc = tm.ray._scene  # trimesh's _EmbreeWrap: origins are shifted and scaled for precision
    Os = ((O.astype(np.float64) - sc.origin) * sc.scale).astype(np.float32)
    hit_raw = sc.scene.run(Os, D, query="OCCLUDED") != -1
    t_raw = time_calls(lambda: sc.scene.run(Os, D, query="OCCLUDED"), n, warmup=0)
    return {"intersector": f"{type(tm.ray).__module__}.{type(tm.ray).__name__}", "bvh_build_s": build_s,
            "rays": int(len(O)), "intersects_any": t, "occluded_direct": t_raw,
            "agreement_with_ours": float(np.mean(hit == occ_ours[valid])),
            "agreement_occluded_with_ours": float(np.mean(hit_raw == occ_ours[valid]))}


# ------------------------------------------------------------------------------- (iii) NumPy
def numpy_any_hit(O, d, V0, V1, V2, tri_stop=None, eps=0.0):
    """Moller-Trumbore any-hit of rays ``O (3, M)`` float32 with the common direction ``d`` against
    triangles ``V0, V1, V2 (T, 3)``: a loop over triangles (``tri_stop`` of them) vectorised over
    pixel chunks. ``u = T.P / det``, ``v = D.Q / det``, ``t = E2.Q / det`` with ``T = O - v0``,
    ``P = D x E2``, ``Q = T x E1``; ``D`` is common, so ``v = T.(E1 x D) / det`` and
    ``t = T.(E1 x E2) / det``: three per-triangle constant vectors."""
    f32 = np.float32
    d = np.asarray(d, f32)
    E1, E2 = (V1 - V0).astype(f32), (V2 - V0).astype(f32)
    P = np.cross(d, E2)
    det = np.sum(E1 * P, 1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0).astype(f32)
    Pu = (P * inv[:, None]).astype(f32)
    Pv = (np.cross(E1, d) * inv[:, None]).astype(f32)
    Pt = (np.cross(E1, E2) * inv[:, None]).astype(f32)
    V0 = V0.astype(f32)
    T = len(V0) if tri_stop is None else min(tri_stop, len(V0))
    M = O.shape[1]
    occ = np.zeros(M, bool)
    for s in range(0, M, NUMPY_CHUNK):
        ox, oy, oz = O[0, s:s + NUMPY_CHUNK], O[1, s:s + NUMPY_CHUNK], O[2, s:s + NUMPY_CHUNK]
        oc = occ[s:s + NUMPY_CHUNK]
        for i in range(T):
            if not ok[i]:
                continue
            tx, ty, tz = ox - V0[i, 0], oy - V0[i, 1], oz - V0[i, 2]
            u = tx * Pu[i, 0] + ty * Pu[i, 1] + tz * Pu[i, 2]
            v = tx * Pv[i, 0] + ty * Pv[i, 1] + tz * Pv[i, 2]
            t = tx * Pt[i, 0] + ty * Pt[i, 1] + tz * Pt[i, 2]
            oc |= (u >= 0) & (v >= 0) & (u + v <= 1) & (t > eps)
    return occ


def numpy_peer(r, d, valid, occ_ours, frames):
    g = r.geom
    V0, V1, V2 = (np.asarray(x, np.float32) for x in (g.v0, g.v1, g.v2))
    O = np.ascontiguousarray(np.asarray(r.surf.position)[:, valid], np.float32)
    T = len(V0)
    # probe on a few triangles, then decide whether the whole fits the budget
    k = min(T, 8)
    t0 = time.perf_counter()
    numpy_any_hit(O, d, V0, V1, V2, tri_stop=k)
    per_tri = (time.perf_counter() - t0) / k
    est_s = per_tri * T
    if est_s > NUMPY_BUDGET_S:
        k = max(k, min(T, int(NUMPY_BUDGET_S / 4 / per_tri)))
        t0 = time.perf_counter()
        numpy_any_hit(O, d, V0, V1, V2, tri_stop=k)
        el = time.perf_counter() - t0
        return {"rays": int(O.shape[1]), "triangles_timed": k, "estimated": True,
                "median_ms": el / k * T * 1e3, "n": 1, "agreement_with_ours": None}
    n = max(1, min(frames, 5)) if est_s < 2 else 1
    hit = numpy_any_hit(O, d, V0, V1, V2)
    t = time_calls(lambda: numpy_any_hit(O, d, V0, V1, V2), n, warmup=0)
    return {"rays": int(O.shape[1]), "triangles_timed": T, "estimated": False, **t,
            "agreement_with_ours": float(np.mean(hit == occ_ours[valid]))}


# ------------------------------------------------------------------------------- (iv) Mitsuba
def look_at_camera(cam):
    """The Mitsuba look-at camera equal to an OpenCV :class:`~relightjax.camera.Camera`, or
    ``None`` when there is none (distortion, skew or pixels non-square by more than 0.1 %). A
    resized camera (``Camera.resized``: each focal length scaled by its own axis' ratio, e.g.
    1154/640 against 866/480) has pixels square to ~0.06 %: the look-at camera takes ``fx``, at
    most ~0.3 px off at a 1 MP image's edge (a timing peer; its visibility agreement is reported)."""
    from relightjax.reference.mitsuba import LookAtCamera

    K = cam.K
    if cam.has_distortion or abs(K[0, 1]) > 1e-9 or abs(K[0, 0] - K[1, 1]) > 1e-3 * K[0, 0]:
        return None
    W, H = cam.width, cam.height
    fov = math.degrees(2 * math.atan(W / (2 * K[0, 0])))
    c = cam.center
    lc = LookAtCamera(origin=tuple(c), target=tuple(c + cam.R[2]), up=tuple(-cam.R[1]), fov_deg=fov,
                      width=W, height=H,
                      principal_offset=((W / 2 - 0.5 - K[0, 2]) / W, (H / 2 - 0.5 - K[1, 2]) / H))
    assert np.allclose(lc.K(), K, atol=1e-3 * K[0, 0]), (lc.K(), K)
    assert np.allclose(lc.world_to_camera()[:3, :3], cam.R, atol=1e-9), (lc.world_to_camera(), cam.R)
    return lc


def mitsuba_peer(scene, lighting, r, occ_ours, frames):
    from relightjax.reference import mitsuba as rm

    variant = rm.pick_variant()
    if not variant.startswith("llvm"):
        return {"skipped": f"llvm_ad_rgb does not work here (would be {variant}, not comparable)"}
    import drjit as dr
    import mitsuba as mi
    import trimesh

    cam = look_at_camera(scene.camera)
    if cam is None:
        return {"skipped": "the camera has distortion, skew or non-square pixels: no Mitsuba look-at equivalent"}
    mesh = trimesh.Trimesh(np.asarray(scene.mesh.vertices), np.asarray(scene.mesh.faces), process=False)
    part = rm.Part("scene", mesh, (1.0, 1.0, 1.0))
    desc = rm.SceneDescription(parts=[part], camera=cam, original={})
    sd = np.asarray(lighting.sun_direction, np.float64)
    light = rm.check_lighting({
        "ambient": [float(x) for x in np.asarray(lighting.ambient)],
        "lights": [{"type": "sun", "direction": [float(x) for x in d], "irradiance": [float(x) for x in e],
                    "angular_diameter_deg": 0.0} for d, e in zip(sd, np.asarray(lighting.sun_irradiance))]})

    def load(ambient=True):
        sdict = {"type": "scene", "integrator": {"type": "direct"}, "sensor": rm.sensor(cam, 1, sampler="independent"),
                 "part0": rm.mitsuba_mesh(part, white=True)}
        sdict.update(rm.emitters(light, desc, ambient=ambient, lights=True))
        return mi.load_dict(sdict)

    t0 = time.perf_counter()
    sc = load()
    load_s = time.perf_counter() - t0

    def frame():
        img = mi.render(sc, spp=1, seed=0)
        dr.eval(img)
        dr.sync_thread()
        return img

    t0 = time.perf_counter()
    frame()
    first_s = time.perf_counter() - t0
    t = time_calls(frame, max(3, min(frames, 10)), warmup=1)
    # check, untimed: the sun alone (one emitter, so every emitter sample is the sun) against our
    # visibility, and the full irradiance (pi * radiance of the white copy) against ours
    H, W = r.shape
    valid = np.asarray(r.surf.valid)
    sun_only = np.pi * np.asarray(mi.render(load(ambient=False), spp=1, seed=1), np.float32)[..., :3].reshape(-1, 3)
    E = np.asarray(lighting.sun_irradiance, np.float32)[0]
    ours_sun = np.asarray(_sun(r.surf, jnp.asarray(sd[0], jnp.float32), r.geom))
    cos = np.clip(np.asarray(r.surf.normal).T @ sd[0], 0.0, None)
    lit_m = (sun_only[:, 1] > 0.5 * E[1] * cos) & (cos > 0)
    full = np.pi * np.asarray(frame(), np.float32)[..., :3].reshape(-1, 3)
    ours_full = np.asarray(lighting.ambient)[None] + ours_sun[:, None] * E[None]
    return {"variant": variant, "mitsuba_version": mi.__version__, "load_s": load_s, "first_render_s": first_s,
            **t, "spp": 1, "width": W, "height": H,
            "sun_visibility_agreement_with_ours": float(np.mean(lit_m[valid] == ((~occ_ours) & (cos > 0))[valid])),
            "mean_irradiance_ratio_mitsuba_over_ours": float(full[valid].mean() / ours_full[valid].mean())}


def mitsuba_ray_test_peer(r, d, valid, occ_ours, frames):
    """Mitsuba 3 ``Scene.ray_test`` (llvm variant, its own BVH) on exactly our shadow rays: the
    triangles of our internal frame, our offset origins of the pixels that face the sun, the
    sun direction; shadow rays alone, like the Embree rows. ``ray_test`` cannot skip a ray's own
    triangle, so the agreement with ours is reported (our offsets are a few float32 spacings)."""
    from relightjax.reference import mitsuba as rm

    variant = rm.pick_variant()
    if not variant.startswith("llvm"):
        return {"skipped": f"llvm_ad_rgb does not work here (would be {variant})"}
    import drjit as dr
    import mitsuba as mi

    g = r.geom
    V = np.stack([np.asarray(g.v0), np.asarray(g.v1), np.asarray(g.v2)], 1).reshape(-1, 3)
    m = mi.Mesh("ours", vertex_count=len(V), face_count=len(V) // 3, has_vertex_normals=False)
    params = mi.traverse(m)
    params["vertex_positions"] = dr.ravel(mi.Point3f(V.T.astype(np.float32)))
    params["faces"] = dr.ravel(mi.Vector3u(np.arange(len(V), dtype=np.uint32).reshape(-1, 3).T))
    params.update()
    t0 = time.perf_counter()
    sc = mi.load_dict({"type": "scene", "ours": m})
    build_s = time.perf_counter() - t0
    O = np.ascontiguousarray(np.asarray(r.surf.position).T[valid], np.float32)
    ray = mi.Ray3f(mi.Point3f(O.T), mi.Vector3f(np.broadcast_to(np.asarray(d, np.float32)[:, None], O.T.shape).copy()))

    def run():
        hit = sc.ray_test(ray)
        dr.eval(hit)
        dr.sync_thread()
        return hit

    hit = np.asarray(run(), bool)
    t = time_calls(run, max(3, min(frames, 10)), warmup=1)
    return {"variant": variant, "bvh_build_s": build_s, "rays": int(len(O)), **t,
            "threads": "Dr.Jit's LLVM backend: a thread pool over every core",
            "agreement_with_ours": float(np.mean(hit == occ_ours[valid]))}


# ----------------------------------------------------------------------------- (v) bandwidth
def copy_bandwidth(nbytes: int, reps: int = 10) -> dict:
    """GB/s of a copy of ``nbytes`` (read + write counted: 2 * nbytes per copy): ``jax`` (jitted
    ``x + 1``, XLA may use every core) and ``numpy`` (``np.copyto``, one core)."""
    n = max(1, nbytes // 4)
    x = jnp.ones((n,), jnp.float32)
    f = jax.jit(lambda a: a + 1.0)
    tj = time_calls(lambda: f(x), reps)
    x = None  # free before the numpy buffers (not del: the lambda above closes over the name)
    src = np.ones(n, np.float32)
    dst = np.empty_like(src)
    tn = time_calls(lambda: np.copyto(dst, src), reps)
    src = dst = None
    gb = 2 * n * 4 / 1e9
    return {"bytes": int(n * 4), "jax_GBps": gb / (tj["median_ms"] / 1e3), "numpy_GBps": gb / (tn["median_ms"] / 1e3)}


def frame_bytes(N: int, S: int, P: int) -> dict:
    """Bytes the intensity-only frame reads and writes, ``N`` pixels, ``S`` suns, ``P`` points.

    minimal (what any ratio relighter must touch): per pixel albedo-or-photo 3 f32 (a geometry
    pixel needs the albedo, a background pixel the photo), sky 1 f32, one unit term per light
    (S + P) f32, the valid mask 1 byte, the output 3 f32 written;
    as formulated (``Relighter``): albedo 3 f32 and photo 3 f32 both read everywhere, the rest the same.
    """
    minimal = N * (4 * 3 + 4 + 4 * (S + P) + 1 + 4 * 3)
    return {"minimal_bytes": int(minimal), "as_formulated_bytes": int(minimal + 12 * N),
            "count": "minimal: albedo|photo 3xN f32 + sky N f32 + unit terms (S+P)xN f32 + valid N u8 + "
                     "output 3xN f32; as formulated: + photo 3xN f32 (albedo and photo both read)"}


# ------------------------------------------------------------------------------------ driver
def load_input(args):
    if args.synthetic:
        try:
            ns, sub = (int(x) for x in args.synthetic.lower().split("x"))
        except ValueError:
            sys.exit(f"peers.py: --synthetic expects N_SPHERESxSUBDIVISION like 5x5, got {args.synthetic!r}")
        scene = synthetic_scene(ns, sub)
    else:
        scene = load_scene(args.scene or demo_scene_path())
    if args.scale_mp:
        scene = scaled_scene(scene, args.scale_mp)
    base = load_lighting(args.lighting) if args.lighting else scene.lighting
    return scene, base


def run_peers(args) -> dict:
    scene, base = load_input(args)
    res = bench_scene(scene, base, args.frames, BakeOptions(sun_samples=args.sun_samples),
                      cases=("sun_moved", "intensity_only"))
    prep, lights = res.pop("_prepared"), res.pop("_lightings")
    r = prep.relighter
    moved = lights["sun_moved"]
    d = np.asarray(moved.sun_direction[0], np.float32)  # world = internal direction (isotropic scaling)
    # the rays every peer traces: pixels that see geometry and face the sun (the others get
    # max(0, n.s) = 0 whatever the visibility; ours skips them too)
    valid = np.asarray(r.surf.valid) & (d @ np.asarray(r.surf.normal) > 0)
    out = {"ours": public(res)}
    log = lambda s: print(s, file=sys.stderr, flush=True)
    log(f"ours: frame {res['frame_ms_sun_moved']:.2f} ms, intensity-only {res['frame_ms_intensity_only']:.2f} ms")
    t, occ = ours_shadow(r, d, args.frames)
    out["ours_shadow"] = t
    log(f"ours shadow test alone: {t['median_ms']:.2f} ms")
    out["ours_plain_jit"] = ({"skipped": "--no-plain-jit"} if args.no_plain_jit
                             else ours_plain_jit(r, lights, args.frames))
    if "sun_moved" in out["ours_plain_jit"]:
        pj = out["ours_plain_jit"]
        log(f"ours through jax.jit: frame {pj['sun_moved']['median_ms']:.2f} ms, "
            f"intensity-only {pj['intensity_only']['median_ms']:.2f} ms")
    if args.light_packets:
        out["ours_light_packets"] = ours_light_packets(r, lights, d, args.frames)
        lp = out["ours_light_packets"]
        if "skipped" not in lp:
            log(f"ours, light-space packets against tiles (same run, alternated): frame "
                f"{lp['frame_light_space']['median_ms']:.2f} vs {lp['frame_tiles']['median_ms']:.2f} ms, shadow test "
                f"{lp['shadow_light_space']['median_ms']:.2f} vs {lp['shadow_tiles']['median_ms']:.2f} ms; "
                f"equal: {lp['equal_to_default']}")
    out["embree"] = embree_peer(r, d, valid, occ, args.frames)
    log(f"embree: {out['embree']['intersects_any']['median_ms']:.2f} ms")
    out["numpy"] = numpy_peer(r, d, valid, occ, args.frames)
    log(f"numpy: {out['numpy']['median_ms']:.2f} ms")
    if args.no_mitsuba:
        out["mitsuba"] = {"skipped": "--no-mitsuba"}
    else:
        out["mitsuba"] = mitsuba_peer(scene, moved, r, occ, args.frames)
        log(f"mitsuba: {out['mitsuba'].get('median_ms', out['mitsuba'].get('skipped'))}")
    if args.no_mitsuba:
        out["mitsuba_ray_test"] = {"skipped": "--no-mitsuba"}
    else:
        out["mitsuba_ray_test"] = mitsuba_ray_test_peer(r, d, valid, occ, args.frames)
        log(f"mitsuba ray_test: {out['mitsuba_ray_test'].get('median_ms', out['mitsuba_ray_test'].get('skipped'))}")
    out["threads"] = {"ours": f"XLA:CPU, {os.cpu_count()} cores", "embree_intersects_any": "trimesh: one thread",
                      "embree_occluded_direct": "embreex run(): one thread", "numpy": "one thread",
                      "mitsuba": "Dr.Jit LLVM thread pool, every core"}
    N = r.surf.size
    fb = frame_bytes(N, base.num_suns, base.num_points)
    bw_frame = copy_bandwidth(fb["minimal_bytes"])
    bw_big = copy_bandwidth(1 << 30, reps=5)
    best_frame = max(bw_frame["jax_GBps"], bw_frame["numpy_GBps"])
    best_big = max(bw_big["jax_GBps"], bw_big["numpy_GBps"])
    out["bandwidth_floor"] = {
        **fb, "copy_at_frame_size": bw_frame, "copy_1GiB": bw_big,
        "floor_ms": fb["minimal_bytes"] / (best_frame * 1e9) * 1e3,
        "floor_ms_as_formulated": fb["as_formulated_bytes"] / (best_frame * 1e9) * 1e3,
        "floor_ms_dram": fb["minimal_bytes"] / (best_big * 1e9) * 1e3,
        "note": "floor_ms uses the best copy bandwidth measured at the frame's own size (its working set "
                "stays in cache); floor_ms_dram the bandwidth of a 1 GiB copy"}
    ours_frame = res["frame_ms_sun_moved"]
    ours_sh = t["median_ms"]
    ratios = {
        "embree_intersects_any_over_ours_shadow": out["embree"]["intersects_any"]["median_ms"] / ours_sh,
        "embree_occluded_direct_over_ours_shadow": out["embree"]["occluded_direct"]["median_ms"] / ours_sh,
        "embree_intersects_any_over_ours_frame": out["embree"]["intersects_any"]["median_ms"] / ours_frame,
        "embree_occluded_direct_over_ours_frame": out["embree"]["occluded_direct"]["median_ms"] / ours_frame,
        "numpy_over_ours_shadow": out["numpy"]["median_ms"] / ours_sh,
        "intensity_only_over_floor": res["frame_ms_intensity_only"] / out["bandwidth_floor"]["floor_ms"],
        "intensity_only_over_floor_as_formulated":
            res["frame_ms_intensity_only"] / out["bandwidth_floor"]["floor_ms_as_formulated"],
        "intensity_only_over_floor_dram": res["frame_ms_intensity_only"] / out["bandwidth_floor"]["floor_ms_dram"],
    }
    if "intensity_only" in out["ours_plain_jit"]:
        ratios["intensity_only_plain_jit_over_floor"] = (out["ours_plain_jit"]["intensity_only"]["median_ms"]
                                                         / out["bandwidth_floor"]["floor_ms"])
    if "median_ms" in out["mitsuba"]:
        ratios["mitsuba_over_ours_frame"] = out["mitsuba"]["median_ms"] / ours_frame
    if "median_ms" in out["mitsuba_ray_test"]:
        ratios["mitsuba_ray_test_over_ours_shadow"] = out["mitsuba_ray_test"]["median_ms"] / ours_sh
    # the single-threaded peers against ours per core (ours uses every core)
    cores = os.cpu_count() or 1
    ratios["embree_occluded_direct_over_ours_shadow_per_core"] = (
        out["embree"]["occluded_direct"]["median_ms"] / (ours_sh * cores))
    out["ratios_peer_over_ours"] = ratios
    out["machine"] = machine_info()
    out["command"] = " ".join([os.path.basename(sys.executable)] + sys.argv)
    return out


def print_table(o: dict, file=sys.stdout) -> None:
    ours = o["ours"]
    print(f"# {ours['scene']}: {ours['width']}x{ours['height']} ({ours['pixels'] / 1e6:.2f} MP), "
          f"{ours['triangles']} triangles; {o['machine']['device']}, load {o['machine']['load_avg']}", file=file)
    rows = [("ours: whole sun-moved frame", ours["frame_ms_sun_moved"], None),
            ("ours: shadow test alone (sun_term)", o["ours_shadow"]["median_ms"], None),
            ("ours: intensity-only frame", ours["frame_ms_intensity_only"], None)]
    if "sun_moved" in o["ours_plain_jit"]:
        rows += [("ours via jax.jit: sun-moved frame", o["ours_plain_jit"]["sun_moved"]["median_ms"], None),
                 ("ours via jax.jit: intensity-only frame", o["ours_plain_jit"]["intensity_only"]["median_ms"], None)]
    rows += [
            ("trimesh+Embree intersects_any", o["embree"]["intersects_any"]["median_ms"],
             o["ratios_peer_over_ours"]["embree_intersects_any_over_ours_shadow"]),
            ("embreex OCCLUDED direct", o["embree"]["occluded_direct"]["median_ms"],
             o["ratios_peer_over_ours"]["embree_occluded_direct_over_ours_shadow"]),
            ("NumPy Moller-Trumbore" + (" (extrapolated)" if o["numpy"]["estimated"] else ""),
             o["numpy"]["median_ms"], o["ratios_peer_over_ours"]["numpy_over_ours_shadow"])]
    if "median_ms" in o["mitsuba"]:
        rows.append(("Mitsuba 3 direct 1 spp (whole frame)", o["mitsuba"]["median_ms"],
                     o["ratios_peer_over_ours"]["mitsuba_over_ours_frame"]))
    if "median_ms" in o.get("mitsuba_ray_test", {}):
        rows.append(("Mitsuba 3 ray_test (shadow rays alone)", o["mitsuba_ray_test"]["median_ms"],
                     o["ratios_peer_over_ours"]["mitsuba_ray_test_over_ours_shadow"]))
    bf = o["bandwidth_floor"]
    rows.append(("bandwidth floor, intensity-only frame", bf["floor_ms"],
                 1 / o["ratios_peer_over_ours"]["intensity_only_over_floor"]))
    for name, ms, ratio in rows:
        print(f"{name:45s} {ms:10.2f} ms" + ("" if ratio is None else f"   peer/ours {ratio:8.3g}"), file=file)
    if "skipped" in o["mitsuba"]:
        print(f"Mitsuba skipped: {o['mitsuba']['skipped']}", file=file)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", nargs="?", default=None, help="scene.yaml (default: the bundled demo scene)")
    ap.add_argument("--lighting", default=None, help="base lighting (default: the scene's own)")
    ap.add_argument("--frames", type=int, default=20, help="timed frames (median) for ours (default 20)")
    ap.add_argument("--scale-mp", type=float, default=None, help="rerun at about this many megapixels")
    ap.add_argument("--synthetic", default=None, help="N_SPHERESxSUBDIVISION: ground + icospheres instead of a scene")
    ap.add_argument("--sun-samples", type=int, default=1,
                    help="sun samples of the bake (default 1: the timed frames do not depend on it)")
    ap.add_argument("--no-mitsuba", action="store_true")
    ap.add_argument("--no-plain-jit", action="store_true", help="skip the jax.jit variant of our frame")
    ap.add_argument("--light-packets", action="store_true",
                    help="also time our frame and shadow test with packets re-formed in light space per frame")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    out = run_peers(args)
    print_table(out, file=sys.stderr)
    if args.json:
        write_json(args.json, out)
        print(f"wrote {args.json}", file=sys.stderr)
    json.dump(out, sys.stdout, indent=2)  # machine-readable on stdout, the table on stderr
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
