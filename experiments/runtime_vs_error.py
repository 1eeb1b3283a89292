"""Run time against error: relighting error against Mitsuba ground truth versus what it costs.

    python experiments/runtime_vs_error.py               # configs/runtime_vs_error.yaml (~10 min, 2 cores)
    python experiments/runtime_vs_error.py --small       # the config's tiny CI version (< 1 min)
    python experiments/runtime_vs_error.py --from-json   # redo figure and docs section from the JSON

Over the reference scenes of :mod:`relightjax.reference.scenes` (their Mitsuba bundles are reused
from ``experiments/accuracy.py``'s ``outputs/accuracy/`` when the render settings match, else
rendered once into ``out_dir`` and reused from then on), one knob at a time is moved away from a
baseline (per pixel, full resolution, hard sun in the frame, constant ambient):

- ``bake_sun_samples``: sun-disc samples of the bake of ``I_o`` (soft original shadows);
- ``per_vertex``: the paper's per-vertex ratio (:mod:`relightjax.vertex`) at several
  ``(min_level, max_level)`` subdivision levels, instead of per pixel;
- ``resolution``: the image made at 1/k of the size (k an integer): the photo box-averaged k x k,
  the camera's K scaled so each coarse pixel covers exactly its k x k fine ones;
- ``ratio_upsampled``: the G-buffer, bake and ratio at 1/k, the ratio upsampled bilinearly in the
  frame and applied to the full-resolution photo (the per-vertex idea in image space);
- ``frame_soft_sun``: the new sun drawn soft in the frame (K disc samples) instead of hard;
- ``bake_sky_samples``: sky occlusion in the bake (N directions) instead of the constant ambient.

Every point has a *bake time* (offline, once per photo: geometry, G-buffer, bake and Relighter
build for per pixel; geometry, G-buffer and the per-vertex build for per vertex) and a *per-frame
time* (one call per target to compile, then the median of ``frames`` calls, each ending with
``jax.block_until_ready``; the point's frame time is the mean over the scene's targets of the
per-target medians). The error is the sRGB RMSE (and PSNR) over the full-resolution pixels that
see geometry, pooled over the scene's targets, against the full-resolution ground truth (an image
made at 1/k is upsampled bilinearly first; its error at its own size, against the ground truth
box-averaged k x k, is kept too). Writes the JSON, the figure (error vs time, log time, Pareto
fronts) and the section of ``docs/performance.md`` between its ``runtime-vs-error`` markers.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import functools
import json
import math
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
try:
    import relightjax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))

BEGIN, END = "<!-- runtime-vs-error:begin -->", "<!-- runtime-vs-error:end -->"
FAMILIES = ("bake_sun_samples", "per_vertex", "resolution", "ratio_upsampled", "frame_soft_sun",
            "bake_sky_samples")
FAMILY_LABEL = {"baseline": "baseline (per pixel)", "bake_sun_samples": "bake sun samples",
                "per_vertex": "per vertex (levels)", "resolution": "image at lower resolution (scale)",
                "ratio_upsampled": "ratio at lower resolution, upsampled (scale)",
                "frame_soft_sun": "soft sun in the frame (samples)", "bake_sky_samples": "bake sky samples"}
MARKERS = {"baseline": "*", "bake_sun_samples": "o", "per_vertex": "s", "resolution": "^", "ratio_upsampled": "P",
           "frame_soft_sun": "D", "bake_sky_samples": "v"}

DEFAULTS = {
    # Mitsuba bundles (relightjax.reference.accuracy): the same settings as configs/accuracy.yaml
    # make the bundles of outputs/accuracy/ reusable in place
    "render": {"resolution": [640, 480], "spp": 256, "white_spp": 64, "aux_spp": 64, "max_depth": -1, "seed": 0,
               "noise_seed": 1, "variant": None, "direct_world": True},
    "reuse_dirs": ["outputs/accuracy"],
    "out_dir": "outputs/runtime_vs_error",
    "json": "docs/performance_runtime_vs_error.json",
    "figure": "docs/performance_runtime_vs_error.png",
    "markdown": "docs/performance.md",
    "frames": 5,
    "frame_budget_s": 10.0,      # stop timing a target's frames after this much (at least 2 frames)
    "bake_repeat_max_s": 15.0,   # bakes quicker than this cold are run again and timed warm
    "base": {"sun_samples": 64, "sky_samples": 0, "seed": 0},
    "grid": {"bake_sun_samples": [1, 4, 16, 64, 256], "per_vertex": [[2, 4], [3, 5], [4, 6]],
             "vertex_tol": 0.05, "vertex_sun_samples": None, "resolution": [0.25, 0.5, 1.0],
             "ratio_upsampled": [0.25, 0.5],
             "frame_soft_sun": [4, 16], "bake_sky_samples": [16, 64]},
    "scenes": {"courtyard": {}, "clutter": {}},
    "small": {},
}
_SCENE_KEYS = {"family", "options", "base", "grid", "frames", "bake_repeat_max_s", "frame_budget_s"}


def _merge(base: dict, over: dict, where: str, open_keys=("scenes", "small", "options")) -> dict:
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if k not in base:
            raise KeyError(f"{where}: unknown key {k!r} (expected one of {sorted(base)})")
        out[k] = (_merge(base[k], v, f"{where}.{k}") if isinstance(base[k], dict) and k not in open_keys
                  else copy.deepcopy(v))
    return out


def load_config(path=None, small: bool = False, overrides: dict | None = None) -> dict:
    """Defaults, the YAML file, its ``small`` block (with ``small``), then ``overrides``."""
    cfg = copy.deepcopy(DEFAULTS)
    if path is not None:
        with open(path) as f:
            cfg = _merge(cfg, yaml.safe_load(f) or {}, os.fspath(path))
    if small:
        cfg = _merge(cfg, cfg["small"] or {}, "small")
    cfg = _merge(cfg, overrides or {}, "overrides")
    for name, sc in (cfg["scenes"] or {}).items():
        extra = set(sc or {}) - _SCENE_KEYS
        if extra:
            raise KeyError(f"scenes.{name}: unknown keys {sorted(extra)} (expected {sorted(_SCENE_KEYS)})")
    return cfg


def scene_settings(cfg: dict, name: str) -> dict:
    sc = dict(cfg["scenes"][name] or {})
    return {"family": sc.get("family", name), "options": dict(sc.get("options") or {}),
            "base": _merge(cfg["base"], sc.get("base") or {}, f"scenes.{name}.base"),
            "grid": _merge(cfg["grid"], sc.get("grid") or {}, f"scenes.{name}.grid"),
            "frames": int(sc.get("frames", cfg["frames"])),
            "bake_repeat_max_s": float(sc.get("bake_repeat_max_s", cfg["bake_repeat_max_s"])),
            "frame_budget_s": float(sc.get("frame_budget_s", cfg["frame_budget_s"]))}


# ----------------------------------------------------------------------------------------------
# ground truth: the accuracy experiment's bundles
# ----------------------------------------------------------------------------------------------

def find_bundle(name: str, s: dict, cfg: dict, log=print) -> dict:
    """A complete bundle with this scene's fingerprint: first one of ``reuse_dirs`` (used in
    place, never modified), else ``out_dir/bundles`` (rendered there when missing or stale)."""
    from relightjax.reference import accuracy as acc
    from relightjax.reference import scenes as families

    rs = dict(cfg["render"], family=s["family"], options=s["options"])
    W, H = rs["resolution"]
    desc = families.build(s["family"], int(W), int(H), **s["options"])
    fp = acc._fingerprint(desc, rs)
    for d in cfg["reuse_dirs"] or []:
        b = os.path.join(d, name)
        try:
            with open(os.path.join(b, "reference.json")) as f:
                ref = json.load(f)
        except (OSError, ValueError):
            continue
        if (ref.get("accuracy", {}).get("fingerprint") == fp
                and all(os.path.isfile(os.path.join(b, p)) for p in acc._bundle_files(desc, rs))):
            if log:
                log(f"[{name}] ground truth: reusing {b}")
            return {"dir": b, "reused": True, "render_s": 0.0, "variant": ref.get("variant")}
    out = acc.ensure_bundle(name, rs, os.path.join(cfg["out_dir"], "bundles"), log=log)
    return {"dir": out["dir"], "reused": out["reused"], "render_s": out["seconds"],
            "variant": out["reference"].get("variant")}


def box_down(x, k: int) -> np.ndarray:
    """Mean over ``k x k`` pixel blocks (the image at 1/k resolution, pixels box-filtered)."""
    x = np.asarray(x, np.float32)
    if k == 1:
        return x
    H, W = x.shape[0] // k, x.shape[1] // k
    return x[:H * k, :W * k].reshape(H, k, W, k, *x.shape[2:]).mean((1, 3))


def scaled_scene(scene, k: int):
    """``scene`` at 1/k resolution: K scaled so coarse pixel ``j`` covers fine pixels ``k j ..
    k j + k - 1`` exactly (``c' = (c - (k - 1)/2) / k``), the photo box-averaged."""
    if k == 1:
        return scene
    cam = scene.camera
    if cam.width % k or cam.height % k:
        raise ValueError(f"resolution scale 1/{k} does not divide {cam.width}x{cam.height}")
    K = np.array(cam.K, np.float64)
    K[:2, :] /= k
    K[0, 2] = (cam.K[0, 2] - (k - 1) / 2) / k
    K[1, 2] = (cam.K[1, 2] - (k - 1) / 2) / k
    camera = dataclasses.replace(cam, K=K, width=cam.width // k, height=cam.height // k)
    inval = box_down(np.asarray(scene.photo_invalid, np.float32), k) > 0
    return dataclasses.replace(scene, camera=camera, photo=box_down(scene.photo, k), photo_invalid=inval)


def _srgb(img) -> np.ndarray:
    from relightjax.io import linear_to_srgb

    return np.clip(linear_to_srgb(np.clip(np.nan_to_num(np.asarray(img, np.float32)), 0, 1)), 0, 1).astype(np.float64)


def errors(img, gt, valid) -> dict:
    """sRGB MSE / RMSE / PSNR (as :func:`relightjax.metrics.psnr_srgb`) and linear RMSE, over ``valid``."""
    from relightjax.metrics import psnr_srgb, rel_l1

    m = np.asarray(valid, bool)
    img = np.nan_to_num(np.asarray(img, np.float32))
    mse = float(np.mean((_srgb(img)[m] - _srgb(gt)[m]) ** 2))
    lin = float(np.sqrt(np.mean((img[m].astype(np.float64) - np.asarray(gt, np.float64)[m]) ** 2)))
    return {"mse": mse, "rmse": math.sqrt(mse), "psnr": psnr_srgb(img, gt, m), "rmse_linear": lin,
            "rel_l1": rel_l1(img, gt, m)}


# ----------------------------------------------------------------------------------------------
# timing
# ----------------------------------------------------------------------------------------------

def _block(x):
    return jax.block_until_ready(x)


def time_frames(fn, n: int, budget_s: float = math.inf):
    """One call (compile; its result is returned), then ``n`` timed calls, or fewer (at least 2)
    once the timed calls have taken ``budget_s``."""
    t0 = time.perf_counter()
    out = _block(fn())
    compile_s = time.perf_counter() - t0
    ts = []
    for i in range(max(int(n), 1)):
        if i >= 2 and sum(ts) > budget_s:
            break
        t0 = time.perf_counter()
        _block(fn())
        ts.append(time.perf_counter() - t0)
    ts = np.asarray(ts) * 1e3
    return np.asarray(out), {"compile_s": compile_s, "median_ms": float(np.median(ts)), "min_ms": float(ts.min()),
                             "max_ms": float(ts.max()), "n": int(ts.size)}


def _soft_sun_scan(surf, dirs, geom):
    """Mean of :func:`~relightjax.irradiance.sun_term` over ``dirs (K, 3)``, accumulated by
    ``lax.scan``. The same value as the bake's ``soft_sun_term`` (``lax.map``, then a mean), about
    twice as fast per sample here: ``lax.map`` stacks the K maps before averaging."""
    import jax.numpy as jnp

    from relightjax.irradiance import sun_term

    acc, _ = jax.lax.scan(lambda a, w: (a + sun_term(surf, w, geom), None), jnp.zeros(surf.size, jnp.float32), dirs)
    return acc / dirs.shape[0]


@functools.partial(jax.jit, static_argnames=("reuse",))
def _soft_frame_core(r, lighting, dirs, reuse):
    import jax.numpy as jnp

    from relightjax.bake import to_internal_points
    from relightjax.irradiance import combine, point_term

    H, W = r.shape
    s = r.surf
    st = [r.sun_terms_o[k] if k >= 0 else _soft_sun_scan(s, dirs[i], r.geom) for i, k in enumerate(reuse)]
    pt = [point_term(s, to_internal_points(r.geom, lighting.point_position[j]), r.geom)
          for j in range(lighting.num_points)]
    N = s.size
    st = jnp.stack(st) if st else jnp.zeros((0, N), jnp.float32)
    pt = jnp.stack(pt) if pt else jnp.zeros((0, N), jnp.float32)
    Ir = combine(lighting.ambient, r.sky, lighting.sun_irradiance, st, lighting.point_intensity, pt)
    relit = jnp.where(s.valid[None, :], r.albedo * Ir, r.photo)
    return jnp.moveaxis(relit.reshape(3, H, W), 0, -1)


def _up_axis(x, k: int, axis: int):
    """Bilinear upsampling by the integer ``k`` along ``axis`` with half-pixel centres and
    clamped edges (``cv2.INTER_LINEAR``'s result), from static slices that XLA fuses: fine sample
    ``m`` of coarse pixel ``j`` sits at ``j + (m + 1/2)/k - 1/2``. About twice as fast as
    ``jax.image.resize`` here."""
    import jax.numpy as jnp

    n = x.shape[axis]
    sl = lambda a, i, j: jax.lax.slice_in_dim(a, i, j, axis=axis)
    xp = jnp.concatenate([sl(x, 0, 1), x, sl(x, n - 1, n)], axis)
    outs = []
    for m in range(k):
        pos = (m + 0.5) / k - 0.5
        lo = math.floor(pos)
        w = pos - lo
        outs.append(sl(xp, 1 + lo, 1 + lo + n) * (1 - w) + sl(xp, 2 + lo, 2 + lo + n) * w)
    shape = list(x.shape)
    shape[axis] = n * k
    return jnp.stack(outs, axis + 1).reshape(shape)


@jax.jit
def _ratio_up_core(r, lighting, photo):
    _, aux = r(lighting, return_aux=True)
    ratio = aux["ratio"]
    ky, kx = photo.shape[0] // ratio.shape[0], photo.shape[1] // ratio.shape[1]
    return photo * _up_axis(_up_axis(ratio, ky, 0), kx, 1)


def ratio_upsampled_frame(r, lighting, photo_full):
    """The ratio ``(I_r + d) / (I_o + d)`` of a Relighter built at a lower resolution, upsampled
    bilinearly (half-pixel centres: the same pixel grid as :func:`scaled_scene`) and applied to
    the full-resolution photo: the paper's per-vertex idea (a coarse ratio, interpolated) in
    image space. The ratio is 1 on background pixels, so the background keeps the photo."""
    return _ratio_up_core(r, lighting, photo_full)


def upsample(img, shape) -> np.ndarray:
    """Bilinear resize of ``img`` to ``shape (H, W)`` with half-pixel centres (for the error
    of a lower-resolution image against the full-resolution ground truth)."""
    import cv2

    img = np.asarray(img, np.float32)
    if img.shape[:2] == tuple(shape):
        return img
    return cv2.resize(img, (int(shape[1]), int(shape[0])), interpolation=cv2.INTER_LINEAR)


def soft_frame(r, lighting, samples: int, seed: int = 0):
    """A frame like ``r(lighting)`` with every new sun drawn soft: ``samples`` stratified
    directions over its disc (:func:`~relightjax.irradiance.sun_cone_samples`, drawn per frame on
    the host, included in the frame's time); a sun equal to a baked one reuses its baked term."""
    from relightjax.irradiance import sun_cone_samples

    do, ao = np.asarray(r.sun_direction_o), np.asarray(r.sun_diameter_o)
    ld, la = np.asarray(lighting.sun_direction), np.asarray(lighting.sun_angular_diameter_deg)
    dirs, reuse = [], []
    for i in range(ld.shape[0]):
        same = np.flatnonzero(np.all(do == ld[i], -1) & (ao == la[i])) if len(do) else []
        reuse.append(int(same[0]) if len(same) else -1)
        dirs.append(np.zeros((samples, 3), np.float32) if len(same)
                    else sun_cone_samples(ld[i], float(la[i]), samples, seed + 1000 + i))
    dirs = np.stack(dirs) if dirs else np.zeros((0, samples, 3), np.float32)
    return _soft_frame_core(r, lighting, dirs, tuple(reuse))


# ----------------------------------------------------------------------------------------------
# the grid
# ----------------------------------------------------------------------------------------------

def point_specs(s: dict) -> list:
    """``[(family, knob, config)]``: the baseline, then one knob at a time."""
    b, g = s["base"], s["grid"]
    base = {"method": "pixel", "scale": 1.0, "sun_samples": int(b["sun_samples"]), "sky_samples": int(b["sky_samples"]),
            "frame_sun_samples": 1, "levels": None}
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
    return specs


def point_key(c: dict) -> str:
    if c["method"] == "vertex":
        return f"vertex L{c['levels'][0]}-{c['levels'][1]} S{c['sun_samples']}"
    return (f"{'ratio-up' if c['method'] == 'ratio_up' else 'pixel'} x{c['scale']:g} S{c['sun_samples']} sky{c['sky_samples']} "
            + ("hard" if c["frame_sun_samples"] <= 1 else f"soft{c['frame_sun_samples']}"))


def _label(family, knob, c) -> str:
    if family == "baseline":
        return "baseline"
    if family == "per_vertex":
        return f"per vertex, levels {knob[0]}-{knob[1]}"
    return {"bake_sun_samples": f"bake {knob} sun samples", "resolution": f"image at x{knob:g}",
            "ratio_upsampled": f"ratio at x{knob:g}, upsampled",
            "frame_soft_sun": f"soft sun in the frame, {knob} samples",
            "bake_sky_samples": f"bake {knob} sky samples"}[family]


def _applicable(family, knob, desc_suns: int) -> bool:
    return not (family in ("bake_sun_samples", "frame_soft_sun") and desc_suns == 0)


def evaluate_scene(name: str, bundle_dir: str, s: dict, cfg: dict, log=print) -> list:
    """Every point of the scene's grid: bake, frames, errors. Returns the point records."""
    from relightjax.bake import BakeOptions
    from relightjax.pipeline import geometry_of, prepare
    from relightjax.raster import rasterize
    from relightjax.reference.accuracy import _read
    from relightjax.scene import load_lighting, load_scene
    from relightjax.vertex import build_vertex_relighter

    d = bundle_dir
    scene = load_scene(os.path.join(d, "scene.yaml"))
    with open(os.path.join(d, "reference.json")) as f:
        targets = list(json.load(f)["targets"])
    lightings = {t: load_lighting(os.path.join(d, "targets", f"{t}.yaml")) for t in targets}
    gts = {t: _read(os.path.join(d, "gt", f"{t}.exr")) for t in targets}
    n_suns = scene.lighting.num_suns
    frames = s["frames"]
    repeat_max = s["bake_repeat_max_s"]
    noise_path = os.path.join(d, "aux", f"photo_seed{cfg['render']['noise_seed']}.exr")
    noise = _read(noise_path) if os.path.isfile(noise_path) else None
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

    def get_prep(k, S, sky):
        key = (k, S, sky)
        if key not in preps:
            sc = scaled_scene(scene, k)
            if k not in warmed:
                # compile the G-buffer, the 1-sample bake and the Relighter build at this size
                # first (untimed), so the timed bakes pay only what their own options compile
                warmed.add(k)
                _block(prepare(sc, options=BakeOptions(sun_samples=1, sky_samples=0), interreflection="off").relighter.albedo)

            def run():
                p = prepare(sc, options=BakeOptions(sun_samples=S, sky_samples=sky, seed=int(s["base"]["seed"])), interreflection="off")
                _block((p.relighter.albedo, p.relighter.sun_terms_o, p.relighter.sky))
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
            sc, prep, bt = get_prep(k, c["sun_samples"], c["sky_samples"])
            r, valid = prep.relighter, np.asarray(prep.gbuffer.valid)
            if c["frame_sun_samples"] <= 1:
                frame = lambda lt, r=r: r(lt)
            else:
                frame = lambda lt, r=r, n=c["frame_sun_samples"]: soft_frame(r, lt, n, int(s["base"]["seed"]))
            width, height, verts = sc.camera.width, sc.camera.height, None
            n_samples = width * height
            fkey = ("pixel", k, c["frame_sun_samples"])
        else:
            _, prep, _ = get_prep(1, int(s["base"]["sun_samples"]), int(s["base"]["sky_samples"]))
            lo, hi = c["levels"]
            opts = BakeOptions(sun_samples=c["sun_samples"], sky_samples=c["sky_samples"], seed=int(s["base"]["seed"]))

            def run(opts=opts, lo=lo, hi=hi):
                geom = geometry_of(scene)
                gb = rasterize(geom, scene.camera)
                vr = build_vertex_relighter(scene.photo, gb, geom, scene.camera, scene.lighting, opts, min_level=lo,
                                            max_level=hi, tol=float(s["grid"]["vertex_tol"]))
                _block((vr.inner.albedo, vr.vertex, vr.weight))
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
                imgs[t] = np.asarray(_block(frame(lt)))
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


# ----------------------------------------------------------------------------------------------
# Pareto fronts
# ----------------------------------------------------------------------------------------------

def pareto_front(points: list, xkey: str, ykey: str = "rmse") -> list:
    """Indices of the points no other point dominates (``x <= and y <=``, one strictly), by x."""
    idx = []
    for i, p in enumerate(points):
        dominated = any((q[xkey] <= p[xkey] and q[ykey] <= p[ykey]) and (q[xkey] < p[xkey] or q[ykey] < p[ykey])
                        for j, q in enumerate(points) if j != i)
        if not dominated:
            idx.append(i)
    return sorted(idx, key=lambda i: (points[i][xkey], points[i][ykey]))


def add_fronts(report: dict) -> None:
    report["pareto"] = {}
    for name in report["scenes"]:
        pts = [p for p in report["points"] if p["scene"] == name]
        fr = {ax: [pts[i]["key"] for i in pareto_front(pts, x)] for ax, x in (("frame", "frame_ms"), ("bake", "bake_s"))}
        report["pareto"][name] = fr
        for p in pts:
            p["pareto_frame"] = p["key"] in fr["frame"]
            p["pareto_bake"] = p["key"] in fr["bake"]


# ----------------------------------------------------------------------------------------------
# figure and Markdown
# ----------------------------------------------------------------------------------------------

def _knob_sort(family, knob):
    return knob[1] * 100 + knob[0] if family == "per_vertex" else knob


def figure(report: dict, path) -> None:
    """One column per scene; rows: error vs per-frame time, error vs bake time (log time)."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(report["scenes"])
    fig, axes = plt.subplots(2, len(scenes), figsize=(5.4 * max(len(scenes), 2), 9.0), squeeze=False)
    colors = {f: c for f, c in zip(("baseline",) + FAMILIES, plt.cm.tab10.colors)}
    for j, name in enumerate(scenes):
        pts = [p for p in report["points"] if p["scene"] == name]
        base = next(p for p in pts if "baseline" in p["families"])
        for i, (x, ax_name, title) in enumerate((("frame_ms", "frame", "per-frame time (ms)"),
                                                 ("bake_s", "bake", "bake time, offline (s)"))):
            ax = axes[i, j]
            for fam in FAMILIES:
                fp = sorted([p for p in pts if fam in p["families"]], key=lambda p: _knob_sort(fam, p["knobs"][fam]))
                if not fp:
                    continue
                line = fp if fam == "per_vertex" else sorted(fp + ([base] if base not in fp else []),
                                                            key=lambda p: p[x])
                ax.plot([p[x] for p in line], [p["rmse"] for p in line], "-", color=colors[fam], alpha=0.35, lw=1)
                ax.scatter([p[x] for p in fp], [p["rmse"] for p in fp], marker=MARKERS[fam], color=colors[fam],
                           s=36, label=FAMILY_LABEL[fam], zorder=3)
                for p in fp:
                    kn = p["knobs"][fam]
                    ax.annotate(f"{kn[0]}-{kn[1]}" if fam == "per_vertex" else f"{kn:g}", (p[x], p["rmse"]),
                                textcoords="offset points", xytext=(4, 3), fontsize=7, color=colors[fam])
            ax.scatter([base[x]], [base["rmse"]], marker="*", s=140, color="k", label=FAMILY_LABEL["baseline"],
                       zorder=4)
            front = [p for p in pts if p["key"] in report["pareto"][name][ax_name]]
            front.sort(key=lambda p: p[x])
            fx, fy = [p[x] for p in front], [p["rmse"] for p in front]
            ax.step(fx + [max(p[x] for p in pts) * 1.5], fy + [fy[-1]], where="post", color="crimson", lw=1.6,
                    alpha=0.8, label="Pareto front", zorder=2)
            ax.scatter(fx, fy, s=150, facecolors="none", edgecolors="crimson", lw=1.6, zorder=5)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%.3f"))
            ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%.3f"))
            ax.tick_params(axis="y", which="minor", labelsize=7)
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xlabel(title)
            ax.set_ylabel("sRGB RMSE over geometry pixels (all targets; log)")
            ax.grid(True, which="both", alpha=0.25)
            sec = ax.secondary_yaxis("right", functions=(lambda r: -20 * np.log10(np.maximum(r, 1e-6)),
                                                         lambda p: 10 ** (-p / 20)))
            sec.set_ylabel("PSNR (dB)")
            sec.yaxis.set_major_locator(matplotlib.ticker.MultipleLocator(1.0))
            sec.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%.0f"))
            sec.yaxis.set_minor_locator(matplotlib.ticker.NullLocator())
            tri = pts[0]["triangles"]
            ax.set_title(f"{name} ({tri:,} triangles): error vs {ax_name} time", fontsize=10)
    handles = {}
    for ax in axes.flat:  # every family present in any panel, once
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _fmt_bake(p) -> str:
    return f"{p['bake_s']:.3g}" + ("" if p["bake_warm_measured"] else " (c)")


def _nf(p) -> str:
    """PSNR at the point's own size (and that size's noise floor), for lower resolutions."""
    if p.get("psnr_native") is None:
        return "-"
    f = p.get("noise_floor_psnr_native")
    return f"{p['psnr_native']:.2f}" + ("" if f is None else f" ({f:.1f})")


def _row(p, front_marks=True) -> str:
    marks = ""
    if front_marks:
        marks = " | " + ("F" if p.get("pareto_frame") else "") + ("B" if p.get("pareto_bake") else "")
    fam = ", ".join(p["families"])
    shared = " (s)" if p["frame_timing_shared_with"] else ""
    verts = f", {p['vertices']:,} vertices" if p["vertices"] else ""
    return (f"| {p['scene']} | {p['label']}{verts} | {fam} | {p['width']}x{p['height']} | {_fmt_bake(p)} "
            f"| {p['bake_cold_s']:.1f} | {p['frame_ms']:.2f}{shared} | {p['frame_ms_min']:.2f} | {p['rmse']:.4f} "
            f"| {p['psnr']:.2f} | {_nf(p)}{marks} |")


def summary(report: dict, tol_db: float = 0.25) -> list:
    """A few data-driven lines per scene: the baseline, the cheapest frame within ``tol_db`` of
    it, the best error and what it costs."""
    L = []
    for name in report["scenes"]:
        pts = [p for p in report["points"] if p["scene"] == name]
        b = next(p for p in pts if "baseline" in p["families"])
        near = min((p for p in pts if p["psnr"] >= b["psnr"] - tol_db), key=lambda p: p["frame_ms"])
        best = max(pts, key=lambda p: p["psnr"])
        worst = min(pts, key=lambda p: p["psnr"])
        L.append(f"- **{name}**: baseline {b['psnr']:.2f} dB, {b['frame_ms']:.1f} ms a frame, {b['bake_s']:.2g} s "
                 f"bake. Cheapest frame within {tol_db:g} dB of it: {near['label']} ({near['psnr']:.2f} dB, "
                 f"{near['frame_ms']:.1f} ms, {b['frame_ms'] / near['frame_ms']:.1f}x faster). Best: "
                 f"{best['label']} ({best['psnr']:.2f} dB, "
                 f"{best['psnr'] - b['psnr']:+.2f} dB for {best['frame_ms'] / b['frame_ms']:.1f}x the frame time). "
                 f"Worst: {worst['label']} ({worst['psnr'] - b['psnr']:+.2f} dB).")
    L.append("")
    return L


def _repeat_note(report) -> str:
    vals = {n: v.get("bake_repeat_max_s", report["config"]["bake_repeat_max_s"]) for n, v in report["scenes"].items()}
    if len(set(vals.values())) == 1:
        return f"{next(iter(vals.values())):g} s"
    return ", ".join(f"{v:g} s ({n})" for n, v in vals.items())


def markdown(report: dict, fig_rel: str = "performance_runtime_vs_error.png") -> str:
    L = []
    m = report["machine"]
    la = report["load_avg"]
    L.append("## Run time against error (`experiments/runtime_vs_error.py`)")
    L.append("")
    L.append("Regenerated by (settings `configs/runtime_vs_error.yaml`; raw numbers in "
             "`docs/performance_runtime_vs_error.json`):")
    L.append("")
    L.append(f"    {report['command']}")
    L.append("")
    L.append(f"Run {report['started']}, {report['total_s'] / 60:.1f} min wall time on {m['cpu']} "
             f"({m['cpu_count']} cores), jax {m['jax_version']}, float32. Load average (1 min) during the run: "
             f"{la['min']:.1f} to {la['max']:.1f}, median {la['median']:.1f} (sampled before every point); "
             f"5/15-min at the end {la['end'][1]:.1f} / {la['end'][2]:.1f}. The machine was shared: the ratios "
             "within one scene are the numbers to trust. Library: commit "
             f"{(report.get('library') or {}).get('commit')}"
             + (f", with uncommitted changes to {', '.join((report.get('library') or {}).get('modified'))}"
                if (report.get("library") or {}).get("modified") else "") + ".")
    L.append("")
    L.append("Each point moves one knob away from the baseline (per pixel, full resolution, hard sun in the "
             "frame, constant ambient, the scene's bake sun samples); the baseline belongs to every family "
             "whose knob it shares. Columns:")
    L.append("")
    L.append("- **RMSE**, **PSNR**: sRGB RMSE over the full-resolution pixels that see geometry, pooled over "
             "the scene's targets, against Mitsuba's path-traced ground truth at full resolution; PSNR = "
             "-20 log10 RMSE. An image made at a lower resolution is upsampled bilinearly to full "
             "resolution first (one reference for every point). Noise floor of the ground truth (PSNR of a "
             "second render of the photo with another seed against the photo) at full resolution: "
             + ", ".join(f"{n} {v['noise_floor_psnr']:.1f} dB" for n, v in report["scenes"].items()
                         if v.get("noise_floor_psnr") is not None) + ".")
    L.append("- **own size**: for an image made at a lower resolution, its PSNR at its own size, against the "
             "ground truth box-averaged to that size (Mitsuba's pixels are box-filtered, so that is its "
             "render at that size with more samples per pixel), over its own geometry pixels; in brackets "
             "the noise floor at that size, higher because box-averaging removes part of the Monte Carlo "
             "noise. Not comparable with the other points.")
    L.append(f"- **frame**: the mean over the targets of the median of {report['frames_note']} calls after a "
             "compile call, each ending with `block_until_ready`; **frame min** the same with each "
             "target's fastest call. (s): the frame computation is the same as an earlier point's (same "
             "shapes and options; only the baked data differ), so that timing is shared. An image made at a "
             "lower resolution is timed without the upsampling to display it; the upsampled ratio's frame "
             "includes its upsampling and the full-resolution multiply.")
    L.append("- **bake**: offline, once per photo: geometry, G-buffer, bake and Relighter build (per "
             "vertex: geometry, G-buffer and the per-vertex build), timed on a second, warm run. "
             f"(c): the cold run took over {_repeat_note(report)}, so the cold run is given (its own "
             "compilation included). **cold bake**: the first run, compiling what its options need (the "
             "G-buffer, a 1-sample bake and the Relighter build are compiled beforehand at every size, "
             "untimed).")
    L.append("")
    L.append(f"![error vs per-frame and bake time]({fig_rel})")
    L.append("")
    L.extend(summary(report))
    for ax, x, what in (("frame", "frame_ms", "per-frame time"), ("bake", "bake_s", "bake time")):
        L.append(f"### Pareto front: error vs {what}")
        L.append("")
        L.append("| scene | point | families | size | bake (s) | cold bake (s) | frame (ms) | frame min (ms) | RMSE "
                 "| PSNR (dB) | own size: PSNR (floor) |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|")
        for name in report["scenes"]:
            keys = report["pareto"][name][ax]
            pts = {p["key"]: p for p in report["points"] if p["scene"] == name}
            for k in keys:
                L.append(_row(pts[k], front_marks=False))
        L.append("")
    L.append("### All points")
    L.append("")
    L.append("F / B: on the Pareto front of error vs frame time / vs bake time.")
    L.append("")
    L.append("| scene | point | families | size | bake (s) | cold bake (s) | frame (ms) | frame min (ms) | RMSE "
             "| PSNR (dB) | own size: PSNR (floor) | front |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for p in report["points"]:
        L.append(_row(p))
    notes = report.get("notes") or []
    if notes:
        L.append("")
        L.extend(f"- {n}" for n in notes)
    return "\n".join(L)


def write_section(path, body: str) -> None:
    """Replace what lies between the markers of ``path`` (appended at the end when absent), in
    one read-modify-write; the rest of the file is left as it is."""
    text = ""
    if os.path.isfile(path):
        with open(path) as f:
            text = f.read()
    if BEGIN not in text or END not in text:
        text = text.rstrip("\n") + ("\n\n" if text else "") + BEGIN + "\n" + END + "\n"
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    with open(path, "w") as f:
        f.write(head + BEGIN + "\n" + body + "\n" + END + tail)


# ----------------------------------------------------------------------------------------------
# main
# ----------------------------------------------------------------------------------------------

def library_state() -> dict:
    """The checkout's commit and the files of ``relightjax/`` that differ from it (timings depend
    on the library's state; other work lands while this runs)."""
    import subprocess

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, timeout=10,
                                  check=False).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    st = git("status", "--short", "--", "relightjax")  # "XY path": the path from column 3
    return {"commit": git("rev-parse", "--short", "HEAD").strip(), "subject": git("log", "-1", "--format=%s").strip(),
            "modified": [line[3:] for line in st.splitlines() if len(line) > 3]}


