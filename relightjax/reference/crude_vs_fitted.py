"""Crude vs fitted light estimation on Mitsuba-rendered bundles.

    relightjax run configs/crude_vs_fitted.yaml     # kind crude_vs_fitted

For every bundle and photo condition (clean, Gaussian noise, JPEG), estimates the original
lighting from the calibration card with the paper's crude procedure and with the optimistix
fit - once per entry of ``fits`` (e.g. with the card's bounce light gathered from the photo, the
default, and with the paper's model, which takes the bounce for sky) - and reports: sun
direction error (degrees), ambient and sun RGB against the true ones, wall time, and the PSNR
of relighting each target (against Mitsuba's render) with the crude, fitted and true original
lighting. ``variants`` are bundles re-rendered here with Mitsuba from a scene builder with one
thing changed (the card's size, the path depth), evaluated on the clean photo. Writes
``results.json`` and a Markdown report (:func:`report_markdown`) into the run folder, the report
also between the markers of ``docs/crude_vs_fitted.md``.
"""

from __future__ import annotations

import dataclasses
import glob
import importlib.util
import json
import os
import time

import numpy as np

from .common import write_section

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the checkout
DEFAULT_FITS = ({"name": "fit", "indirect": "scene"}, {"name": "fit_paper", "indirect": "none"})


def degrade(photo, cond, rng):
    """Apply a condition to a linear photo: additive Gaussian noise (fraction of the photo's
    99th percentile) and/or a JPEG round trip of the sRGB-encoded 8-bit image."""
    import cv2

    from ..io import linear_to_srgb, srgb_to_linear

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


def estimate(scene, gb, geom, method: str, indirect: str = "scene", margin: int = 0, face_margin: int = 0):
    """``(lighting, info)`` from the card: ``method`` 'crude' or 'fit' (started from the crude
    estimate), the fit's card model with ``indirect`` light; ``margin``/``face_margin``: card
    pixels dropped at the card's outline / at its faces' creases (``calibrate.card_pixels``)."""
    from ..calibrate import card_pixels, crude_estimate, fit_lighting
    from ..pipeline import clip_level_of

    cal = scene.calibration
    ids = [scene.mesh.part_index(p) for p in cal.parts]
    t0 = time.perf_counter()
    data = card_pixels(scene.photo, gb, ids, cal.mask, cal.albedo, clip_level_of(scene), scene.photo_invalid,
                       camera=scene.camera, geom=geom, indirect="none" if method == "crude" else indirect,
                       margin=margin, face_margin=face_margin)
    t_gather = time.perf_counter() - t0
    crude = crude_estimate(data, geom)
    info = {"card_pixels": int(np.sum(np.asarray(data.weight) > 0)), "gather_s": t_gather}
    if method == "crude":
        return crude.lighting, info
    fit = fit_lighting(data, geom, init=crude.lighting)
    info.update(sun_std_deg=fit.sun_std_deg, residual_rms=fit.residual_rms, inlier_fraction=fit.inlier_fraction,
                n_sunlit=fit.n_sunlit, solver_result=fit.result, steps=fit.steps, starts=fit.starts,
                hidden_points=0 if data.indirect is None else data.indirect.num_hidden)
    return fit.lighting, info


