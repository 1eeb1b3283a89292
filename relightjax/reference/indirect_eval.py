"""Interreflection experiment: relighting with ``interreflection`` off / on / auto against
Mitsuba's path-traced truth, beside the best local-illumination oracles.

``relightjax run configs/interreflection.yaml`` runs it (kind ``interreflection``;
``experiments/interreflection.py`` is a thin entry point over the same function; the render
settings are those of ``configs/accuracy.yaml``, so the bundles under ``outputs/accuracy/`` are
shared). Per scene and target it reports PSNR (sRGB, as the accuracy
report) of ``off`` (the paper's model), ``on``, ``auto``, both oracles of
:mod:`relightjax.reference.accuracy` (``oracle``: Mitsuba's direct light + constant ambient;
``oracle_sky``: + Mitsuba's sky occlusion) and the unrelit photo; the same on the direct-only
world (the photo and targets rendered without interreflection: where nothing bounces, the mode
must lose nothing); per-frame cost of each mode (median of repeated frames, the peer ``off`` in
the same run), prepare time and the precompute's figures; which mode ``auto`` chose.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np

from ..timing import time_calls
from . import accuracy as acc
from .common import read_linear, write_section

MODES = ("off", "on", "auto")


def _frame_ms(fn, lt, n: int = 7) -> float:
    return time_calls(lambda: fn(lt), n)["median_ms"]


def evaluate(name: str, bundle_dir, s: dict, transport: dict | None = None, modes=MODES, direct_world: bool = True,
             log=print) -> dict:
    """Relight every target of one bundle in each mode; returns a JSON-able dict."""
    import jax

    from ..bake import BakeOptions
    from ..pipeline import prepare, transport_options_of
    from ..scene import load_lighting, load_scene

    d = os.fspath(bundle_dir)
    scene = load_scene(os.path.join(d, "scene.yaml"))
    with open(os.path.join(d, "reference.json")) as f:
        names = list(json.load(f)["targets"])
    opts = BakeOptions(**s["bake"])
    topts = dataclasses.replace(transport_options_of(scene), **(transport or {}))
    photo = np.asarray(scene.photo, np.float32)
    white = os.path.join(d, "white")
    D_o = read_linear(os.path.join(white, "direct_original.exr"))
    sky = read_linear(os.path.join(white, "sky.exr"))
    amb_o = np.asarray(scene.lighting.ambient, np.float32)
    aux = os.path.join(d, "aux")
    photo_d = read_linear(os.path.join(aux, "direct_original.exr")) if direct_world else None
    preps, preps_d, out = {}, {}, {"scene": name, "width": scene.camera.width, "height": scene.camera.height,
                                   "triangles": int(scene.mesh.num_triangles), "modes": {}, "targets": {}}
    for m in modes:
        t0 = time.perf_counter()
        p = prepare(scene, options=opts, interreflection=m, transport_options=topts)
        jax.block_until_ready(p.relighter.albedo)
        preps[m] = p
        rec = {"prepare_s": time.perf_counter() - t0,
               "interreflection": {k: v for k, v in p.interreflection.items()}}
        if photo_d is not None:
            sd = dataclasses.replace(scene, photo=photo_d)
            pd = prepare(sd, options=opts, interreflection=m, transport_options=topts)
            preps_d[m] = pd
            rec["direct_world_on"] = bool(pd.interreflection.get("on", False))
        out["modes"][m] = rec
        if log:
            ir = p.interreflection
            log(f"[{name}] {m}: prepare {rec['prepare_s']:.1f} s, on={ir.get('on')}"
                + (f", share {ir['indirect_share']:.2f}, patches {ir['patches']}, clamped "
                   f"{ir['clamped_reflectances']}" if ir.get("on") else "")
                + (f"; direct world on={rec['direct_world_on']}" if photo_d is not None else ""))
    valid = np.asarray(preps[modes[0]].gbuffer.valid)
    for t in names:
        lt = load_lighting(os.path.join(d, "targets", f"{t}.yaml"))
        gt = read_linear(os.path.join(d, "gt", f"{t}.exr"))
        D_r = read_linear(os.path.join(white, f"direct_{t}.exr"))
        amb_r = np.asarray(lt.ambient, np.float32)
        oracle, oracle_sky = acc.oracles(photo, D_o, D_r, sky, amb_o, amb_r)
        imgs = {m: np.asarray(preps[m].relighter(lt)) for m in modes}
        imgs.update(oracle=oracle, oracle_sky=oracle_sky, photo=photo)
        rec = {k: acc.image_metrics(v, gt, valid) for k, v in imgs.items()}
        rec["frame_ms"] = {m: _frame_ms(preps[m].relighter, lt) for m in modes}
        best = max(rec["oracle"]["psnr"], rec["oracle_sky"]["psnr"])
        rec["on_minus_best_oracle_db"] = rec["on"]["psnr"] - best if "on" in rec else None
        if photo_d is not None:
            gt_d = read_linear(os.path.join(aux, f"direct_{t}.exr"))
            od, osd = acc.oracles(photo_d, D_o, D_r, sky, amb_o, amb_r)
            rec["direct_world"] = {m: acc.image_metrics(np.asarray(preps_d[m].relighter(lt)), gt_d, valid)
                                   for m in modes}
            rec["direct_world"].update(oracle=acc.image_metrics(od, gt_d, valid),
                                       oracle_sky=acc.image_metrics(osd, gt_d, valid))
        out["targets"][t] = rec
        if log:
            log(f"[{name}] {t}: " + ", ".join(f"{k} {rec[k]['psnr']:.2f}" for k in (*modes, "oracle", "oracle_sky",
                                                                                     "photo"))
                + " dB; frame " + ", ".join(f"{m} {rec['frame_ms'][m]:.1f}" for m in modes) + " ms"
                + ("; direct world " + ", ".join(f"{k} {v['psnr']:.2f}" for k, v in rec["direct_world"].items())
                   if photo_d is not None else ""))
    return out


def run(cfg: dict, scenes=None, log=print, force: bool = False) -> dict:
    """Render (or reuse) the bundles of ``cfg`` and evaluate each; returns the report."""
    report = {"config": cfg, "scenes": {}}
    t_all = time.perf_counter()
    for name in scenes or list(cfg["scenes"]):
        s = acc.scene_settings(cfg, name)
        b = acc.ensure_bundle(name, s, cfg["out_dir"], log=log, force=force)
        report["scenes"][name] = evaluate(name, b["dir"], s, transport=cfg.get("transport"), log=log,
                                          direct_world=bool(s["direct_world"]))
    report["total_s"] = time.perf_counter() - t_all
    return report


def markdown(report: dict) -> str:
    """The tables of docs/interreflection.md."""
    L = ["| scene | target | off | on | auto | oracle | oracle_sky | photo | on - best oracle |",
         "|---|---|---|---|---|---|---|---|---|"]
    for name, sc in report["scenes"].items():
        for t, r in sc["targets"].items():
            best = max(r["oracle"]["psnr"], r["oracle_sky"]["psnr"])
            L.append(f"| {name} | {t} | " + " | ".join(f"{r[k]['psnr']:.2f}" for k in
                                                      ("off", "on", "auto", "oracle", "oracle_sky", "photo"))
                     + f" | {r['on']['psnr'] - best:+.2f} |")
    L += ["", "Direct-only world (the same scenes rendered without interreflection):", "",
          "| scene | target | off | on | auto | oracle | auto - off |", "|---|---|---|---|---|---|---|"]
    for name, sc in report["scenes"].items():
        for t, r in sc["targets"].items():
            dw = r.get("direct_world")
            if dw:
                L.append(f"| {name} | {t} | " + " | ".join(f"{dw[k]['psnr']:.2f}" for k in ("off", "on", "auto", "oracle"))
                         + f" | {dw['auto']['psnr'] - dw['off']['psnr']:+.2f} |")
    L += ["", "Cost (this run, same machine): frame medians in ms, prepare in s, what auto chose:", "",
          "| scene | frame off | frame on | prepare off | prepare on | patches | gather points | rays | clamped | "
          "indirect share | auto (photo) | auto (direct world) |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, sc in report["scenes"].items():
        fo = np.median([r["frame_ms"]["off"] for r in sc["targets"].values()])
        fn = np.median([r["frame_ms"]["on"] for r in sc["targets"].values()])
        on = sc["modes"]["on"]
        ir = on["interreflection"]
        L.append(f"| {name} | {fo:.1f} | {fn:.1f} | {sc['modes']['off']['prepare_s']:.1f} | {on['prepare_s']:.1f} | "
                 f"{ir['patches']} | {ir['gather_points']} | {ir['rays']} | {ir['clamped_reflectances']} | "
                 f"{ir['indirect_share']:.2f} | {'on' if sc['modes']['auto']['interreflection']['on'] else 'off'} | "
                 f"{'on' if sc['modes']['auto'].get('direct_world_on') else 'off'} |")
    return "\n".join(L) + "\n"


TABLES_BEGIN, TABLES_END = "<!-- tables -->", "<!-- /tables -->"


def write_tables(report: dict, path) -> None:
    """Replace the tables between the ``<!-- tables -->`` markers of ``path`` (docs/interreflection.md)."""
    write_section(path, markdown(report), TABLES_BEGIN, TABLES_END)
