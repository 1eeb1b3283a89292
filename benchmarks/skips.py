"""What each skip saves (issue 5: "skip what a scene does not need, each measured").

Every row is the same computation with one skip on and off, timed in this run (median of
``--frames`` calls after a compile call, ``block_until_ready``):

On a large mesh (ground + 5 icospheres, 102k triangles, ``--mp`` megapixels), the sun's shadow
test through the shadow index (:mod:`relightjax.accel`) with all culls, then with each cull
off: samples facing away from the sun tested anyway; no height cull (a block need not reach
above the packet); no closed-part cull (closed spheres keep their back faces); and on a
6.4k-triangle version of the scene the index against the brute-force pass.

On the bundled scene at 1 MP, whole frames: the original lighting (every light matches a baked
one: no shadow rays), an intensity/colour-only change (re-weighting cached terms), the sun
nudged by 1e-3 degrees (the cache misses: a full shadow pass), ambient only (no rays), and the
glossy pass with no glossy part (skipped) and with one glossy part.

    python benchmarks/skips.py [--frames 10] [--mp 0.5] [--json outputs/perf/skips.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from relightjax.accel import build_index, occluded_directional_indexed
from relightjax.bake import BakeOptions, surface_from_gbuffer
from relightjax.bench import machine_info, scaled_scene, synthetic_scene, time_calls, timed_prepare
from relightjax.demo import demo_scene_path
from relightjax.irradiance import sun_term
from relightjax.lights import Lighting
from relightjax.pipeline import geometry_of
from relightjax.raster import rasterize
from relightjax.scene import load_scene


def log(s):
    print(s, file=sys.stderr, flush=True)


def mesh_rows(mp: float, frames: int) -> list:
    rows = []
    sc = scaled_scene(synthetic_scene(5, 5), mp)
    geom = geometry_of(sc)
    gb = rasterize(geom, sc.camera)
    surf = surface_from_gbuffer(gb)
    d = jnp.asarray(sc.lighting.sun_direction[0])
    idx = build_index(surf, geom, gb.shape)
    base = None
    variants = [("all culls", {}), ("samples facing away tested too", {"skip_away": False}),
                ("no height cull", {"height_cull": False}), ("no closed-part cull", {"closed_cull": False})]
    ref = None
    for name, kw in variants:
        f = jax.jit(lambda i, d, kw=kw: occluded_directional_indexed(i, d, **kw))
        t = time_calls(lambda: f(idx, d), frames)
        occ = np.asarray(f(idx, d))
        facing = np.asarray(surf.valid) & (np.asarray(d) @ np.asarray(surf.normal) > 0)
        ref = occ if ref is None else ref
        same = bool(np.array_equal(occ[facing], ref[facing]))
        base = t["median_ms"] if base is None else base
        rows.append({"scene": "102k triangles", "case": f"sun shadow test, index, {name}", **t,
                     "slowdown_vs_all_culls": t["median_ms"] / base, "same_result_on_facing_samples": same})
        log(f"{name}: {t['median_ms']:.1f} ms")
    sc = scaled_scene(synthetic_scene(5, 3), mp)
    geom = geometry_of(sc)
    gb = rasterize(geom, sc.camera)
    surf = surface_from_gbuffer(gb)
    isurf = surf.with_index(geom, gb.shape, force=True)
    s = jax.jit(sun_term)
    ti = time_calls(lambda: s(isurf, d, geom), frames)
    tb = time_calls(lambda: s(surf, d, geom), max(2, frames // 4))
    same = bool(np.array_equal(np.asarray(s(isurf, d, geom)), np.asarray(s(surf, d, geom))))
    rows.append({"scene": f"{geom.num_triangles} triangles", "case": "sun term, shadow index", **ti,
                 "same_as_brute_force": same})
    rows.append({"scene": f"{geom.num_triangles} triangles", "case": "sun term, brute force (no index)", **tb,
                 "slowdown_vs_index": tb["median_ms"] / ti["median_ms"]})
    log(f"index {ti['median_ms']:.1f} ms, brute {tb['median_ms']:.1f} ms")
    return rows


def rotate_sun(lo: Lighting, deg: float) -> Lighting:
    d = np.asarray(lo.sun_direction, np.float64)
    a = math.radians(deg)
    R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])
    return Lighting(ambient=lo.ambient, sun_direction=jnp.asarray((d @ R.T).astype(np.float32)),
                    sun_irradiance=lo.sun_irradiance, sun_angular_diameter_deg=lo.sun_angular_diameter_deg,
                    point_position=lo.point_position, point_intensity=lo.point_intensity)


def frame_rows(frames: int) -> list:
    from relightjax.specular import SpecularParams, glossy_relight

    sc = scaled_scene(load_scene(demo_scene_path()), 1.0)
    lo = sc.lighting
    prep, _ = timed_prepare(sc, lo, BakeOptions(sun_samples=4))
    r = prep.relighter
    z = jnp.zeros((0, 3), jnp.float32)
    cases = {
        "original lighting (every light cached)": lo,
        "intensity/colour only (re-weight cached terms)": Lighting(
            ambient=lo.ambient * 0.8, sun_direction=lo.sun_direction, sun_irradiance=lo.sun_irradiance * 1.2,
            sun_angular_diameter_deg=lo.sun_angular_diameter_deg, point_position=lo.point_position,
            point_intensity=lo.point_intensity),
        "sun nudged 1e-3 deg (cache miss: shadow rays)": rotate_sun(lo, 1e-3),
        "ambient only (no rays)": Lighting(ambient=lo.ambient, sun_direction=z, sun_irradiance=z,
                                           sun_angular_diameter_deg=jnp.zeros((0,), jnp.float32),
                                           point_position=z, point_intensity=z),
    }
    rows = []
    for name, L in cases.items():
        t = time_calls(lambda: r(L), frames)
        rows.append({"scene": "demo, 1 MP", "case": f"frame: {name}", **t})
        log(f"{name}: {t['median_ms']:.2f} ms")
    parts = list(sc.mesh.part_names)
    moved = rotate_sun(lo, 20.0)
    none = SpecularParams.create(parts, {})
    glossy = SpecularParams.create(parts, {parts[-1]: {"color": [0.5, 0.5, 0.5], "shininess": 50.0}})
    for name, sp in (("no glossy part (pass skipped)", none), (f"part {parts[-1]!r} glossy", glossy)):
        t = time_calls(lambda: glossy_relight(r, prep, moved, sp)[0], frames)
        rows.append({"scene": "demo, 1 MP", "case": f"sun-moved frame + specular pass, {name}", **t})
        log(f"specular {name}: {t['median_ms']:.2f} ms")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--mp", type=float, default=0.5, help="megapixels of the mesh rows (default 0.5)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = mesh_rows(args.mp, args.frames) + frame_rows(args.frames)
    out = {"rows": rows, "machine": machine_info(), "command": " ".join(["python"] + sys.argv)}
    print("| scene | case | median ms | min ms |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['case']} | {r['median_ms']:.2f} | {r['min_ms']:.2f} |")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
