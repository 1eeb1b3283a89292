"""A calibration card with one face that reads black (issue 17): before (the plain card fit) and after
(:func:`relightjax.estimate.fit_card`, which finds, excludes and names the face).

    python experiments/estimate_outlier_face.py [BUNDLE] [-o outputs/estimate/outlier_face.json]

The face is darkened to 2% of its rendered value in the photo (a painted face, a part mislabelled
as card). Reports the ambient, its reported 1-sigma, the sun error and the relighting PSNR of each
target against Mitsuba, for the true lighting, the plain fit and the new fit.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import time

import jax.numpy as jnp
import numpy as np


def main(argv=None):
    from relightjax.bake import BakeOptions, bake
    from relightjax.calibrate import card_pixels, crude_estimate, fit_lighting
    from relightjax.estimate import diagnostics as dg
    from relightjax.estimate import fit_card
    from relightjax.io import read_image
    from relightjax.irradiance import sun_term
    from relightjax.metrics import psnr_srgb
    from relightjax.pipeline import clip_level_of, geometry_of
    from relightjax.raster import rasterize
    from relightjax.relight import Relighter
    from relightjax.scene import load_lighting, load_scene

    ap = argparse.ArgumentParser()
    ap.add_argument("bundle", nargs="?", default="relightjax/data/demo")
    ap.add_argument("-o", "--output", default="outputs/estimate/outlier_face.json")
    ap.add_argument("--face", choices=("shade", "lit"), default="shade")
    a = ap.parse_args(argv)
    scene = load_scene(a.bundle)
    geom = geometry_of(scene)
    gb = rasterize(geom, scene.camera)
    cal = scene.calibration
    ids = [scene.mesh.part_index(p) for p in cal.parts]
    kw = dict(camera=scene.camera, geom=geom, indirect="scene")
    data0 = card_pixels(scene.photo, gb, ids, cal.mask, cal.albedo, clip_level_of(scene), scene.photo_invalid, **kw)
    face, names = dg.card_faces(data0, geom, scene.mesh.part_names)
    true = scene.lighting
    term = np.asarray(sun_term(data0.surf, jnp.asarray(true.sun_direction[0]), geom))
    sizes = {f: int(np.sum(face == f)) for f in np.unique(face)}
    lit_share = {f: float(np.mean(term[face == f] > 0)) for f in sizes}
    cands = [f for f in sizes if (lit_share[f] < 0.2 if a.face == "shade" else lit_share[f] > 0.8)]
    f_black = max(cands, key=lambda f: sizes[f])
    pix = np.asarray(data0.pixels)[face == f_black]
    photo = scene.photo.copy()
    photo[pix[:, 0], pix[:, 1]] *= 0.02
    print(f"darkened face {names[f_black]} ({sizes[f_black]} px, lit share {lit_share[f_black]:.2f})")
    data = card_pixels(photo, gb, ids, cal.mask, cal.albedo, clip_level_of(scene), scene.photo_invalid, **kw)
    targets = {os.path.splitext(os.path.basename(p))[0]: load_lighting(p)
               for p in sorted(glob.glob(os.path.join(a.bundle, "targets", "*.yaml")))}
    gts = {k: read_image(os.path.join(a.bundle, "gt", f"{k}.exr")) for k in targets}
    valid = np.asarray(gb.valid)

    def psnr(lt):
        r = Relighter.build(photo, gb, geom, bake(gb, geom, lt, BakeOptions(sun_samples=32)))
        return {k: round(psnr_srgb(np.asarray(r(t)), gts[k], valid), 2) for k, t in targets.items()}

    def ang(s):
        t = np.asarray(true.sun_direction[0], float)
        return float(np.degrees(np.arccos(np.clip(np.dot(s, t) / np.linalg.norm(s) / np.linalg.norm(t), -1, 1))))

    out = {"bundle": a.bundle, "face": names[f_black], "face_pixels": sizes[f_black], "rows": {}}
    out["rows"]["true"] = {"ambient": np.asarray(true.ambient).tolist(), "psnr": psnr(true)}
    crude = crude_estimate(data, geom, gb)
    t0 = time.perf_counter()
    old = fit_lighting(data, geom, init=crude.lighting)
    out["rows"]["before (fit_lighting)"] = {
        "ambient": np.asarray(old.lighting.ambient).tolist(), "ambient_std": old.ambient_std.tolist(),
        "sun_err_deg": ang(old.sun_direction), "sun_std_deg": old.sun_std_deg, "seconds": time.perf_counter() - t0,
        "psnr": psnr(old.lighting)}
    t0 = time.perf_counter()
    new = fit_card(data, geom, init=crude.lighting, part_names=scene.mesh.part_names)
    d = new.diagnostics
    out["rows"]["after (fit_card)"] = {
        "ambient": np.asarray(new.lighting.ambient).tolist(), "ambient_std": d["ambient_std"],
        "sun_err_deg": ang(new.sun_direction), "sun_std_deg": d["sun_std_deg"], "seconds": time.perf_counter() - t0,
        "excluded_faces": d["excluded_faces"], "face_scores": d["face_scores"], "psnr": psnr(new.lighting)}
    print(json.dumps(out, indent=1))
    os.makedirs(os.path.dirname(a.output), exist_ok=True)
    with open(a.output, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
