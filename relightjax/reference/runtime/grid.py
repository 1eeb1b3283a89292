"""The run-time-against-error experiment's grid: the points (one knob at a time away from a
baseline), each baked, timed and compared with the ground truth of the accuracy bundles."""

from __future__ import annotations

import json
import math
import os
import time

import jax
import numpy as np

from .. import scenes as families
from ..accuracy import bundle_files, ensure_bundle, fingerprint
from ..common import box_down, read_linear, srgb
from .frames import ratio_upsampled_frame, scaled_scene, soft_frame, time_frames, upsample


def find_bundle(name: str, s: dict, cfg: dict, log=print) -> dict:
    """A complete bundle with this scene's fingerprint: first one of ``reuse_dirs`` (used in
    place, never modified), else ``out_dir/bundles`` (rendered there when missing or stale)."""

    rs = dict(cfg["render"], family=s["family"], options=s["options"])
    W, H = rs["resolution"]
    desc = families.build(s["family"], int(W), int(H), **s["options"])
    fp = fingerprint(desc, rs)
    for d in cfg["reuse_dirs"] or []:
        b = os.path.join(d, name)
        try:
            with open(os.path.join(b, "reference.json")) as f:
                ref = json.load(f)
        except (OSError, ValueError):
            continue
        if (ref.get("accuracy", {}).get("fingerprint") == fp
                and all(os.path.isfile(os.path.join(b, p)) for p in bundle_files(desc, rs))):
            if log:
                log(f"[{name}] ground truth: reusing {b}")
            return {"dir": b, "reused": True, "render_s": 0.0, "variant": ref.get("variant")}
    out = ensure_bundle(name, rs, os.path.join(cfg["out_dir"], "bundles"), log=log)
    return {"dir": out["dir"], "reused": out["reused"], "render_s": out["seconds"],
            "variant": out["reference"].get("variant")}


def errors(img, gt, valid) -> dict:
    """sRGB MSE / RMSE / PSNR (as :func:`relightjax.metrics.psnr_srgb`) and linear RMSE, over ``valid``."""
    from ...metrics import psnr_srgb, rel_l1

    m = np.asarray(valid, bool)
    img = np.nan_to_num(np.asarray(img, np.float32))
    mse = float(np.mean((srgb(img)[m] - srgb(gt)[m]) ** 2))
    lin = float(np.sqrt(np.mean((img[m].astype(np.float64) - np.asarray(gt, np.float64)[m]) ** 2)))
    return {"mse": mse, "rmse": math.sqrt(mse), "psnr": psnr_srgb(img, gt, m), "rmse_linear": lin,
            "rel_l1": rel_l1(img, gt, m)}


def point_specs(s: dict) -> list:
    """``[(family, knob, config)]``: the baseline, then one knob at a time."""
    b, g = s["base"], s["grid"]
    base = {"method": "pixel", "scale": 1.0, "sun_samples": int(b["sun_samples"]), "sky_samples": int(b["sky_samples"]),
            "frame_sun_samples": 1, "levels": None, "patches": 0}
    specs = [("baseline", None, base)]
    specs += [("bake_sun_samples", int(n), dict(base, sun_samples=int(n))) for n in g["bake_sun_samples"] or []]
    specs += [("per_vertex", list(map(int, lv)), dict(base, method="vertex", levels=list(map(int, lv)),
                                                       sun_samples=int(g["vertex_sun_samples"] or b["sun_samples"])))
              for lv in g["per_vertex"] or []]
    specs += [("resolution", float(f), dict(base, scale=float(f))) for f in g["resolution"] or []]
    specs += [("ratio_upsampled", float(f), dict(base, method="ratio_up", scale=float(f)))
              for f in g["ratio_upsampled"] or [] if float(f) != 1.0]
    specs += [("frame_soft_sun", int(n), dict(base, frame_sun_samples=int(n))) for n in g["frame_soft_sun"] or []]
    specs += [("bake_sky_samples", int(n), dict(base, sky_samples=int(n))) for n in g["bake_sky_samples"] or []]
    specs += [("interreflection_patches", int(n), dict(base, patches=int(n)))
              for n in g.get("interreflection_patches") or []]
    return specs


def point_key(c: dict) -> str:
    if c["method"] == "vertex":
        return f"vertex L{c['levels'][0]}-{c['levels'][1]} S{c['sun_samples']}"
    return (f"{'ratio-up' if c['method'] == 'ratio_up' else 'pixel'} x{c['scale']:g} S{c['sun_samples']} sky{c['sky_samples']} "
            + ("hard" if c["frame_sun_samples"] <= 1 else f"soft{c['frame_sun_samples']}")
            + (f" ir{c['patches']}" if c.get("patches") else ""))


def _label(family, knob, c) -> str:
    if family == "baseline":
        return "baseline"
    if family == "per_vertex":
        return f"per vertex, levels {knob[0]}-{knob[1]}"
    return {"bake_sun_samples": f"bake {knob} sun samples", "resolution": f"image at x{knob:g}",
            "ratio_upsampled": f"ratio at x{knob:g}, upsampled",
            "frame_soft_sun": f"soft sun in the frame, {knob} samples",
            "bake_sky_samples": f"bake {knob} sky samples",
            "interreflection_patches": f"interreflection, {knob} patches"}[family]


