"""Is the reported uncertainty honest? Light estimation on Mitsuba photos with known lighting (issue 17).

    python experiments/estimate_coverage.py [-o outputs/estimate/coverage.json] [--quick]

Every bundle's photo and every ground-truth render of a sun target (each a photo of the same
scene under a known lighting) x conditions (clean, Gaussian noise 1% of the 99th percentile,
JPEG q80 with the exposure x0.8) x sources (the card fit where the bundle has a card; cardless
with the card's pixels excluded). Each case records the sun direction's error and the pieces of
its reported covariance (the noise part and the edge-resolution part per unit
``EDGE_PX^2``), so the coverage can be computed for any edge error: the fraction of cases whose
true direction lies within the 2-sigma region (2-D Mahalanobis distance <= 2.45, the 95% region)
and the fraction with ``error <= 2 sun_std_deg`` (largest axis). Also the sun/sky ratio's error
against its reported sigma (cardless) and the ambient/sun RGB errors (card, exposure-corrected).
Bundles: the bundled demo, outputs/estimate/{courtyard,clutter} (experiments/estimate_bundles.py)
and outputs/accuracy/bright_yard where present.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import time

import numpy as np

BUNDLES = ["relightjax/data/demo", "outputs/estimate/courtyard", "outputs/accuracy/bright_yard",
           "outputs/estimate/clutter"]
CONDITIONS = [{"name": "clean"}, {"name": "noise1%", "noise": 0.01}, {"name": "jpeg80_exp0.8", "jpeg": 80,
                                                                        "exposure": 0.8}]


def _degrade():
    from relightjax.reference.crude_vs_fitted import degrade

    return degrade


def angle_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def photos_of(bundle):
    from relightjax.io import read_image
    from relightjax.scene import load_lighting, load_scene

    scene = load_scene(bundle)
    yield "photo", scene.photo, scene.lighting
    for p in sorted(glob.glob(os.path.join(bundle, "targets", "*.yaml"))):
        k = os.path.splitext(os.path.basename(p))[0]
        lt = load_lighting(p)
        g = os.path.join(bundle, "gt", f"{k}.exr")
        if lt.num_suns and os.path.exists(g) and not lt.num_points:
            yield k, read_image(g), lt


def run_case(scene, gb, geom, photo, source, cal_ids):
    from relightjax.calibrate import card_pixels, crude_estimate
    from relightjax.estimate import fit_card, fit_scene_lighting, usable_pixels
    from relightjax.pipeline import clip_level_of

    clip = clip_level_of(scene)
    if source == "card":
        cal = scene.calibration
        data = card_pixels(photo, gb, cal_ids, cal.mask, cal.albedo, clip, None, camera=scene.camera, geom=geom)
        crude = crude_estimate(data, geom, gb)
        f = fit_card(data, geom, init=crude.lighting, part_names=scene.mesh.part_names)
        return f.lighting, f.sun_direction, f.diagnostics
    usable = usable_pixels(photo, gb, clip, None, exclude_parts=cal_ids)
    f = fit_scene_lighting(photo, gb, geom, camera=scene.camera, usable=usable)
    return f.lighting, f.sun_direction, f.diagnostics


def main(argv=None):
    from relightjax.estimate import diagnostics as dg
    from relightjax.pipeline import geometry_of
    from relightjax.raster import rasterize
    from relightjax.scene import load_scene

    ap = argparse.ArgumentParser()
    ap.add_argument("-o", "--output", default="outputs/estimate/coverage.json")
    ap.add_argument("--bundles", nargs="*", default=BUNDLES)
    ap.add_argument("--conditions", nargs="*", default=[c["name"] for c in CONDITIONS])
    ap.add_argument("--sources", nargs="*", default=["card", "scene"])
    a = ap.parse_args(argv)
    degrade = _degrade()
    rows = []
    if os.path.exists(a.output):
        with open(a.output) as f:
            rows = json.load(f)["rows"]
    done = {(r["bundle"], r["photo"], r["condition"], r["source"]) for r in rows}
    rng = np.random.default_rng(0)
    for bundle in a.bundles:
        if not os.path.exists(os.path.join(bundle, "scene.yaml")):
            print(f"skip {bundle} (no bundle)")
            continue
        scene = load_scene(bundle)
        geom = geometry_of(scene)
        gb = rasterize(geom, scene.camera)
        cal_ids = [scene.mesh.part_index(p) for p in scene.calibration.parts] if scene.calibration else []
        for name, photo0, truth in photos_of(bundle):
            for cond in [c for c in CONDITIONS if c["name"] in a.conditions]:
                exposure = cond.get("exposure", 1.0)
                photo = degrade(photo0 * exposure, cond, rng)
                for source in a.sources:
                    if source == "card" and scene.calibration is None:
                        continue
                    key = (bundle, name, cond["name"], source)
                    if key in done:
                        continue
                    t0 = time.perf_counter()
                    try:
                        lt, s, d = run_case(scene, gb, geom, photo, source, cal_ids)
                    except Exception as e:  # a failure is a result too
                        rows.append({"bundle": bundle, "photo": name, "condition": cond["name"], "source": source,
                                     "error": f"{type(e).__name__}: {e}"})
                        print(rows[-1])
                        continue
                    st = np.asarray(truth.sun_direction[0], float)
                    cov = np.asarray(d["sun_covariance_tangent"])
                    res = d.get("sun_std_resolution_deg")
                    row = {"bundle": bundle, "photo": name, "condition": cond["name"], "source": source,
                           "seconds": round(time.perf_counter() - t0, 1), "sun_err_deg": angle_deg(s, st),
                           "sun_std_deg": d["sun_std_deg"], "sun_std_noise_deg": d["sun_std_noise_deg"],
                           "sun_std_resolution_deg": res, "mahalanobis": dg.mahalanobis_deg(s, st, cov),
                           "s_est": np.asarray(s).tolist(), "s_true": st.tolist(),
                           "identifiable": d["identifiable"], "edge_pixels": d.get("edge_pixels")}
                    # pieces of the covariance: noise and resolution per unit EDGE_PX^2
                    row["cov_total"] = cov.tolist()
                    row["cov_noise"] = d.get("cov_noise_tangent")
                    row["cov_resolution_unit"] = d.get("cov_resolution_unit_tangent")
                    amb_t = np.asarray(truth.ambient) * exposure
                    E_t = np.asarray(truth.sun_irradiance[0]) * exposure
                    if source == "scene":
                        r_t = E_t / amb_t
                        row.update(ratio=d["sun_sky_ratio"], ratio_true=r_t.tolist(), ratio_std=d["ratio_std"],
                                   ratio_rel_err=(np.asarray(d["sun_sky_ratio"]) / r_t - 1).tolist(),
                                   scale_known=d["scale_known"])
                    else:
                        row.update(ambient_rel_err=(np.asarray(lt.ambient) / amb_t - 1).tolist(),
                                   sun_rel_err=(np.asarray(lt.sun_irradiance[0]) / E_t - 1).tolist(),
                                   ambient_std=d["ambient_std"], sun_std=d["sun_std"],
                                   ambient=np.asarray(lt.ambient).tolist(), sun=np.asarray(lt.sun_irradiance[0]).tolist(),
                                   ambient_true=amb_t.tolist(), sun_true=E_t.tolist(),
                                   excluded_faces=d["excluded_faces"])
                    rows.append(row)
                    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()
                                      if k in ("bundle", "photo", "condition", "source", "seconds", "sun_err_deg",
                                               "sun_std_deg", "mahalanobis", "ratio_rel_err", "ambient_rel_err")}),
                          flush=True)
                    os.makedirs(os.path.dirname(a.output), exist_ok=True)
                    with open(a.output, "w") as f:
                        json.dump({"rows": rows}, f, indent=1)


def _cov_of(r, edge_px: float):
    """A row's direction covariance rebuilt for an edge error ``edge_px``: cardless rows as the
    resolution part (plus a noise part if any); card rows (no additive resolution part: the card's
    covariance adds information, relightjax.estimate.card.direction_covariance) as reported."""
    if r.get("cov_resolution_unit") is None and r.get("cov_total") is not None:
        return np.asarray(r["cov_total"], float)
    cov = np.asarray(r["cov_noise"] or np.zeros((2, 2)), float)
    if r.get("cov_resolution_unit") is not None:
        cov = cov + edge_px ** 2 * np.asarray(r["cov_resolution_unit"], float)
    return cov


def coverage(rows, edge_px: float) -> dict:
    """Coverage of the 2-sigma region for a given edge error (pixels): the covariance of each row is
    rebuilt as noise + edge_px^2 x the resolution part per unit."""
    from relightjax.estimate import diagnostics as dg

    out = {}
    for source in ("card", "scene"):
        rs = [r for r in rows if r.get("source") == source and "sun_err_deg" in r]
        if not rs:
            continue
        inside_m, inside_r, stds = [], [], []
        for r in rs:
            cov = _cov_of(r, edge_px)
            m = dg.mahalanobis_deg(r["s_est"], r["s_true"], cov)
            std = float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(cov).max(), 0))))
            inside_m.append(m <= 2.4477)  # the 2-D 95% region (the 2-sigma equivalent)
            inside_r.append(r["sun_err_deg"] <= 2 * std)
            stds.append(std)
        out[source] = {"cases": len(rs), "within_2sigma_region": float(np.mean(inside_m)),
                       "err_within_2_std": float(np.mean(inside_r)), "median_std_deg": float(np.median(stds)),
                       "median_err_deg": float(np.median([r["sun_err_deg"] for r in rs])),
                       "max_err_deg": float(np.max([r["sun_err_deg"] for r in rs]))}
        if source == "scene":
            e = np.abs(np.concatenate([np.asarray(r["ratio_rel_err"]) for r in rs]))
            z = np.concatenate([np.abs(np.asarray(r["ratio"]) - np.asarray(r["ratio_true"])) / np.asarray(r["ratio_std"])
                                for r in rs])
            out[source].update(ratio_median_abs_rel_err=float(np.median(e)), ratio_within_5pct=float(np.mean(e <= 0.05)),
                               ratio_within_2sigma=float(np.mean(z <= 2)))
        else:
            z = np.concatenate([np.abs(np.asarray(r["ambient"]) - np.asarray(r["ambient_true"])) / np.asarray(r["ambient_std"])
                                for r in rs] + [np.abs(np.asarray(r["sun"]) - np.asarray(r["sun_true"])) / np.asarray(r["sun_std"])
                                                for r in rs])
            out[source].update(rgb_within_2sigma=float(np.mean(z <= 2)))
    return out


def report(path="outputs/estimate/coverage.json", edge_values=(0.0, 0.05, 0.1, 0.2, 0.3)):
    with open(path) as f:
        rows = json.load(f)["rows"]
    return {str(e): coverage(rows, e) for e in edge_values}


def markdown(rows, edge_px: float = 0.08) -> str:
    """Per-case table and the coverage summary (at ``edge_px``)."""
    lines = ["| bundle | photo | condition | source | sun err (deg) | sun 1-sigma (deg) | in 2-sigma region | "
             "sun/sky ratio err (R, G, B) | ambient / sun RGB err | s |", "|" + "---|" * 10]
    from relightjax.estimate import diagnostics as dg

    for r in rows:
        if "error" in r:
            lines.append(f"| {r['bundle'].split('/')[-1]} | {r['photo']} | {r['condition']} | {r['source']} | "
                         f"failed: {r['error'][:60]} | | | | | |")
            continue
        cov = _cov_of(r, edge_px)
        std = float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(cov).max(), 0))))
        m = dg.mahalanobis_deg(r["s_est"], r["s_true"], cov)
        ratio = ", ".join(f"{100 * e:+.0f}%" for e in r["ratio_rel_err"]) if "ratio_rel_err" in r else ""
        rgb = (f"{100 * max(abs(x) for x in r['ambient_rel_err']):.1f}% / {100 * max(abs(x) for x in r['sun_rel_err']):.1f}%"
               if "ambient_rel_err" in r else "")
        lines.append(f"| {r['bundle'].split('/')[-1]} | {r['photo']} | {r['condition']} | {r['source']} | "
                     f"{r['sun_err_deg']:.3f} | {std:.3f} | {'yes' if m <= 2.4477 else 'no'} | {ratio} | {rgb} | "
                     f"{r['seconds']:.0f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