def evaluate_bundle(bundle: str, conditions, seed=0, sun_samples=64, fits=DEFAULT_FITS, margin=0,
                    face_margin=0, log=print) -> list[dict]:
    from ..bake import BakeOptions, bake
    from ..io import read_image
    from ..metrics import psnr_srgb
    from ..pipeline import geometry_of
    from ..raster import rasterize
    from ..relight import Relighter
    from ..scene import load_lighting, load_scene

    scene = load_scene(os.path.join(bundle, "scene.yaml"))
    geom = geometry_of(scene)
    gb = rasterize(geom, scene.camera)
    valid = np.asarray(gb.valid)
    targets = {os.path.splitext(os.path.basename(p))[0]: load_lighting(p)
               for p in sorted(glob.glob(os.path.join(bundle, "targets", "*.yaml")))}
    targets = {k: t for k, t in targets.items() if os.path.exists(os.path.join(bundle, "gt", f"{k}.exr"))}
    gts = {k: read_image(os.path.join(bundle, "gt", f"{k}.exr")) for k in targets}
    true = scene.lighting
    opts = BakeOptions(sun_samples=sun_samples)

    def relight_psnr(photo, original):
        if not targets:
            return {}
        r = Relighter.build(photo, gb, geom, bake(gb, geom, original, opts))
        return {k: psnr_srgb(np.asarray(r(t)), gts[k], valid) for k, t in targets.items()}

    rows = []
    rng = np.random.default_rng(seed)
    methods = [("crude", "crude", {})] + [(f["name"], "fit", f) for f in fits]
    for cond in conditions:
        photo = degrade(scene.photo, cond, rng)
        sc = dataclasses.replace(scene, photo=photo)
        row = {"bundle": bundle, "condition": cond["name"], "psnr_true": relight_psnr(photo, true),
               "true": {"ambient": np.asarray(true.ambient).tolist(),
                        "sun_rgb": np.asarray(true.sun_irradiance[0]).tolist()}, "methods": {}}
        for name, method, spec in methods:
            if "conditions" in spec and cond["name"] not in spec["conditions"]:
                continue
            indirect = spec.get("indirect", "scene")
            t0 = time.perf_counter()
            try:
                lt, info = estimate(sc, gb, geom, method, indirect, spec.get("margin", margin),
                                    spec.get("face_margin", face_margin))
            except Exception as e:  # reported, not hidden: a failed estimate is a result here
                row["methods"][name] = {"error": f"{type(e).__name__}: {e}"}
                continue
            wall = time.perf_counter() - t0
            amb, sun = np.asarray(lt.ambient), np.asarray(lt.sun_irradiance[0])
            row["methods"][name] = {
                "indirect": indirect if method == "fit" else None, "wall_s": wall,
                "sun_error_deg": angle_deg(lt.sun_direction[0], true.sun_direction[0]),
                "ambient": amb.tolist(), "sun_rgb": sun.tolist(),
                "ambient_rel_error": float(np.mean(np.abs(amb / np.asarray(true.ambient) - 1))),
                "sun_rgb_rel_error": float(np.mean(np.abs(sun / np.asarray(true.sun_irradiance[0]) - 1))),
                "psnr": relight_psnr(photo, lt), "info": info}
        log(json.dumps({k: row[k] for k in ("bundle", "condition")} | {
            m: {k: v[k] for k in ("sun_error_deg", "wall_s") if k in v} for m, v in row["methods"].items()}))
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------------
# variants: bundles re-rendered with one thing changed


def _builder(name: str, width: int, height: int):
    if name == "demo":
        script = os.path.join(_ROOT, "experiments", "make_demo_scene.py")
        if not os.path.isfile(script):  # the demo's builder is a script of the checkout, not of the package
            raise ValueError(f"the 'demo' builder needs a checkout of relightjax ({script} is missing)")
        spec = importlib.util.spec_from_file_location("make_demo_scene", script)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod.demo_scene(width, height)
    if name == "validation":
        from . import scenes

        return scenes.courtyard(width, height, gnomon_card=True, overcast=False)
    raise ValueError(f"unknown builder {name!r} (expected 'demo' or 'validation')")


def render_variant(spec: dict, out_dir: str, log=print) -> str:
    """Render the bundle of a variant (cached: reused when its ``reference.json`` records the same
    spec). Keys: ``name``, ``builder`` ('demo'|'validation'), optional ``card_size`` (metres, the
    sundial card's side; 0.3 in the builders), ``max_depth`` (Mitsuba's path depth; 2 = direct
    light only), ``spp`` (256), ``targets`` (render the targets' ground truths, default true),
    ``width``/``height`` (640x480)."""
    from . import mitsuba as rm
    from . import shapes

    path = os.path.join(out_dir, spec["name"])
    ref = os.path.join(path, "reference.json")
    if os.path.exists(ref):
        with open(ref) as f:
            if json.load(f).get("variant_spec") == spec:
                return path
    desc = _builder(spec["builder"], int(spec.get("width", 640)), int(spec.get("height", 480)))
    if "card_size" in spec:
        parts = []
        for p in desc.parts:
            if p.name == "card":
                V = np.asarray(p.mesh.vertices)
                x, y = (V[:, :2].min(0) + V[:, :2].max(0)) / 2
                p = dataclasses.replace(p, mesh=shapes.calibration_card_gnomon(float(x), float(y),
                                                                               size=float(spec["card_size"])))
            parts.append(p)
        desc = dataclasses.replace(desc, parts=parts)
    if not spec.get("targets", True):
        desc = dataclasses.replace(desc, targets={})
    log(f"rendering variant {spec['name']} -> {path}")
    rm.write_bundle(desc, path, spp=int(spec.get("spp", 256)), max_depth=int(spec.get("max_depth", 6)),
                    white_renders=False, gt_half=True, photo_half=True, extra={"variant_spec": spec}, log=log)
    return path


