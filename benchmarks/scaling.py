"""Per-frame sun-moved time against pixels and against triangles (issue 5), with a figure.

- pixels: the bundled demo scene (19 triangles, the unrolled shadow test) and the synthetic
  ground + 3 icospheres (962 triangles, the scan over 32-triangle blocks) at 0.1 .. 2 MP
  (``relightjax.bench.scaled_scene``);
- triangles: ground + icospheres (``relightjax.bench.synthetic_scene``) from 82 to 983k
  triangles at 0.3 MP (640x480); from ``relightjax.accel.MIN_TRIANGLES`` (256) on through the
  shadow index.

Each point: ``relightjax.bench.bench_scene`` (bake with 1 sun sample: the frames do not depend
on it), the median of ``frames`` sun-moved frames after a compile call, ``frames`` chosen so a
point takes about ``--budget-s`` of timed frames (at least 2). A configuration whose frame is
estimated above ``--max-frame-s`` (60 s) from the cost per triangle x pixel measured so far is
skipped and listed with its estimate. Also two cliffs: odd pixel counts (``odd_n``: the shadow
test alone as given and stored padded, and the whole frame of an odd-sized image beside the
even one) and a camera inside a closed room of ~100k triangles beside the same room seen from
outside (``room``). Writes ``docs/performance_scaling.png`` and ``.json``.

    python benchmarks/scaling.py [--quick] [--json docs/performance_scaling.json] [--figure docs/performance_scaling.png]
    python benchmarks/scaling.py --cliffs --json /tmp/cliffs.json   # the cliff rows alone
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

from relightjax.accel import MIN_TRIANGLES
from relightjax.bake import BakeOptions
from relightjax.bench import bench_scene, machine_info, scaled_scene, synthetic_scene, write_json
from relightjax.demo import demo_scene_path
from relightjax.scene import load_scene

HERE = os.path.dirname(os.path.abspath(__file__))
DOCS = os.path.join(os.path.dirname(HERE), "docs")

PIXEL_MP = (0.1, 0.3, 1.0, 2.0)
TRIANGLE_CONFIGS = ((1, 1), (1, 2), (3, 2), (3, 3), (2, 4), (6, 4), (5, 5), (5, 6), (3, 7))  # (spheres, subdivision)


def log(s):
    print(s, file=sys.stderr, flush=True)


class Estimator:
    """Predicts a frame's time, linearly in triangles x pixels, from the largest configuration
    measured so far (an upper bound: with the shadow index, above ``MIN_TRIANGLES``, time grows
    slower than the triangle count)."""

    def __init__(self):
        self.ns_per_tri_px = None

    def update(self, tris, px, ms):
        if tris > 96:  # the scan path; the unrolled one (<= 96) is cheaper per triangle
            self.ns_per_tri_px = ms * 1e6 / (tris * px)

    def frame_s(self, tris, px):
        return None if self.ns_per_tri_px is None else self.ns_per_tri_px * tris * px * 1e-9


def measure(scene, label, est: Estimator, args) -> dict:
    tris = scene.mesh.num_triangles
    px = scene.camera.width * scene.camera.height
    e = est.frame_s(tris, px)
    row = {"label": label, "triangles": int(tris), "pixels": int(px), "width": scene.camera.width,
           "height": scene.camera.height, "estimated_frame_s": e}
    if e is not None and e > args.max_frame_s:
        row["skipped"] = f"estimated {e:.0f} s per frame > {args.max_frame_s:.0f} s"
        log(f"  {label}: {tris} triangles, {px / 1e6:.2f} MP: skipped ({row['skipped']})")
        return row
    frames = args.frames if e is None else int(np.clip(args.budget_s / max(e, 1e-4), 2, args.frames))
    t0 = time.perf_counter()
    res = bench_scene(scene, frames=frames, options=BakeOptions(sun_samples=1), cases=("sun_moved", "intensity_only"))
    d = res["details"]
    row.update({"frames": frames, "bake_s": res["bake_s"], "valid_pixels": res["valid_pixels"],
                "frame_ms_sun_moved": res["frame_ms_sun_moved"], "frame_ms_sun_moved_min": d["sun_moved"]["min_ms"],
                "compile_s_sun_moved": d["sun_moved"]["compile_s"],
                "frame_ms_intensity_only": res["frame_ms_intensity_only"], "wall_s": time.perf_counter() - t0,
                "ns_per_triangle_pixel": res["frame_ms_sun_moved"] * 1e6 / (tris * px)})
    est.update(tris, px, res["frame_ms_sun_moved"])
    log(f"  {label}: {tris} triangles, {px / 1e6:.2f} MP: {res['frame_ms_sun_moved']:.2f} ms sun moved, "
        f"{res['frame_ms_intensity_only']:.2f} ms intensity only ({frames} frames, {row['wall_s']:.0f} s)")
    return row


def odd_n_check(frames: int) -> dict:
    """Odd pixel counts, demo scene at 1 MP (XLA:CPU runs a fused loop over an odd count several
    times slower).

    - the shadow test alone (``sun_term`` jitted) on the Relighter's samples sliced to N, N - 1,
      N - 2, N - 3 points (N even), as given (``shadow_ms``) and stored padded to a multiple of
      ``relight.PAD`` the way the Relighter stores them (``padded_shadow_ms``);
    - the whole sun-moved frame of the even-sized image (W x H) and of the same camera cropped
      by one row and one column (W - 1 x H - 1, both odd), measured alternately in one run.
    """
    import dataclasses

    import jax
    import jax.numpy as jnp

    from relightjax.bench import bench_lightings, time_calls, timed_prepare
    from relightjax.irradiance import Surface, sun_term
    from relightjax.relight import PAD

    scene = scaled_scene(load_scene(demo_scene_path()), 1.0)
    res = bench_scene(scene, frames=1, options=BakeOptions(sun_samples=1), cases=())
    r = res["_prepared"].relighter
    d = res["_lightings"]["sun_moved"].sun_direction[0]
    sj = jax.jit(sun_term)
    s = r.surf
    N = s.size
    rows = []
    for n in (N, N - 1, N - 2, N - 3):
        sub = Surface(jnp.array(s.position[:, :n]), jnp.array(s.normal[:, :n]), jnp.array(s.tri[:n]),
                      jnp.array(s.valid[:n]))
        padded = sub.padded((-n) % PAD)
        t = time_calls(lambda: sj(sub, d, r.geom), frames)
        tp = time_calls(lambda: sj(padded, d, r.geom), frames)
        rows.append({"points": int(n), "odd": bool(n % 2), "shadow_ms": t["median_ms"], "min_ms": t["min_ms"],
                     "padded_shadow_ms": tp["median_ms"], "padded_min_ms": tp["min_ms"]})
        log(f"  shadow test alone, {n} points ({'odd' if n % 2 else 'even'}): {t['median_ms']:.2f} ms as given, "
            f"{tp['median_ms']:.2f} ms stored padded")
    cam = scene.camera
    W, H = cam.width, cam.height
    odd = dataclasses.replace(scene, camera=dataclasses.replace(cam, width=W - 1, height=H - 1),
                              photo=scene.photo[:H - 1, :W - 1], photo_invalid=scene.photo_invalid[:H - 1, :W - 1])
    base = scene.lighting
    lit = bench_lightings(scene, base)["sun_moved"]
    prep_odd, _ = timed_prepare(odd, base, BakeOptions(sun_samples=1))
    ro = prep_odd.relighter
    even_ms, odd_ms = [], []
    for _ in range(3):  # alternate, so load changes hit both
        even_ms.append(time_calls(lambda: r(lit), frames)["median_ms"])
        odd_ms.append(time_calls(lambda: ro(lit), frames)["median_ms"])
    frame = {"even": f"{W}x{H}", "odd": f"{W - 1}x{H - 1}", "even_frame_ms": float(np.median(even_ms)),
             "odd_frame_ms": float(np.median(odd_ms))}
    frame["odd_over_even"] = frame["odd_frame_ms"] / frame["even_frame_ms"]
    log(f"  sun-moved frame {frame['even']}: {frame['even_frame_ms']:.2f} ms, {frame['odd']}: "
        f"{frame['odd_frame_ms']:.2f} ms (odd / even {frame['odd_over_even']:.2f})")
    return {"rows": rows, "triangles": int(r.geom.num_triangles), "frame": frame}


def room_scene(n: int, inside: bool, width: int = 640, height: int = 480):
    """A closed 10 m room (each of its 6 walls an ``n x n`` grid of quads, ``12 n^2`` triangles,
    wound outward) with three boxes on its floor; the camera inside it (looking at a corner) or
    outside it (the same room seen from 14 m). A sun at 50 degrees elevation; a grey photo."""
    from relightjax.camera import Camera
    from relightjax.mesh import Mesh
    from relightjax.lights import Lighting
    from relightjax.scene import Scene

    h = 5.0
    g = np.linspace(-h, h, n + 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i, j = i.ravel(), j.ravel()
    V, F = [], []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        for side in (-h, h):
            c = np.zeros((i.size, 4, 3))
            c[..., axis] = side
            c[..., u] = np.stack([g[i], g[i + 1], g[i + 1], g[i]], 1)
            c[..., v] = np.stack([g[j], g[j], g[j + 1], g[j + 1]], 1)
            # outward winding: (u, v, axis) right-handed gives +axis normals
            sign = (1.0 if side > 0 else -1.0) * (1.0 if (u, v) in ((0, 1), (1, 2), (2, 0)) else -1.0)
            quad_f = np.array([[0, 1, 2], [0, 2, 3]]) if sign > 0 else np.array([[0, 2, 1], [0, 3, 2]])
            base = sum(len(x) for x in V)
            V.append(c.reshape(-1, 3))
            F.append((quad_f[None] + 4 * np.arange(i.size)[:, None, None]).reshape(-1, 3) + base)
    import trimesh

    for cx, cy in ((2.0, 1.0), (-2.5, -1.5), (1.0, -3.0)):
        b = trimesh.creation.box(bounds=[[cx - 0.5, cy - 0.5, -h], [cx + 0.5, cy + 0.5, -h + 1.5]])
        base = sum(len(x) for x in V)
        V.append(np.asarray(b.vertices))
        F.append(np.asarray(b.faces) + base)
    walls = 12 * n * n
    Fa = np.concatenate(F)
    part = np.where(np.arange(len(Fa)) < walls, 0, 1).astype(np.int32)
    mesh = Mesh(np.concatenate(V), Fa, part, ("room", "boxes"))
    eye, target = (np.array([0.3, -0.2, -2.5]), np.array([5.0, 5.0, -4.0])) if inside else \
        (np.array([6.0, -12.0, 5.0]), np.array([0.0, 0.0, 0.0]))
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    f = (width / 2) / math.tan(math.radians(90 if inside else 50) / 2)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    cam = Camera(K=K, R=R, t=-R @ eye, width=width, height=height)
    el, az = math.radians(50), math.radians(-60)
    sun_d = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
    lighting = Lighting.create(ambient=(0.5, 0.6, 0.8), suns=[(sun_d, (3.0, 2.9, 2.7), 0.53)])
    return Scene(path=f"<synthetic: closed room, {len(Fa)} triangles, camera {'inside' if inside else 'outside'}>",
                 mesh=mesh, camera=cam, photo=np.full((height, width, 3), 0.4, np.float32),
                 photo_invalid=np.zeros((height, width), bool), lighting=lighting)


def room_check(frames: int, n: int = 91, mp: float = 1.0) -> dict:
    """A closed room of ``12 n^2 + 36`` triangles (n = 91: 99k) at ``mp`` MP, camera inside and
    outside: the G-buffer (rasterise, min of 3 after a compile) and the sun-moved frame,
    measured in one run; also the tile pairs the rasteriser bins."""
    import jax

    from relightjax.geometry import prepare_geometry
    from relightjax.raster import rasterize, tile_pair_count

    out = {}
    for inside in (False, True):
        scene = scaled_scene(room_scene(n, inside), mp)
        geom = prepare_geometry(scene.mesh.vertices, scene.mesh.faces, scene.mesh.face_part)
        jax.block_until_ready(rasterize(geom, scene.camera).tri_id)
        ts = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(rasterize(geom, scene.camera).tri_id)
            ts.append(time.perf_counter() - t0)
        pairs = int(np.asarray(tile_pair_count(geom, scene.camera)).sum())
        # before near-plane clipping, a triangle with a corner behind the camera plane was binned
        # to every tile: counted here (rasterising that way would take pixels x triangles)
        cam = scene.camera
        z = (scene.mesh.vertices[scene.mesh.faces] - cam.center) @ np.asarray(cam.R)[2]
        ntiles = -(-cam.width // 16) * -(-cam.height // 16)
        behind = int(np.sum(np.any(z <= 0, 1)))
        res = bench_scene(scene, frames=frames, options=BakeOptions(sun_samples=1), cases=("sun_moved",))
        key = "inside" if inside else "outside"
        out[key] = {"triangles": int(scene.mesh.num_triangles), "pixels": res["pixels"],
                    "rasterize_s": float(min(ts)), "tile_pairs": pairs, "triangles_behind_camera_plane": behind,
                    "tile_pairs_before_clipping_at_least": behind * ntiles,
                    "frame_ms_sun_moved": res["frame_ms_sun_moved"], "bake_s": res["bake_s"]}
        log(f"  room, camera {key}: {out[key]['triangles']} triangles, rasterise {min(ts):.2f} s "
            f"({pairs} tile pairs), sun-moved frame {res['frame_ms_sun_moved']:.1f} ms")
    out["inside_over_outside_frame"] = out["inside"]["frame_ms_sun_moved"] / out["outside"]["frame_ms_sun_moved"]
    out["inside_over_outside_rasterize"] = out["inside"]["rasterize_s"] / out["outside"]["rasterize_s"]
    return out


def slope(rows, key):
    """Least-squares slope of log(time) against log(key) over the measured rows."""
    r = [x for x in rows if "frame_ms_sun_moved" in x]
    if len(r) < 2:
        return None
    x = np.log([q[key] for q in r])
    y = np.log([q["frame_ms_sun_moved"] for q in r])
    return float(np.polyfit(x, y, 1)[0])


def figure(out: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(11, 4.2))
    ax = axs[0]
    for name, rows in out["pixels"].items():
        r = [q for q in rows if "frame_ms_sun_moved" in q]
        mp = np.array([q["pixels"] for q in r]) / 1e6
        ms = np.array([q["frame_ms_sun_moved"] for q in r])
        ax.loglog(mp, ms, "o-", label=f"{name} ({r[0]['triangles']} tris), slope {out['slopes']['pixels'][name]:.2f}")
        ax.loglog(mp, ms[0] * mp / mp[0], ":", color="grey")
    ax.axhline(10, color="r", lw=0.8, ls="--", label="target: 10 ms at 1 MP (< 100 tris)")
    ax.set_xlabel("megapixels")
    ax.set_ylabel("sun-moved frame (ms, median)")
    ax.set_title("per-frame time vs pixels (dotted: linear)")
    ax.legend(fontsize=8)
    ax = axs[1]
    r = [q for q in out["triangles"] if "frame_ms_sun_moved" in q]
    T = np.array([q["triangles"] for q in r])
    ms = np.array([q["frame_ms_sun_moved"] for q in r])
    ax.loglog(T, ms, "o-", label=f"ground + icospheres, 0.3 MP, slope {out['slopes']['triangles']:.2f}")
    ax.loglog(T, ms[-1] * T / T[-1], ":", color="grey", label="linear")
    sk = [q for q in out["triangles"] if "skipped" in q and q.get("estimated_frame_s")]
    if sk:
        ax.loglog([q["triangles"] for q in sk], [q["estimated_frame_s"] * 1e3 for q in sk], "x", color="grey",
                  label="skipped (estimate > 60 s)")
    ax.set_xlabel("triangles")
    ax.set_ylabel("sun-moved frame (ms, median)")
    ax.axvline(MIN_TRIANGLES, color="k", lw=0.6, ls=":")
    ax.set_title(f"per-frame time vs triangles (shadow index from {MIN_TRIANGLES} triangles)")
    ax.legend(fontsize=8)
    m = out["machine"]
    fig.suptitle(f"relightjax per-frame relighting, {m['device']}, jax {m['jax_version']}, load {m['load_avg']}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20, help="most timed frames per point (default 20)")
    ap.add_argument("--budget-s", type=float, default=20.0, help="timed seconds per point, about (default 20)")
    ap.add_argument("--max-frame-s", type=float, default=60.0, help="skip points estimated above this per frame")
    ap.add_argument("--quick", action="store_true", help="a smaller sweep (0.1/0.3 MP, up to ~10k triangles)")
    ap.add_argument("--cliffs", action="store_true",
                    help="only the cliff rows (odd pixel counts, a camera inside a closed room); JSON only")
    ap.add_argument("--room-n", type=int, default=91, help="room walls are n x n quads (default 91: 99k triangles)")
    ap.add_argument("--room-mp", type=float, default=1.0, help="room image size in MP (default 1)")
    ap.add_argument("--json", default=os.path.join(DOCS, "performance_scaling.json"))
    ap.add_argument("--figure", default=os.path.join(DOCS, "performance_scaling.png"))
    args = ap.parse_args(argv)
    mps = PIXEL_MP[:2] if args.quick else PIXEL_MP
    configs = TRIANGLE_CONFIGS[:5] if args.quick else TRIANGLE_CONFIGS
    out = {"machine": machine_info(), "command": " ".join(["python"] + sys.argv), "pixels": {}, "triangles": []}
    t0 = time.perf_counter()
    if args.cliffs:
        log("odd pixel counts, demo scene at 1 MP:")
        out["odd_n"] = odd_n_check(args.frames)
        log("closed room, camera inside and outside:")
        out["room"] = room_check(args.frames, args.room_n, args.room_mp)
        out["machine_after"] = machine_info()
        out["wall_s"] = time.perf_counter() - t0
        write_json(args.json, out)
        return 0
    demo = load_scene(demo_scene_path())
    synth = synthetic_scene(3, 2)
    for name, base in (("demo scene", demo), ("ground + 3 icospheres", synth)):
        log(f"pixels, {name}:")
        est = Estimator()
        out["pixels"][name] = [measure(scaled_scene(base, mp), f"{mp} MP", est, args) for mp in mps]
    log("triangles, 0.3 MP:")
    est = Estimator()
    for ns, sub in configs:
        out["triangles"].append(measure(synthetic_scene(ns, sub), f"{ns} spheres x subdivision {sub}", est, args))
    log("odd pixel counts, demo scene at 1 MP:")
    out["odd_n"] = odd_n_check(args.frames)
    log("closed room, camera inside and outside:")
    out["room"] = room_check(args.frames, args.room_n, args.room_mp)
    out["slopes"] = {"pixels": {k: slope(v, "pixels") for k, v in out["pixels"].items()},
                     "triangles": slope([q for q in out["triangles"] if q["triangles"] > 96], "triangles")}
    out["machine_after"] = machine_info()
    out["wall_s"] = time.perf_counter() - t0
    write_json(args.json, out)
    figure(out, args.figure)
    log(f"slopes (log time / log size): {out['slopes']}; wrote {args.json}, {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
