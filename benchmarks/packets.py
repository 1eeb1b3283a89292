"""Packet shapes of the shadow index, measured in one run on one scene (issue 13's first step).

For a scene (default: ground + 5 icospheres, 102k triangles, ``relightjax.bench.synthetic_scene``)
at ``--scale-mp`` MP: the G-buffer samples indexed with screen tiles of ``PT x PT`` pixels
(``relightjax.accel.PT``) bisected ``L`` times along their largest 3D extent
(``relightjax.accel.SPLIT_LEVELS``: 2^L packets of PT^2 / 2^L samples per tile, so a tile across a
depth discontinuity becomes a near and a far packet), for each ``PT:L`` of ``--variants``, and
the sun-moved shadow test (``irradiance.sun_term``, jitted) timed for each (median and min of
``--frames`` calls), alternating the variants ``--rounds`` times so load changes hit all of them (a suffix ``+wl`` / ``+batch``:
the same packets through the flat (packet, block) work list, ``accel.WORKLIST``, the sun default,
``relightjax/worklist.py``, or through the batched packets); every variant's result is checked
equal (bit for bit) to the first's (16:0, today's default before this benchmark: the tests check
the index against brute force). 8:0 (8x8 tiles, 64 samples) is the control for 16:2 (64-sample
packets cut by geometry instead of by screen position). Also the per-frame light-space sort the issue proposes as the alternative:
``jnp.argsort`` of one int32 key per sample, timed alone.

``--light point``: the shadow test toward the point light of ``relightjax.bench.point_added``
(``irradiance.point_term``, jitted) instead of the moved sun; ``+wl`` / ``+batch`` then switch
``accel.WORKLIST_POINT`` (the point lights' work list, the default, or their batched packets)
and ``+cc`` / ``+nocc`` turn their closed-part cull on / off (``accel.POINT_CLOSED_CULL``, off by
default: its results are counted against the first variant's, not asserted equal); the pair
counts are the sun's and are left out.

    python benchmarks/packets.py [--synthetic 5x5] [--scale-mp 0.3] [--variants 16:0,16:2,8:0] [--json out.json]
    python benchmarks/packets.py --light point --variants 16:0+wl,16:0+batch,16:0+wl+cc [--synthetic 8x3 --scale-mp 1]
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from relightjax import accel
from relightjax.bake import point_light_internal, surface_from_gbuffer
from relightjax.bench import (
    bench_lightings,
    machine_info,
    point_added,
    scaled_scene,
    synthetic_scene,
    time_calls,
    write_json,
)
from relightjax.geometry import prepare_geometry
from relightjax.irradiance import point_term, sun_term
from relightjax.raster import rasterize


def log(s):
    print(s, file=sys.stderr, flush=True)


def pair_tests(index, d) -> dict:
    """Counted work of the index toward ``d`` (numpy): candidate (packet, block) pairs after the
    box and height culls, and the ray x triangle tests they cost (every slot of the packet
    against every triangle slot of the block) per active sample."""
    d = np.asarray(d, np.float64)
    e1, e2 = (np.asarray(e, np.float64) for e in accel.orthonormal_basis(jnp.asarray(d, jnp.float32)))
    V = np.asarray(index.bv, np.float64)  # (3, 3, NB, TB)
    X, Y, Hd = (np.einsum("cknt,k->cnt", V, u) for u in (e1, e2, d))
    nd = np.einsum("knt,k->nt", np.asarray(index.bn, np.float64), d)
    live = (nd != 0) & (np.asarray(index.bid) >= 0) & (np.asarray(index.bcull) * nd >= 0)
    lv = np.broadcast_to(live, X.shape)
    mn = lambda a: np.where(lv, a, np.inf).min((0, 2))
    mx = lambda a: np.where(lv, a, -np.inf).max((0, 2))
    bx0, bx1, by0, by1, bh = mn(X), mx(X), mn(Y), mx(Y), mx(Hd)
    P3 = np.asarray(index.ppos, np.float64)
    act = np.asarray(index.pvalid) & (np.einsum("knp,k->np", np.asarray(index.pnrm, np.float64), d) > 0)
    qx, qy, h = (np.einsum("knp,k->np", P3, u) for u in (e1, e2, d))
    pm = lambda a, f, v: f(np.where(act, a, v), 1)
    px0, px1, py0, py1, ph = pm(qx, np.min, np.inf), pm(qx, np.max, -np.inf), pm(qy, np.min, np.inf), \
        pm(qy, np.max, -np.inf), pm(h, np.min, np.inf)
    # per-triangle light-space boxes and tops (for the count of a triangle-level cull)
    tx0, tx1, ty0, ty1, th = X.min(0), X.max(0), Y.min(0), Y.max(0), np.where(live, Hd.max(0), -np.inf)
    NS = bx0.size // accel.SB
    sbb = lambda a, f: f(a.reshape(NS, accel.SB), 1)
    sx0, sx1, sy0, sy1, sh = sbb(bx0, np.min), sbb(bx1, np.max), sbb(by0, np.min), sbb(by1, np.max), sbb(bh, np.max)
    per_packet, nsb = np.zeros(px0.size, np.int64), np.zeros(px0.size, np.int64)
    pairs = tris = 0
    for i in range(0, px0.size, 256):
        s = slice(i, i + 256)
        m = ((bx0[None] <= px1[s, None]) & (bx1[None] >= px0[s, None]) & (by0[None] <= py1[s, None])
             & (by1[None] >= py0[s, None]) & (bh[None] > ph[s, None]))
        pairs += int(m.sum())
        per_packet[s] = m.sum(1)
        nsb[s] = ((sx0[None] <= px1[s, None]) & (sx1[None] >= px0[s, None]) & (sy0[None] <= py1[s, None])
                  & (sy1[None] >= py0[s, None]) & (sh[None] > ph[s, None])).sum(1)
        pi, bi = np.nonzero(m)
        pi = pi + i
        mt = ((tx0[bi] <= px1[pi, None]) & (tx1[bi] >= px0[pi, None]) & (ty0[bi] <= py1[pi, None])
              & (ty1[bi] >= py0[pi, None]) & (th[bi] > ph[pi, None]))
        tris += int(mt.sum())
    nact = int(act.sum())
    P = act.shape[1]
    # the kernel's batches: packets in order of their superblock count, PACKET_BATCH a batch,
    # each batch running its block loop as long as its longest packet's (a lower bound)
    srt = per_packet[np.argsort(nsb, kind="stable")]
    B = accel.PACKET_BATCH
    padded = np.concatenate([srt, np.zeros((-srt.size) % B, np.int64)]).reshape(-1, B)
    batch_pairs = int(padded.max(1).sum() * B)
    by_pairs = np.sort(per_packet)
    by_pairs = np.concatenate([by_pairs, np.zeros((-by_pairs.size) % B, np.int64)]).reshape(-1, B)
    return {"pairs": pairs, "pairs_run_by_batches_at_least": batch_pairs,
            "pairs_run_if_sorted_by_pairs": int(by_pairs.max(1).sum() * B), "active_samples": nact, "packets_active": int(act.any(1).sum()),
            "tests_per_active_sample": pairs * P * accel.TB / max(nact, 1),
            "triangle_culled_tests_per_active_sample": tris * P / max(nact, 1)}


def switched_sun_term(flag: str | dict, value: bool = True, term=sun_term):
    """``sun_term`` (or ``term``: ``point_term``) traced with the accel switch ``flag`` set to
    ``value`` (``RESORT``, ``EARLY_EXIT``, ``WORKLIST``, ``WORKLIST_POINT``, ``POINT_CLOSED_CULL``,
    or a dict of switches; ``EARLY_EXIT`` also turns ``WORKLIST`` off, which ignores it), to be
    jitted on its own: traced once, at its first call, which happens inside the switch."""
    flags = dict(flag) if isinstance(flag, dict) else {flag: value}
    if flags.get("EARLY_EXIT"):
        flags["WORKLIST"] = False

    def f(surf, d, geom):
        old = {k: getattr(accel, k) for k in flags}
        for k, v in flags.items():
            setattr(accel, k, v)
        try:
            return term(surf, d, geom)
        finally:
            for k, v in old.items():
                setattr(accel, k, v)
    return f


def resorted(index, d):
    """``index`` with its packets re-formed toward ``d`` as the ``resort`` query does (for counting)."""
    import equinox as eqx

    from relightjax.lightspace import relayout

    new = jax.jit(relayout)(index.ppos, index.pnrm, index.pown, index.pvalid, index.inv, jnp.asarray(d))
    return eqx.tree_at(lambda i: (i.ppos, i.pnrm, i.pown, i.pvalid, i.inv), index, new)


def configure(name: str, d_frame, d_base) -> None:
    """Set the accel layout globals for variant ``name``: ``PT:L`` (screen tiles PT x PT bisected
    L times), ``morton`` (3D Morton order of the image samples by normal octant, static),
    ``light`` (light-space Morton toward the frame's own sun: what a per-frame re-sort would
    give, without the sort's cost), ``light0`` (toward the scene's original sun: an order cached
    for another direction, here the moved sun's 20 degrees off)."""
    name = name.split("+")[0]
    name, _, pt = name.partition("@")
    accel.PT, accel.SPLIT_LEVELS, accel.IMAGE_PACKETS, accel.LIGHT_DIR = int(pt or 16), 0, "tiles", None
    if name == "morton":
        accel.IMAGE_PACKETS = "morton"
    elif name == "light":
        accel.LIGHT_DIR = np.asarray(d_frame)
    elif name == "light0":
        accel.LIGHT_DIR = np.asarray(d_base)
    elif name.startswith("light~"):  # cached for a sun DEG degrees (great circle) from the frame's
        a = np.radians(float(name[6:]))
        dd = np.asarray(d_frame, np.float64)
        e1 = np.asarray(accel.orthonormal_basis(jnp.asarray(d_frame, jnp.float32))[0], np.float64)
        accel.LIGHT_DIR = np.cos(a) * dd + np.sin(a) * e1
    elif name == "resort":
        pass  # screen tiles re-formed in light space per frame, inside the timed call
    else:
        accel.PT, accel.SPLIT_LEVELS = (int(x) for x in name.split(":"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--synthetic", default="5x5", help="SPHERESxSUBDIVISION (default 5x5: 102k triangles)")
    ap.add_argument("--scale-mp", type=float, default=0.3)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--variants", default="16:0,morton,light,light0,16:2,8:0",
                    help="PT:LEVELS, morton, light, light0, comma-separated (first: reference); a suffix "
                         "+exit (accel.EARLY_EXIT), +wl / +batch (accel.WORKLIST on / off: the flat pair list, "
                         "the default for suns, or the batched packets; WORKLIST_POINT with --light point), "
                         "+cc / +nocc (accel.POINT_CLOSED_CULL on / off) switch the query (several: 16:0+batch+cc)")
    ap.add_argument("--light", choices=("sun", "point"), default="sun",
                    help="the moved sun (default) or bench.point_added's point light")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    ns, sub = (int(x) for x in args.synthetic.split("x"))
    scene = scaled_scene(synthetic_scene(ns, sub), args.scale_mp)
    geom = prepare_geometry(scene.mesh.vertices, scene.mesh.faces, scene.mesh.face_part)
    gb = rasterize(geom, scene.camera)
    d = bench_lightings(scene, scene.lighting)["sun_moved"].sun_direction[0]
    d0 = scene.lighting.sun_direction[0]
    point = args.light == "point"
    if point:  # the light of the frames' point_added case, in the internal frame
        d = point_light_internal(geom, point_added(scene.lighting, scene), -1)
    term, wl = (point_term, "WORKLIST_POINT") if point else (sun_term, "WORKLIST")
    suffix = {"wl": {wl: True}, "batch": {wl: False}, "exit": {"EARLY_EXIT": True},
              "cc": {"POINT_CLOSED_CULL": True}, "nocc": {"POINT_CLOSED_CULL": False}}

    def switches(L):
        flags = {"RESORT": True} if L.startswith("resort") else {}
        for x in L.split("+")[1:]:
            flags.update(suffix[x])
        return flags

    fns = {L: jax.jit(switched_sun_term(switches(L), term=term)) for L in args.variants.split(",")}
    surfs, ref, work = {}, None, {}
    levels = args.variants.split(",")
    old = accel.PT, accel.SPLIT_LEVELS, accel.IMAGE_PACKETS, accel.LIGHT_DIR
    try:
        for L in levels:
            configure(L, d, d0)
            surfs[L] = surface_from_gbuffer(gb, geom, index=True)
            got = np.asarray(fns[L](surfs[L], d, geom))
            ref = got if ref is None else ref
            if "+cc" in L:  # not brute force's bits at the terminator: counted, not asserted
                work[L] = {"samples_differing_from_first": int(np.sum(got != ref))}
                log(f"  {L}: {work[L]['samples_differing_from_first']} samples differ from {levels[0]}")
                continue
            assert np.array_equal(got, ref), f"variant {L} differs from {levels[0]}"
            work[L] = {} if point else pair_tests(resorted(surfs[L].index, d) if L.startswith("resort")
                                                  else surfs[L].index, d)
            log(f"  {L}: built, equal to {levels[0]}; {work[L]}")
    finally:
        accel.PT, accel.SPLIT_LEVELS, accel.IMAGE_PACKETS, accel.LIGHT_DIR = old
    times = {L: [] for L in levels}
    mins = {L: [] for L in levels}
    cpus = {L: [] for L in levels}  # process CPU time a call (both cores; steadier than wall time under load)
    for _ in range(args.rounds):
        for L in levels:
            c0 = time.process_time()
            t = time_calls(lambda f=fns[L], s=surfs[L]: f(s, d, geom), args.frames)
            cpus[L].append((time.process_time() - c0) * 1e3 / (args.frames + 1))  # + time_calls' warm-up call
            times[L].append(t["median_ms"])
            mins[L].append(t["min_ms"])
    out = {"machine": machine_info(), "scene": scene.path, "light": args.light, "triangles": int(geom.num_triangles),
           "pixels": int(scene.camera.width * scene.camera.height), "variants": {}}
    t0, m0 = np.median(times[levels[0]]), np.min(mins[levels[0]])
    for L in levels:
        P = surfs[L].index.pvalid.shape[1]
        out["variants"][L] = {"packet_samples": int(P), "shadow_ms": float(np.median(times[L])),
                              "over_first": float(np.median(times[L]) / t0),
                              "min_ms": float(np.min(mins[L])),
                              "min_over_first": float(np.min(mins[L]) / m0),
                              "medians_ms": [float(x) for x in times[L]],
                              "cpu_ms_per_call": [float(x) for x in cpus[L]], **work[L]}
        log(f"  {L} ({P} samples a packet): median {np.median(times[L]):.1f} ms "
            f"({np.median(times[L]) / t0:.2f}x {levels[0]}), min {np.min(mins[L]):.1f} ms "
            f"({np.min(mins[L]) / m0:.2f}x), CPU {np.median(cpus[L]):.1f} ms a call "
            f"({np.median(cpus[L]) / np.median(cpus[levels[0]]):.2f}x)"
            + (f"; {work[L]['tests_per_active_sample']:.0f} tests per active sample" if "tests_per_active_sample" in work[L] else ""))
    key = jnp.asarray(np.random.default_rng(0).integers(0, 2**30, surfs[levels[0]].size).astype(np.int32))
    srt = jax.jit(jnp.argsort)
    out["argsort_ms"] = time_calls(lambda: srt(key), args.frames)["median_ms"]
    log(f"  argsort of {key.size} int32 keys: {out['argsort_ms']:.1f} ms")
    out["machine_after"] = machine_info()
    if args.json:
        write_json(args.json, out)
    print(out)
    return 0

if __name__ == "__main__":
    sys.exit(main())