def _applicable(family, knob, desc_suns: int) -> bool:
    return not (family in ("bake_sun_samples", "frame_soft_sun") and desc_suns == 0)


def evaluate_scene(name: str, bundle_dir: str, s: dict, cfg: dict, log=print) -> list:
    """Every point of the scene's grid: bake, frames, errors. Returns the point records."""
    from ...bake import BakeOptions
    from ...pipeline import geometry_of, prepare
    from ...raster import rasterize
    from ...scene import load_lighting, load_scene
    from ...transport import TransportOptions
    from ...vertex import build_vertex_relighter

    d = bundle_dir
    scene = load_scene(os.path.join(d, "scene.yaml"))
    with open(os.path.join(d, "reference.json")) as f:
        targets = list(json.load(f)["targets"])
    lightings = {t: load_lighting(os.path.join(d, "targets", f"{t}.yaml")) for t in targets}
    gts = {t: read_linear(os.path.join(d, "gt", f"{t}.exr")) for t in targets}
    n_suns = scene.lighting.num_suns
    frames = s["frames"]
    repeat_max = s["bake_repeat_max_s"]
    noise_path = os.path.join(d, "aux", f"photo_seed{cfg['render']['noise_seed']}.exr")
    noise = read_linear(noise_path) if os.path.isfile(noise_path) else None
    warmed = set()
    preps, frame_cache, points, by_key = {}, {}, [], {}
    full_valid, noise_floor = None, {}

    def timed_twice(fn):
        """(result, warm_s, cold_s, warm_measured): rerun when the cold run was quick."""
        t0 = time.perf_counter()
        out = fn()
        cold = time.perf_counter() - t0
        if cold > repeat_max:
            return out, cold, cold, False
        del out
        t0 = time.perf_counter()
        out = fn()
        return out, time.perf_counter() - t0, cold, True

    def get_prep(k, S, sky, patches=0):
        key = (k, S, sky, patches)
        if key not in preps:
            sc = scaled_scene(scene, k)
            if k not in warmed:
                # compile the G-buffer, the 1-sample bake and the Relighter build at this size
                # first (untimed), so the timed bakes pay only what their own options compile
                warmed.add(k)
                jax.block_until_ready(prepare(sc, options=BakeOptions(sun_samples=1, sky_samples=0), interreflection="off").relighter.albedo)

            def run():
                # patches > 0: interreflection on with that many patches (its precompute is
                # part of the bake time); otherwise the paper's direct model
                ir = {"interreflection": "on", "transport_options": TransportOptions(patches=patches)} if patches else \
                    {"interreflection": "off"}
                p = prepare(sc, options=BakeOptions(sun_samples=S, sky_samples=sky, seed=int(s["base"]["seed"])), **ir)
                jax.block_until_ready((p.relighter.albedo, p.relighter.sun_terms_o, p.relighter.sky))
                return p

            p, warm, cold, measured = timed_twice(run)
            preps[key] = (sc, p, {"bake_s": warm, "bake_cold_s": cold, "bake_warm_measured": measured})
        return preps[key]

    skipped = []
    for family, knob, c in point_specs(s):
        if full_valid is None:  # the baseline comes first: its G-buffer's geometry pixels
            full_valid = np.asarray(get_prep(1, c["sun_samples"], c["sky_samples"])[1].gbuffer.valid)
        if not _applicable(family, knob, n_suns):
            if family not in skipped:
                skipped.append(family)
            continue
        key = point_key(c)
        if key in by_key:
            by_key[key]["families"].append(family)
            by_key[key]["knobs"][family] = knob
            continue
        t_point = time.perf_counter()
        load = os.getloadavg()
        k = round(1.0 / c["scale"])
        if abs(k * c["scale"] - 1.0) > 1e-6:
            raise ValueError(f"resolution scale {c['scale']} is not 1/k for an integer k")
        if c["method"] == "ratio_up":
            sc, prep, bt = get_prep(k, c["sun_samples"], c["sky_samples"])
            photo_full = jax.numpy.asarray(scene.photo)
            frame = lambda lt, r=prep.relighter, ph=photo_full: ratio_upsampled_frame(r, lt, ph)
            valid, width, height, verts = full_valid, scene.camera.width, scene.camera.height, None
            n_samples = sc.camera.width * sc.camera.height
            fkey = ("ratio_up", k)
        elif c["method"] == "pixel":
            sc, prep, bt = get_prep(k, c["sun_samples"], c["sky_samples"], c["patches"])
            r, valid = prep.relighter, np.asarray(prep.gbuffer.valid)
            if c["frame_sun_samples"] <= 1:
                frame = lambda lt, r=r: r(lt)
            else:
                frame = lambda lt, r=r, n=c["frame_sun_samples"]: soft_frame(r, lt, n, int(s["base"]["seed"]))
            width, height, verts = sc.camera.width, sc.camera.height, None
            n_samples = width * height
            fkey = ("pixel", k, c["frame_sun_samples"], c["patches"])
        else:
            _, prep, _ = get_prep(1, int(s["base"]["sun_samples"]), int(s["base"]["sky_samples"]))
            lo, hi = c["levels"]
            opts = BakeOptions(sun_samples=c["sun_samples"], sky_samples=c["sky_samples"], seed=int(s["base"]["seed"]))

            def run(opts=opts, lo=lo, hi=hi):
                geom = geometry_of(scene)
                gb = rasterize(geom, scene.camera)
                vr = build_vertex_relighter(scene.photo, gb, geom, scene.camera, scene.lighting, opts, min_level=lo,
                                            max_level=hi, tol=float(s["grid"]["vertex_tol"]))
                jax.block_until_ready((vr.inner.albedo, vr.vertex, vr.weight))
                return vr, gb

            (vr, gb), warm, cold, measured = timed_twice(run)
            bt = {"bake_s": warm, "bake_cold_s": cold, "bake_warm_measured": measured}
            valid = np.asarray(gb.valid)
            frame = lambda lt, vr=vr: vr(lt)
            width, height, verts = scene.camera.width, scene.camera.height, int(vr.num_vertices)
            n_samples = verts
            fkey = ("vertex", lo, hi, verts)
        # frame times: the same computation (same shapes and options: only the baked data
        # differ) is timed once and shared, e.g. by every bake-sample count
        by_t, imgs = {}, {}
        shared = fkey in frame_cache
        for t, lt in lightings.items():
            if shared:
                imgs[t] = np.asarray(jax.block_until_ready(frame(lt)))
            else:
                imgs[t], by_t[t] = time_frames(lambda f=frame, lt=lt: f(lt), frames, s["frame_budget_s"])
        if shared:
            by_t, shared_with = frame_cache[fkey]
        else:
            frame_cache[fkey] = (by_t, key)
            shared_with = None
        # the error that ranks the points: against the full-resolution ground truth over the
        # full-resolution geometry pixels (a lower-resolution image upsampled bilinearly)
        full = (height, width) == (scene.camera.height, scene.camera.width)
        errs = {t: errors(upsample(imgs[t], gts[t].shape[:2]), gts[t], full_valid) for t in targets}
        native = None
        if not full:  # and at its own size, against the ground truth box-averaged to it
            native = {t: errors(imgs[t], box_down(gts[t], k), valid) for t in targets}
        if noise is not None and "full" not in noise_floor:
            noise_floor["full"] = errors(noise, scene.photo, full_valid)["psnr"]
        nf = noise_floor.get("full")
        mse = float(np.mean([e["mse"] for e in errs.values()]))
        nat = {}
        if native:
            nmse = float(np.mean([e["mse"] for e in native.values()]))
            nat = {"rmse_native": math.sqrt(nmse), "psnr_native": float(-10 * math.log10(max(nmse, 1e-30))),
                   "by_target_native": native, "valid_pixels_native": int(valid.sum()),
                   "noise_floor_psnr_native": (errors(box_down(noise, k), box_down(scene.photo, k), valid)["psnr"]
                                               if noise is not None else None)}
        rec = {"scene": name, "key": key, "family": family, "families": [family], "knobs": {family: knob},
               "label": _label(family, knob, c), "config": c, "width": width, "height": height,
               "valid_pixels": int(full_valid.sum()), "vertices": verts, "triangles": int(scene.mesh.num_triangles),
               **bt,
               "frame_ms": float(np.mean([v["median_ms"] for v in by_t.values()])),
               "frame_ms_min": float(np.mean([v["min_ms"] for v in by_t.values()])),
               "frame_by_target": by_t, "frame_timing_shared_with": shared_with,
               "rmse": math.sqrt(mse), "psnr": float(-10 * math.log10(max(mse, 1e-30))),
               "psnr_mean": float(np.mean([e["psnr"] for e in errs.values()])),
               "rmse_linear": float(np.sqrt(np.mean([e["rmse_linear"] ** 2 for e in errs.values()]))),
               "by_target": errs, **nat, "noise_floor_psnr": nf, "shadow_samples": int(n_samples),
               "load_avg_1m": round(load[0], 2),
               "point_s": None}
        rec["point_s"] = round(time.perf_counter() - t_point, 2)
        points.append(rec)
        by_key[key] = rec
        if log:
            log(f"[{name}] {rec['label']:<36} {width}x{height}  bake {rec['bake_s']:7.2f} s "
                f"(cold {rec['bake_cold_s']:.2f})  frame {rec['frame_ms']:9.2f} ms"
                f"{' (shared)' if shared_with else ''}  RMSE {rec['rmse']:.4f}  PSNR {rec['psnr']:.2f} dB"
                f"  [{rec['point_s']:.0f} s, load {load[0]:.1f}]")
    if skipped and log:
        log(f"[{name}] no sun: skipped {', '.join(skipped)}")
    for p in points:
        p["skipped_families"] = skipped
    return points
