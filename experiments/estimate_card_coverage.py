"""Is the card fit's sun sigma honest? ``fit_card`` on Mitsuba photos with known lighting (issue 17).

    python experiments/estimate_card_coverage.py [-o outputs/estimate/card_cov] [--bundles ...]
    python experiments/estimate_card_coverage.py --report [-o outputs/estimate/card_cov]

Every bundle's photo and its sun targets' ground-truth renders (photos of the same scene under a
known lighting, :func:`estimate_coverage.photos_of`) x conditions (clean, Gaussian noise 1% of the
99th percentile, JPEG q80 with the exposure x0.8). Per case a JSON row (the error, the reported
1-sigma and the Mahalanobis distance of the true sun under the reported covariance) and an
``.npz`` of the pieces the direction covariance is built from (:func:`card_direction_pieces`), so
the coverage of any combination (edge error, shading noise, face bias) is recomputed without
re-fitting (``--report``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import zlib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

BUNDLES = ["relightjax/data/demo", "outputs/estimate/courtyard320"]
R95 = 2.4477  # the 2-D 95% region (chi-square, 2 dof): "the 2-sigma region"


def main(argv=None):
    from estimate_coverage import CONDITIONS, _degrade, angle_deg, photos_of

    from relightjax.calibrate import card_pixels, crude_estimate
    from relightjax.estimate import card as card_mod
    from relightjax.estimate import diagnostics as dg
    from relightjax.estimate import fit_card
    from relightjax.pipeline import clip_level_of, geometry_of
    from relightjax.raster import rasterize
    from relightjax.scene import load_scene

    ap = argparse.ArgumentParser()
    ap.add_argument("-o", "--output", default="outputs/estimate/card_cov")
    ap.add_argument("--bundles", nargs="*", default=BUNDLES)
    ap.add_argument("--photos", nargs="*", default=None)
    ap.add_argument("--conditions", nargs="*", default=[c["name"] for c in CONDITIONS])
    ap.add_argument("--report", action="store_true")
    a = ap.parse_args(argv)
    if a.report:
        print(json.dumps(report(a.output), indent=1))
        return
    os.makedirs(a.output, exist_ok=True)
    degrade = _degrade()
    for bundle in a.bundles:
        if not os.path.exists(os.path.join(bundle, "scene.yaml")):
            print(f"skip {bundle} (no bundle)")
            continue
        scene = load_scene(bundle)
        if scene.calibration is None:
            continue
        geom = geometry_of(scene)
        gb = rasterize(geom, scene.camera)
        cal = scene.calibration
        cal_ids = [scene.mesh.part_index(p) for p in cal.parts]
        clip = clip_level_of(scene)
        for name, photo0, truth in photos_of(bundle):
            if a.photos and name not in a.photos:
                continue
            for cond in [c for c in CONDITIONS if c["name"] in a.conditions]:
                key = f"{os.path.basename(bundle)}__{name}__{cond['name']}"
                if os.path.exists(os.path.join(a.output, key + ".json")):
                    continue
                rng = np.random.default_rng(zlib.crc32(key.encode()))  # per case: reruns draw the same noise
                exposure = cond.get("exposure", 1.0)
                photo = degrade(photo0 * exposure, cond, rng)
                t0 = time.perf_counter()
                data = card_pixels(photo, gb, cal_ids, cal.mask, cal.albedo, clip, None, camera=scene.camera, geom=geom)
                crude = crude_estimate(data, geom, gb)
                f = fit_card(data, geom, init=crude.lighting, part_names=scene.mesh.part_names)
                secs = time.perf_counter() - t0
                d = f.diagnostics
                st = np.asarray(truth.sun_direction[0], float)
                s = np.asarray(f.sun_direction, float)
                cov = np.asarray(d["sun_covariance_tangent"])
                row = {"bundle": bundle, "photo": name, "condition": cond["name"], "seconds": round(secs, 1),
                       "sun_err_deg": angle_deg(s, st), "sun_std_deg": d["sun_std_deg"],
                       "sun_axes_std_deg": d["sun_axes_std_deg"], "mahalanobis": dg.mahalanobis_deg(s, st, cov),
                       "identifiable": d["identifiable"], "s_est": s.tolist(), "s_true": st.tolist(),
                       "excluded_faces": d["excluded_faces"], "edge_pixels": d.get("edge_pixels"),
                       "covariance_kind": d.get("covariance_kind"),
                       "alternative_cost_ratio": d.get("alternative_cost_ratio"),
                       "alternatives": [[angle_deg(a, s), angle_deg(a, st), c / f.fit.cost, ok] for a, c, ok in f.fit.alternatives]
                       if f.fit is not None else [],
                       "reason": d.get("reason"), "sun_std_noise_deg": d.get("sun_std_noise_deg"),
                       "sun_std_face_bias_deg": d.get("sun_std_face_bias_deg"),
                       "ambient_rel_err": (np.asarray(f.lighting.ambient) / (np.asarray(truth.ambient) * exposure) - 1).tolist(),
                       "sun_rel_err": (np.asarray(f.lighting.sun_irradiance[0])
                                       / (np.asarray(truth.sun_irradiance[0]) * exposure) - 1).tolist()}
                if f.fit is not None:
                    pieces = card_mod.card_direction_pieces(f.fit, f.data, geom)
                    np.savez_compressed(os.path.join(a.output, key + ".npz"), s_true=st, **pieces)
                with open(os.path.join(a.output, key + ".json"), "w") as fh:
                    json.dump(row, fh, indent=1)
                print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()
                                  if k in ("bundle", "photo", "condition", "seconds", "sun_err_deg", "sun_std_deg",
                                           "sun_axes_std_deg", "mahalanobis")}), flush=True)


def report(out_dir: str, **kw) -> dict:
    """Coverage of the committed covariance over the rows in ``out_dir``."""
    import glob

    rows = []
    for p in sorted(glob.glob(os.path.join(out_dir, "*.json"))):
        with open(p) as fh:
            rows.append(json.load(fh))
    m = np.asarray([r["mahalanobis"] for r in rows])
    return {"cases": len(rows), "within_2sigma_region": float(np.mean(m <= R95)),
            "err_within_2_std": float(np.mean([r["sun_err_deg"] <= 2 * r["sun_std_deg"] for r in rows])),
            "median_std_deg": float(np.median([r["sun_std_deg"] for r in rows])),
            "median_err_deg": float(np.median([r["sun_err_deg"] for r in rows])),
            "rows": [{k: r[k] for k in ("bundle", "photo", "condition", "sun_err_deg", "sun_std_deg", "mahalanobis")}
                     for r in rows]}


if __name__ == "__main__":
    main()
