"""PSNR of every reference target with the frame footprint mode off and on (issue 12).

    python experiments/footprint_accuracy.py [--set resolution=[320,240] --set spp=64 ...] [--out OUT.json]

The accuracy experiment's bundles (configs/accuracy.yaml, the same ``--set`` overrides; rendered
by Mitsuba or reused from ``out_dir``), each relit by one ``prepare`` (the paper's direct model,
the config's bake) and two Relighters over the same bake: centre samples per frame, and
:class:`~relightjax.footprint.FrameFootprint` (``--samples``, ``--budget``; the mode's defaults).
Prints a markdown table: PSNR (sRGB, dB) of ours off / on, the oracle, the share of pixels
refined (pixel x light refinements over geometry pixels) and the frame time ratio on / off.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=os.path.join(HERE, "..", "configs", "accuracy.yaml"))
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--out", default=None)
    ap.add_argument("--budget", type=int, default=16, help="FrameFootprint.budget (default 16, the mode's)")
    ap.add_argument("--samples", type=int, default=4, help="FrameFootprint.samples (default 4)")
    a = ap.parse_args(argv)

    import yaml

    from relightjax.bake import BakeOptions
    from relightjax.footprint import FrameFootprint, PixelRays
    from relightjax.pipeline import prepare
    from relightjax.reference.accuracy.bundles import ensure_bundle
    from relightjax.reference.accuracy.evaluate import oracles, white_direct, white_inputs
    from relightjax.reference.accuracy.metrics import image_metrics
    from relightjax.reference.accuracy.settings import load_config, scene_settings
    from relightjax.reference.common import read_linear
    from relightjax.scene import load_lighting, load_scene

    overrides = {}
    for s in a.sets:
        k, v = s.split("=", 1)
        overrides[k] = yaml.safe_load(v)
    cfg = load_config(a.config, overrides)
    base = os.path.dirname(os.path.abspath(a.config))
    out_dir = cfg["out_dir"] if os.path.isabs(cfg["out_dir"]) else os.path.join(base, cfg["out_dir"])
    rows, report = [], {"settings": {k: cfg[k] for k in ("resolution", "spp", "white_spp", "aux_spp")}, "scenes": {}}
    for name in a.only or list(cfg["scenes"]):
        s = scene_settings(cfg, name)
        b = ensure_bundle(name, s, out_dir, log=lambda m: print(m, file=sys.stderr))
        d = b["dir"]
        scene = load_scene(os.path.join(d, "scene.yaml"))
        with open(os.path.join(d, "reference.json")) as f:
            ref = json.load(f)
        prep = prepare(scene, options=BakeOptions(**s["bake"]), interreflection="off")
        r_off = prep.relighter
        # the same Relighter with the footprint mode on (what Relighter.build does with camera=, footprint=)
        r_on = dataclasses.replace(r_off, rays=PixelRays.of_camera(scene.camera, prep.geometry),
                                   footprint=FrameFootprint(samples=a.samples, budget=a.budget))
        valid = np.asarray(prep.gbuffer.valid)
        photo = np.asarray(scene.photo, np.float32)
        D_o, sky, amb_o = white_inputs(d, scene)
        res = {}
        for tname in ref["targets"]:
            lt = load_lighting(os.path.join(d, "targets", f"{tname}.yaml"))
            gt = read_linear(os.path.join(d, "gt", f"{tname}.exr"))
            D_r = white_direct(d, tname)
            oracle, _ = oracles(photo, D_o, D_r, sky, amb_o, np.asarray(lt.ambient, np.float32))
            off = np.asarray(r_off(lt))
            on, aux = r_on(lt, return_aux=True)
            np.asarray(r_on(lt))  # compile the timed program (return_aux is static)
            t0 = time.perf_counter()
            np.asarray(r_off(lt))
            t_off = time.perf_counter() - t0
            t0 = time.perf_counter()
            np.asarray(r_on(lt))
            t_on = time.perf_counter() - t0
            m = {"off": image_metrics(off, gt, valid)["psnr"], "on": image_metrics(np.asarray(on), gt, valid)["psnr"],
                 "oracle": image_metrics(oracle, gt, valid)["psnr"],
                 "refined_share": int(aux["footprint_pixels"]) / max(1, int(valid.sum())),
                 "overflow": int(aux["footprint_overflow"]), "frame_ratio": t_on / max(t_off, 1e-9)}
            res[tname] = m
            rows.append(f"| {name} | {tname} | {m['off']:.2f} | {m['on']:.2f} | {m['oracle']:.2f} | "
                        f"{100 * m['refined_share']:.2f}% | {m['frame_ratio']:.2f}x |")
            print(rows[-1], file=sys.stderr)
        report["scenes"][name] = res
    print("| scene | target | PSNR off | PSNR on | oracle | pixels refined | frame on/off |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    if a.out:
        with open(a.out, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
