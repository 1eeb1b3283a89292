"""Packet shapes of the shadow index, measured in one run on one scene (issue 13's first step).

For a scene (default: ground + 5 icospheres, 102k triangles, ``relightjax.bench.synthetic_scene``)
at ``--scale-mp`` MP: the G-buffer samples indexed with screen tiles of ``PT x PT`` pixels
(``relightjax.accel.PT``) bisected ``L`` times along their largest 3D extent
(``relightjax.accel.SPLIT_LEVELS``: 2^L packets of PT^2 / 2^L samples per tile, so a tile across a
depth discontinuity becomes a near and a far packet), for each ``PT:L`` of ``--variants``, and
the sun-moved shadow test (``irradiance.sun_term``, jitted) timed for each (median and min of
``--frames`` calls), alternating the variants ``--rounds`` times so load changes hit all of them; every variant's result is checked
equal (bit for bit) to the first's (16:0, today's default before this benchmark: the tests check
the index against brute force). 8:0 (8x8 tiles, 64 samples) is the control for 16:2 (64-sample
packets cut by geometry instead of by screen position). Also the per-frame light-space sort the issue proposes as the alternative:
``jnp.argsort`` of one int32 key per sample, timed alone.

    python benchmarks/packets.py [--synthetic 5x5] [--scale-mp 0.3] [--variants 16:0,16:2,8:0] [--json out.json]
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

import relightjax.accel as accel
from relightjax.bake import surface_from_gbuffer
from relightjax.bench import bench_lightings, machine_info, scaled_scene, synthetic_scene, time_calls, write_json
from relightjax.geometry import prepare_geometry
from relightjax.irradiance import sun_term
from relightjax.raster import rasterize


def log(s):
    print(s, file=sys.stderr, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--synthetic", default="5x5", help="SPHERESxSUBDIVISION (default 5x5: 102k triangles)")
    ap.add_argument("--scale-mp", type=float, default=0.3)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--variants", default="16:0,16:1,16:2,8:0,16:3,8:1", help="PT:LEVELS,... (first: reference)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    ns, sub = (int(x) for x in args.synthetic.split("x"))
    scene = scaled_scene(synthetic_scene(ns, sub), args.scale_mp)
    geom = prepare_geometry(scene.mesh.vertices, scene.mesh.faces, scene.mesh.face_part)
    gb = rasterize(geom, scene.camera)
    d = bench_lightings(scene, scene.lighting)["sun_moved"].sun_direction[0]
    sj = jax.jit(sun_term)
    surfs, ref = {}, None
    levels = [tuple(int(x) for x in v.split(":")) for v in args.variants.split(",")]
    old = accel.PT, accel.SPLIT_LEVELS
    try:
        for L in levels:
            accel.PT, accel.SPLIT_LEVELS = L
            surfs[L] = surface_from_gbuffer(gb, geom, index=True)
            got = np.asarray(sj(surfs[L], d, geom))
            ref = got if ref is None else ref
            assert np.array_equal(got, ref), f"variant {L} differs from {levels[0]}"
            log(f"  {L}: built, equal to {levels[0]}")
    finally:
        accel.PT, accel.SPLIT_LEVELS = old
    times = {L: [] for L in levels}
    mins = {L: [] for L in levels}
    for _ in range(args.rounds):
        for L in levels:
            t = time_calls(lambda: sj(surfs[L], d, geom), args.frames)
            times[L].append(t["median_ms"])
            mins[L].append(t["min_ms"])
    out = {"machine": machine_info(), "scene": scene.path, "triangles": int(geom.num_triangles),
           "pixels": int(scene.camera.width * scene.camera.height), "variants": {}}
    t0, m0 = np.median(times[levels[0]]), np.min(mins[levels[0]])
    for L in levels:
        P = surfs[L].index.pvalid.shape[1]
        out["variants"][f"{L[0]}:{L[1]}"] = {"tile": L[0], "split_levels": L[1], "packet_samples": int(P),
                                             "shadow_ms": float(np.median(times[L])),
                                             "over_first": float(np.median(times[L]) / t0),
                                             "min_ms": float(np.min(mins[L])),
                                             "min_over_first": float(np.min(mins[L]) / m0)}
        log(f"  tiles {L[0]}x{L[0]}, {L[1]} bisections ({P} samples a packet): median {np.median(times[L]):.1f} ms "
            f"({np.median(times[L]) / t0:.2f}x {levels[0]}), min {np.min(mins[L]):.1f} ms "
            f"({np.min(mins[L]) / m0:.2f}x)")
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