def run(cfg: dict, log=print) -> dict:
    from relightjax.bench import machine_info

    t_all = time.perf_counter()
    report = {"config": copy.deepcopy({k: v for k, v in cfg.items() if k != "small"}), "scenes": {},
              "points": [], "started": time.strftime("%Y-%m-%d %H:%M"), "load_start": list(os.getloadavg())}
    for name in cfg["scenes"]:
        s = scene_settings(cfg, name)
        b = find_bundle(name, s, cfg, log=log)
        t0 = time.perf_counter()
        pts = evaluate_scene(name, b["dir"], s, cfg, log=log)
        report["scenes"][name] = {"bundle": os.path.relpath(b["dir"], ROOT) if os.path.isabs(b["dir"]) else b["dir"],
                                  "bundle_reused": b["reused"], "render_s": b["render_s"], "variant": b["variant"],
                                  "evaluate_s": time.perf_counter() - t0, "frames": s["frames"],
                                  "base": s["base"], "grid": s["grid"],
                                  "bake_repeat_max_s": s["bake_repeat_max_s"],
                                  "noise_floor_psnr": pts[0]["noise_floor_psnr"] if pts else None,
                                  "triangles": pts[0]["triangles"] if pts else None}
        report["points"].extend(pts)
    add_fronts(report)
    report["notes"] = [f"{n}: no sun, so no {' / '.join(f'`{f}`' for f in pts[0]['skipped_families'])} points."
                       for n in report["scenes"]
                       for pts in [[p for p in report["points"] if p["scene"] == n]]
                       if pts and pts[0]["skipped_families"]]
    odd = [p for p in report["points"] if p["shadow_samples"] % 2 and p["frame_timing_shared_with"] is None]
    if odd:
        report["notes"].append(
            "Odd shadow-ray sample counts (see 'Odd pixel counts' above: the shadow test is several times "
            "slower on an odd count): "
            + "; ".join(f"{p['scene']} {p['label']} ({p['shadow_samples']:,} samples, {p['frame_ms']:.0f} ms)"
                        for p in odd) + ".")
    report["notes"].append("A soft sun in the frame averages the hard shadow test over K stratified "
                           "directions of the sun's disc with a `lax.scan` (this script's `soft_frame`); the "
                           "bake's `soft_sun_term` does the same with `lax.map`, about twice as slow per "
                           "sample here.")
    loads = [p["load_avg_1m"] for p in report["points"]]
    end = os.getloadavg()
    report["load_avg"] = {"min": float(min(loads + [end[0]])), "max": float(max(loads + [end[0]])),
                          "median": float(np.median(loads + [end[0]])), "end": [round(x, 2) for x in end]}
    report["machine"] = machine_info()
    report["library"] = library_state()
    fr = sorted({v["frames"] for v in report["scenes"].values()})
    report["frames_note"] = " or ".join(map(str, fr))
    report["total_s"] = time.perf_counter() - t_all
    return report


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "runtime_vs_error.yaml"))
    ap.add_argument("--small", action="store_true", help="the config's tiny version (CI): its 'small' block")
    ap.add_argument("--out", help="write the JSON, the figure, a performance.md with the section and any "
                                  "bundle that must be rendered under this folder (default for --small: the "
                                  "small block's out_dir)")
    ap.add_argument("--scenes", nargs="*", help="subset of the config's scenes")
    ap.add_argument("--no-docs", action="store_true", help="do not write the Markdown section")
    ap.add_argument("--from-json", action="store_true", help="only redo the figure and the Markdown section")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    log = lambda msg: print(f"{time.perf_counter() - t0:7.1f}s {msg}", flush=True)
    cfg = load_config(a.config, small=a.small)
    if a.scenes:
        cfg["scenes"] = {k: v for k, v in cfg["scenes"].items() if k in a.scenes}
    for k in ("out_dir", "json", "figure", "markdown"):
        if not Path(cfg[k]).is_absolute():
            cfg[k] = str(ROOT / cfg[k])
    cfg["reuse_dirs"] = [d if Path(d).is_absolute() else str(ROOT / d) for d in cfg["reuse_dirs"] or []]
    out = a.out or (cfg["out_dir"] if a.small else None)
    if out:
        os.makedirs(out, exist_ok=True)
        cfg["out_dir"] = out
        cfg["json"] = os.path.join(out, "runtime_vs_error.json")
        cfg["figure"] = os.path.join(out, "runtime_vs_error.png")
        cfg["markdown"] = os.path.join(out, "performance.md")
    if a.from_json:
        report = json.loads(Path(cfg["json"]).read_text())
    else:
        report = run(cfg, log=log)
        # --no-docs only defers writing the section (to --from-json): not part of the command
        report["command"] = " ".join(["python", "experiments/runtime_vs_error.py"] + [x for x in argv if x != "--no-docs"])
        Path(cfg["json"]).parent.mkdir(parents=True, exist_ok=True)
        Path(cfg["json"]).write_text(json.dumps(report, indent=1, default=float))
        log(f"wrote {cfg['json']}")
    figure(report, cfg["figure"])
    fig_rel = os.path.relpath(cfg["figure"], os.path.dirname(os.path.abspath(cfg["markdown"])))
    body = markdown(report, fig_rel)
    if not a.no_docs:
        write_section(cfg["markdown"], body)
        log(f"wrote {cfg['figure']} and the section of {cfg['markdown']}")
    print(body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
