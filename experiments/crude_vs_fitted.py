"""Crude vs fitted light estimation on Mitsuba-rendered bundles (issue 4's experiment).

    python experiments/crude_vs_fitted.py configs/crude_vs_fitted.yaml

For every bundle and photo condition (clean, Gaussian noise, JPEG), estimates the original
lighting from the calibration card with the paper's crude procedure and with the optimistix
fit, and reports: sun direction error (degrees), ambient and sun RGB relative errors, wall time,
and the PSNR of relighting each target (against Mitsuba's render) with the crude, fitted and
true original lighting. Writes ``OUTPUT/results.json`` and a Markdown table.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import sys
import time

import numpy as np
import yaml

_ALLOWED = {"bundles", "conditions", "seed", "sun_samples", "output", "markdown"}


def degrade(photo, cond, rng):
    """Apply a condition to a linear photo: additive Gaussian noise (fraction of the photo's
    99th percentile) and/or a JPEG round trip of the sRGB-encoded 8-bit image."""
    import cv2

    from relightjax.io import linear_to_srgb, srgb_to_linear

    out = np.asarray(photo, np.float32)
    if cond.get("noise"):
        out = out + rng.normal(0, cond["noise"] * float(np.percentile(out, 99)), out.shape).astype(np.float32)
        out = np.clip(out, 0, None)
    if cond.get("jpeg"):
        s8 = np.clip(np.round(linear_to_srgb(np.clip(out, 0, 1)) * 255), 0, 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", s8[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(cond["jpeg"])])
        out = srgb_to_linear(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32) / 255.0)
    return out.astype(np.float32)


def angle_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def evaluate_bundle(bundle: str, conditions, seed=0, sun_samples=64, log=print) -> list[dict]:
    from relightjax.bake import BakeOptions, bake
    from relightjax.io import read_image
    from relightjax.metrics import psnr_srgb
    from relightjax.pipeline import estimate_lighting, geometry_of
    from relightjax.raster import rasterize
    from relightjax.relight import Relighter
    from relightjax.scene import load_lighting, load_scene

    scene = load_scene(os.path.join(bundle, "scene.yaml"))
    geom = geometry_of(scene)
    gb = rasterize(geom, scene.camera)
    valid = np.asarray(gb.valid)
    targets = {os.path.splitext(os.path.basename(p))[0]: load_lighting(p)
               for p in sorted(glob.glob(os.path.join(bundle, "targets", "*.yaml")))}
    gts = {k: read_image(os.path.join(bundle, "gt", f"{k}.exr")) for k in targets}
    true = scene.lighting
    opts = BakeOptions(sun_samples=sun_samples)

    def relight_psnr(photo, original):
        r = Relighter.build(photo, gb, geom, bake(gb, geom, original, opts))
        return {k: psnr_srgb(np.asarray(r(t)), gts[k], valid) for k, t in targets.items()}

    rows = []
    rng = np.random.default_rng(seed)
    for cond in conditions:
        photo = degrade(scene.photo, cond, rng)
        sc = dataclasses.replace(scene, photo=photo)
        row = {"bundle": bundle, "condition": cond["name"], "psnr_true": relight_psnr(photo, true)}
        for method in ("crude", "fit"):
            t0 = time.perf_counter()
            try:
                lt, info = estimate_lighting(sc, method, gb=gb, geom=geom)
            except Exception as e:  # reported, not hidden: a failed estimate is a result here
                row[method] = {"error": f"{type(e).__name__}: {e}"}
                continue
            wall = time.perf_counter() - t0
            row[method] = {
                "wall_s": wall,
                "sun_error_deg": angle_deg(lt.sun_direction[0], true.sun_direction[0]),
                "ambient_rel_error": float(np.mean(np.abs(np.asarray(lt.ambient) / np.asarray(true.ambient) - 1))),
                "sun_rgb_rel_error": float(np.mean(np.abs(np.asarray(lt.sun_irradiance[0]) / np.asarray(true.sun_irradiance[0]) - 1))),
                "psnr": relight_psnr(photo, lt), "info": {k: v for k, v in info.items() if k != "method"}}
        log(json.dumps({k: row[k] for k in ("bundle", "condition")} | {
            m: {"sun_error_deg": row[m].get("sun_error_deg"), "wall_s": row[m].get("wall_s")} for m in ("crude", "fit")}))
        rows.append(row)
    return rows


def markdown(rows) -> str:
    out = ["| bundle | condition | target | sun err crude | sun err fit | fit time | PSNR true | PSNR crude | PSNR fit |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for t, p_true in r["psnr_true"].items():
            c, f = r["crude"], r["fit"]
            fmt = lambda m, k, u="": f"{m[k]:.2f}{u}" if k in m else m.get("error", "-")[:40]
            pc = f"{c['psnr'][t]:.2f}" if "psnr" in c else "-"
            pf = f"{f['psnr'][t]:.2f}" if "psnr" in f else "-"
            out.append(f"| {os.path.basename(r['bundle'].rstrip('/'))} | {r['condition']} | {t} | {fmt(c, 'sun_error_deg', '°')} | "
                       f"{fmt(f, 'sun_error_deg', '°')} | {fmt(f, 'wall_s', ' s')} | {p_true:.2f} | {pc} | {pf} |")
    return "\n".join(out) + "\n"


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    cfg_path = argv[0] if argv else "configs/crude_vs_fitted.yaml"
    with open(cfg_path) as f:
        cfg = yaml.safe_load(f)
    unknown = set(cfg) - _ALLOWED
    if unknown:
        print(f"{cfg_path}: unknown keys {sorted(unknown)} (expected {sorted(_ALLOWED)})", file=sys.stderr)
        return 2
    rows = []
    for b in cfg["bundles"]:
        if not os.path.exists(os.path.join(b, "scene.yaml")):
            print(f"skipping {b}: no scene.yaml (generate it first)")
            continue
        rows += evaluate_bundle(b, cfg["conditions"], cfg.get("seed", 0), cfg.get("sun_samples", 64))
    os.makedirs(cfg["output"], exist_ok=True)
    with open(os.path.join(cfg["output"], "results.json"), "w") as f:
        json.dump(rows, f, indent=2)
    md = ("# Crude vs fitted light estimation\n\nRegenerate: `python experiments/crude_vs_fitted.py "
          f"{cfg_path}`. Sun errors in degrees against the lighting Mitsuba rendered with; PSNR (dB, sRGB, "
          "geometry pixels) of relighting each target with the true, crude and fitted original lighting.\n\n"
          + markdown(rows))
    with open(cfg["markdown"], "w") as f:
        f.write(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