# ---------------------------------------------------------------------------------------------
# report


def _f(v, fmt="{:.2f}"):
    return fmt.format(v) if v is not None else "-"


def markdown(rows) -> str:
    names = []
    for r in rows:
        names += [m for m in r["methods"] if m not in names]
    out = ["### Sun direction, RGB and time", "",
           "| bundle | condition | method | sun err | ambient | sun RGB | ambient err | sun RGB err | time |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        b = os.path.basename(r["bundle"].rstrip("/"))
        t = r["true"]
        out.append(f"| {b} | {r['condition']} | true | - | {_rgb(t['ambient'])} | {_rgb(t['sun_rgb'])} | - | - | - |")
        for m in names:
            v = r["methods"].get(m)
            if v is None:
                continue
            if "error" in v:
                out.append(f"| {b} | {r['condition']} | {m} | {v['error'][:60]} | | | | | |")
                continue
            out.append(f"| {b} | {r['condition']} | {m} | {v['sun_error_deg']:.2f}° | {_rgb(v['ambient'])} | "
                       f"{_rgb(v['sun_rgb'])} | {100 * v['ambient_rel_error']:.1f}% | "
                       f"{100 * v['sun_rgb_rel_error']:.1f}% | {v['wall_s']:.1f} s |")
    out += ["", "### Relighting PSNR (dB, sRGB, geometry pixels) against Mitsuba's render", "",
            "| bundle | condition | target | true | " + " | ".join(names) + " |",
            "|---|---|---|---|" + "---|" * len(names)]
    for r in rows:
        b = os.path.basename(r["bundle"].rstrip("/"))
        for t, p_true in r["psnr_true"].items():
            cells = [_f(r["methods"].get(m, {}).get("psnr", {}).get(t)) for m in names]
            out.append(f"| {b} | {r['condition']} | {t} | {p_true:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


BEGIN, END = "<!-- BEGIN GENERATED (experiments/crude_vs_fitted.py) -->", "<!-- END GENERATED -->"


def write_report(path: str, md: str) -> None:
    """Write ``md`` into ``path`` between the BEGIN/END markers (the text around them is kept;
    appended at the end when the file has none)."""
    write_section(path, md, BEGIN, END)


def _rgb(v):
    return "(" + ", ".join(f"{x:.3f}" for x in v) + ")"


def report_markdown(rows, fits, margin: int, face_margin: int, seconds: float, command: str) -> str:
    """The report: how it was made, the methods, then :func:`markdown`'s tables."""
    return (f"Regenerate: `{command}` ({seconds:.0f} s on the machine that wrote this). Sun errors in degrees "
            "against the lighting Mitsuba rendered with; ambient and sun RGB as docs/formats.md irradiances, with their "
            "mean relative errors; time: the whole estimate (gather of the indirect light, crude start, fit). PSNR "
            "of relighting each target with the true, crude and fitted original lighting. Methods: "
            + "; ".join(f"`{f['name']}`: fit, indirect light `{f.get('indirect', 'scene')}`"
                        + "".join(f", {k} {f[k]}" for k in ("margin", "face_margin", "conditions") if k in f)
                        for f in fits)
            + f"; card pixels dropped within {margin} px of the card's outline and {face_margin} px of its "
            "faces' creases.\n\n" + markdown(rows))
