"""The accuracy experiment: relighting Mitsuba-rendered scene families against Mitsuba's renders.

``experiments/accuracy.py`` is the command line; ``configs/accuracy.yaml`` the settings;
``tests/test_accuracy.py`` runs a tiny version. For every scene family of
:mod:`relightjax.reference.scenes` a bundle is rendered (or reused when its settings and scene
description are unchanged: a fingerprint in ``reference.json``), relit with ``relightjax``
per pixel and per vertex, and compared with the ground truth over the pixels that see geometry.

Methods compared (``photo`` is the original render, ``D`` Mitsuba's direct irradiance of the
lights on an all-white copy, ``sky`` Mitsuba's sky-visibility factor, ``I_a`` the ambient):

- ``ours``: :func:`relightjax.pipeline.prepare` (our rasteriser, shadow rays, bake, relighter);
- ``vertex``: the paper's per-vertex variant (:func:`relightjax.vertex.build_vertex_relighter`);
- ``oracle``: ``photo * (D_r + I_a,r) / (D_o + I_a,o)`` (the ratio of the paper's model with
  Mitsuba's own direct light: what a perfect implementation of constant ambient would give);
- ``oracle_sky``: ``photo * (D_r + I_a,r sky) / (D_o + I_a,o sky)`` (also Mitsuba's sky occlusion);
- ``photo``: the photo itself, unrelit (the floor any relighting must beat).

Metrics: PSNR and SSIM on sRGB (clipped to [0, 1]; SSIM's full map with ``data_range=1,
channel_axis=-1`` averaged over the mask), mean CIEDE2000 (linear sRGB -> XYZ -> Lab, D65),
relative L1 in linear RGB.

Error sources are separated with three extra renders per scene (``aux/``): the original lighting
again with another seed (the Monte Carlo noise floor: two renders of the same image), and the
photo and every target with Mitsuba's ``direct`` integrator (a *direct-only world*, no
interreflection: relighting its photo isolates everything but interreflection); and by where the
squared error lies (shadow edges, geometric edges, low sky visibility, mostly-indirect pixels).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
import shutil
import time

import numpy as np
import yaml

from . import mitsuba as rm
from . import scenes as families

METHODS = ("ours", "oracle", "oracle_sky", "vertex", "photo")

DEFAULTS = {
    "resolution": [640, 480],
    "spp": 256,            # Mitsuba's ldsampler needs a square power of two (16, 64, 256, 1024)
    "white_spp": 256,
    "aux_spp": 256,        # the direct-only renders of aux/ (direct integrator)
    "max_depth": -1,       # unbounded path length (Russian roulette): no missing bounces
    "seed": 0,
    "noise_seed": 1,       # second render of the original lighting, for the noise floor
    "variant": None,       # null: llvm_ad_rgb when it works, else scalar_rgb
    "direct_world": True,  # direct-integrator renders of the photo and the targets (aux/)
    "out_dir": "outputs/accuracy",
    "json": "outputs/accuracy/accuracy.json",
    "markdown": "docs/accuracy.md",
    "figure": "docs/accuracy_errors.png",
    "bake": {"sun_samples": 64, "sky_samples": 0, "seed": 0},
    "vertex": {"enabled": True, "min_level": 2, "max_level": 6, "tol": 0.05, "sun_samples": None},
    # what the ours - oracle gap is made of: ``soft_targets`` bakes each target with the sun's disc
    # (ours draws a new sun's shadow hard), ``supersample`` s bakes s x s sub-pixel samples and
    # takes the ratio of pixel averages (ours samples the pixel centre, Mitsuba the pixel area)
    "diagnostics": {"enabled": False, "supersample": 2, "soft_targets": True, "sun_samples": 16},
    "scenes": {"courtyard": {}, "room": {}, "clutter": {}},
}
_SCENE_KEYS = {"family", "options", "bake", "vertex", "diagnostics", "spp", "white_spp", "aux_spp", "max_depth"}
_RENDER_KEYS = ("resolution", "spp", "white_spp", "aux_spp", "max_depth", "seed", "noise_seed", "variant",
                "direct_world")


def _merge(base: dict, over: dict, where: str) -> dict:
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if k not in base:
            raise KeyError(f"{where}: unknown key {k!r} (expected one of {sorted(base)})")
        out[k] = _merge(base[k], v, f"{where}.{k}") if isinstance(base[k], dict) and k != "scenes" else v
    return out


def load_config(path=None, overrides: dict | None = None) -> dict:
    """Defaults, then the YAML file ``path``, then ``overrides``; unknown keys are an error."""
    cfg = copy.deepcopy(DEFAULTS)
    if path is not None:
        with open(path) as f:
            cfg = _merge(cfg, yaml.safe_load(f) or {}, os.fspath(path))
    cfg = _merge(cfg, overrides or {}, "overrides")
    for name, sc in (cfg["scenes"] or {}).items():
        extra = set(sc or {}) - _SCENE_KEYS
        if extra:
            raise KeyError(f"scenes.{name}: unknown keys {sorted(extra)} (expected {sorted(_SCENE_KEYS)})")
    return cfg


def scene_settings(cfg: dict, name: str) -> dict:
    """Effective settings of one scene: family, options, render settings, bake and vertex options."""
    sc = dict(cfg["scenes"][name] or {})
    s = {k: copy.deepcopy(cfg[k]) for k in _RENDER_KEYS}
    for k in ("spp", "white_spp", "aux_spp", "max_depth"):
        if k in sc:
            s[k] = sc[k]
    s["family"] = sc.get("family", name)
    s["options"] = dict(sc.get("options", {}) or {})
    s["bake"] = _merge(cfg["bake"], sc.get("bake", {}), f"scenes.{name}.bake")
    s["vertex"] = _merge(cfg["vertex"], sc.get("vertex", {}), f"scenes.{name}.vertex")
    s["diagnostics"] = _merge(cfg["diagnostics"], sc.get("diagnostics", {}), f"scenes.{name}.diagnostics")
    return s


# ----------------------------------------------------------------------------------------------
# bundles
# ----------------------------------------------------------------------------------------------

def description_digest(desc: rm.SceneDescription) -> str:
    """SHA-256 of everything a render depends on: geometry, UVs, albedos, camera, lightings."""
    h = hashlib.sha256()
    for p in desc.parts:
        h.update(p.name.encode())
        for a in (p.mesh.vertices, p.mesh.faces, getattr(p.mesh.visual, "uv", None), p.albedo):
            if a is not None:
                a = np.ascontiguousarray(np.asarray(a, np.float64))
                h.update(str(a.shape).encode())
                h.update(a.tobytes())
    h.update(json.dumps([dataclasses.asdict(desc.camera), desc.original, desc.targets, desc.calibration],
                        sort_keys=True, default=float).encode())
    return h.hexdigest()


def _fingerprint(desc, s: dict) -> str:
    render = {k: s[k] for k in _RENDER_KEYS}
    blob = json.dumps({"render": render, "family": s["family"], "options": s["options"],
                       "description": description_digest(desc)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _bundle_files(desc, s) -> list:
    names = list(desc.targets)
    files = ["scene.yaml", "scene.glb", "photo.exr", "white/direct_original.exr", "white/sky.exr",
             f"aux/photo_seed{s['noise_seed']}.exr"]
    files += [f"gt/{n}.exr" for n in names] + [f"white/direct_{n}.exr" for n in names]
    if s["direct_world"]:
        files += ["aux/direct_original.exr"] + [f"aux/direct_{n}.exr" for n in names]
    return files


def ensure_bundle(name: str, s: dict, out_dir, log=print, force: bool = False) -> dict:
    """Render the bundle of scene ``name`` into ``out_dir/name`` unless one with the same
    fingerprint is complete there. Returns ``{"dir", "reused", "reference", "seconds"}``."""
    W, H = s["resolution"]
    desc = families.build(s["family"], int(W), int(H), **s["options"])
    out = os.path.join(os.fspath(out_dir), name)
    fp = _fingerprint(desc, s)
    ref_path = os.path.join(out, "reference.json")
    if not force and os.path.isfile(ref_path):
        with open(ref_path) as f:
            ref = json.load(f)
        if (ref.get("accuracy", {}).get("fingerprint") == fp
                and all(os.path.isfile(os.path.join(out, p)) for p in _bundle_files(desc, s))):
            if log:
                log(f"[{name}] reusing {out} (settings and scene unchanged)")
            return {"dir": out, "reused": True, "reference": ref, "seconds": 0.0, "description": desc}
    if os.path.isdir(out):
        shutil.rmtree(out)
    t0 = time.perf_counter()
    variant = rm.pick_variant(s["variant"])
    if log:
        log(f"[{name}] rendering {W}x{H}, {s['spp']} spp, {families.num_triangles(desc)} triangles, "
            f"variant {variant}")
    cam = rm.verify_camera(desc, variant=variant, details=True, check=True)
    info = rm.write_bundle(desc, out, spp=s["spp"], max_depth=s["max_depth"], seed=s["seed"],
                           white_renders=True, white_spp=s["white_spp"], variant=variant,
                           extra={"verify_camera": cam, "triangles": families.num_triangles(desc)},
                           log=(lambda m: log(f"[{name}] {m.strip()}")) if log else None)
    aux, times = os.path.join(out, "aux"), {}

    def timed(key, **kw):
        t = time.perf_counter()
        img = rm.render(desc, variant=variant, **kw)
        rm.write_exr(os.path.join(aux, f"{key}.exr"), img)
        times[key] = round(time.perf_counter() - t, 3)
        if log:
            log(f"[{name}]   aux/{key}: {times[key]:.1f} s")

    timed(f"photo_seed{s['noise_seed']}", lighting=desc.original, spp=s["spp"], max_depth=s["max_depth"],
          seed=s["noise_seed"])
    if s["direct_world"]:
        for key, lighting in {"original": desc.original, **desc.targets}.items():
            timed(f"direct_{key}", lighting=lighting, spp=s["aux_spp"], integrator="direct", seed=s["seed"])
    info["accuracy"] = {"fingerprint": fp, "family": s["family"], "options": s["options"],
                        "render": {k: s[k] for k in _RENDER_KEYS},
                        "aux": {"noise": f"original lighting, seed {s['noise_seed']}",
                                "direct_*": f"Mitsuba 'direct' integrator (= path depth 2), textured, with sky, {s['aux_spp']} spp",
                                "render_seconds": times}}
    with open(ref_path, "w") as f:  # written last: an interrupted bundle is re-rendered
        json.dump(info, f, indent=2)
    return {"dir": out, "reused": False, "reference": info, "seconds": time.perf_counter() - t0,
            "description": desc}


# ----------------------------------------------------------------------------------------------
# metrics
# ----------------------------------------------------------------------------------------------

def _srgb(img) -> np.ndarray:
    from ..io import linear_to_srgb

    return np.clip(linear_to_srgb(np.clip(np.nan_to_num(np.asarray(img, np.float32)), 0, 1)), 0, 1).astype(np.float64)


def _lab(img) -> np.ndarray:
    import colour

    lin = np.clip(np.nan_to_num(np.asarray(img, np.float64)), 0, 1)
    return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(lin, apply_cctf_decoding=False))


def image_metrics(img, gt, mask) -> dict:
    """PSNR (dB) and SSIM on sRGB, mean CIEDE2000, relative L1 (linear) of ``img`` vs ``gt`` over ``mask``."""
    import colour
    from skimage.metrics import structural_similarity

    from ..metrics import psnr_srgb, rel_l1

    m = np.asarray(mask, bool)
    _, smap = structural_similarity(_srgb(gt), _srgb(img), data_range=1.0, channel_axis=-1, full=True)
    de = colour.delta_E(_lab(img)[m], _lab(gt)[m], method="CIE 2000")
    return {"psnr": psnr_srgb(np.nan_to_num(img), gt, m), "ssim": float(smap[m].mean()),
            "de2000": float(np.mean(de)), "rel_l1": rel_l1(np.nan_to_num(img), gt, m)}


def _luma(img) -> np.ndarray:
    return np.asarray(img, np.float64) @ np.array([0.2126, 0.7152, 0.0722])


def _dilate(mask, r: int) -> np.ndarray:
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, iterations=r) if r > 0 else mask


def _jumps(a, rel: float) -> np.ndarray:
    """Pixels next to a relative jump ``> rel`` of the non-negative map ``a`` (4-neighbours)."""
    out = np.zeros(a.shape, bool)
    for axis in (0, 1):
        x0 = np.take(a, np.arange(a.shape[axis] - 1), axis=axis)
        x1 = np.take(a, np.arange(1, a.shape[axis]), axis=axis)
        j = np.abs(x1 - x0) > rel * np.maximum(np.maximum(x0, x1), 1e-6)
        pad = [(0, 0), (0, 0)]
        pad[axis] = (0, 1)
        out |= np.pad(j, pad)
        pad[axis] = (1, 0)
        out |= np.pad(j, pad)
    return out


def regions(gb, D_o, D_r, sky, indirect_share) -> dict:
    """Boolean maps of where an error can come from (overlapping):

    ``geometry_edges``: within 1 px of a change of visible surface (normal, depth > 2%, background);
    ``shadow_edges``: within 2 px of a > 30% jump of Mitsuba's direct light (original or target),
    off geometric edges; ``low_sky``: Mitsuba's sky visibility < 0.75; ``indirect``: more than
    half of the ground truth is interreflected light (from the direct-only render)."""
    valid = np.asarray(gb.valid)
    n = np.asarray(gb.normal, np.float64)
    depth = np.where(valid, np.asarray(gb.depth, np.float64), 0.0)
    geo = np.zeros(valid.shape, bool)
    for axis in (0, 1):
        sl0 = [slice(None), slice(None)]
        sl1 = [slice(None), slice(None)]
        sl0[axis], sl1[axis] = slice(0, -1), slice(1, None)
        dn = np.sum(n[tuple(sl0)] * n[tuple(sl1)], -1) < 0.999
        dd = np.abs(depth[tuple(sl0)] - depth[tuple(sl1)]) > 0.02 * np.maximum(depth[tuple(sl0)], depth[tuple(sl1)])
        dv = valid[tuple(sl0)] != valid[tuple(sl1)]
        j = dn | dd | dv
        g0 = np.zeros_like(geo)
        g0[tuple(sl0)] |= j
        g0[tuple(sl1)] |= j
        geo |= g0
    geo = _dilate(geo, 1) & valid
    shadow = _dilate(_jumps(_luma(D_o), 0.3) | _jumps(_luma(D_r), 0.3), 2) & valid & ~geo
    out = {"geometry_edges": geo, "shadow_edges": shadow, "low_sky": valid & (_luma(sky) < 0.75)}
    if indirect_share is not None:
        out["indirect"] = valid & (indirect_share > 0.5)
    return out


def orientation_bias(img, gt, mask, normal_z) -> dict:
    """Signed relative error ``sum(img - gt) / sum(gt)`` (linear, all channels) on surfaces facing
    up (``n_z > 0.3``, world +z up), vertical ones and those facing down (``n_z < -0.3``), with
    each class's pixel share: a ratio that misses light bounced off a bright ground shows up as
    a bias on the vertical and downward-facing surfaces."""
    e = np.sum(np.asarray(img, np.float64) - gt, -1)
    g = np.sum(np.asarray(gt, np.float64), -1)
    out = {}
    for k, m in (("up", normal_z > 0.3), ("vertical", np.abs(normal_z) <= 0.3), ("down", normal_z < -0.3)):
        m = m & mask
        out[k] = {"pixel_share": float(m.mean() / max(mask.mean(), 1e-30)),
                  "bias": float(e[m].sum() / max(g[m].sum(), 1e-30)) if m.sum() >= 50 else None}
    return out


def part_bias(img, gt, mask, part, names, min_share: float = 0.01) -> dict:
    """Signed relative error (linear) of ``img`` on each mesh part seen by at least ``min_share``
    of the geometry pixels: ``{name: {"bias", "pixel_share"}}``."""
    e = np.sum(np.asarray(img, np.float64) - gt, -1)
    g = np.sum(np.asarray(gt, np.float64), -1)
    out = {}
    for i, name in enumerate(names):
        m = mask & (part == i)
        share = float(m.sum() / max(mask.sum(), 1))
        if share >= min_share:
            out[str(name)] = {"bias": float(e[m].sum() / max(g[m].sum(), 1e-30)), "pixel_share": share}
    return out


def error_shares(img, gt, mask, region_maps) -> dict:
    """Share of the squared sRGB error (what PSNR measures) of ``img`` inside each region."""
    e = np.sum((_srgb(img) - _srgb(gt)) ** 2, -1)
    e = np.where(mask, e, 0.0)
    tot = max(float(e.sum()), 1e-30)
    return {k: float(e[r & mask].sum() / tot) for k, r in region_maps.items()}


# ----------------------------------------------------------------------------------------------
# evaluation
# ----------------------------------------------------------------------------------------------

def _read(path) -> np.ndarray:
    from ..io import read_image

    return np.asarray(read_image(path), np.float32)


def _oracles(photo, D_o, D_r, sky, amb_o, amb_r):
    oracle = photo * (D_r + amb_r) / np.maximum(D_o + amb_o, 1e-6)
    oracle_sky = photo * (D_r + amb_r * sky) / np.maximum(D_o + amb_o * sky, 1e-6)
    return oracle, oracle_sky


def _box_down(x, s: int) -> np.ndarray:
    x = np.asarray(x, np.float32)
    H, W = x.shape[0] // s, x.shape[1] // s
    return x.reshape(H, s, W, s, *x.shape[2:]).mean((1, 3))


class _Diagnostics:
    """The ``diagnostics`` variants of ours (see DEFAULTS): ``ours_soft`` (the target's suns
    baked with their disc, at pixel centres) and ``ours_ss_soft`` (both lightings baked with
    discs on ``s x s`` sub-pixel samples; the ratio of pixel averages). Built on the core API
    (rasterize, bake, Camera) with a camera whose pixels are ``s`` times smaller."""

    def __init__(self, scene, prep, base_opts, d: dict):
        import dataclasses as dc

        from ..bake import bake
        from ..camera import Camera
        from ..raster import rasterize

        self.bake, self.prep, self.scene = bake, prep, scene
        self.opts = dc.replace(base_opts, sun_samples=int(d["sun_samples"]))
        self.soft = bool(d["soft_targets"])
        self.s = int(d["supersample"] or 1)
        cam = scene.camera
        self.reliable = np.asarray(prep.relighter.reliable).reshape(cam.height, cam.width)
        self.Io = np.asarray(prep.bake.irradiance)
        if self.s > 1:
            s = self.s
            K = cam.K.copy()
            # sub-pixel j of pixel u is centred at u - 1/2 + (j + 1/2)/s, i.e. at s u + j here
            K[0, 0] *= s
            K[1, 1] *= s
            K[0, 2] = s * cam.K[0, 2] + (s - 1) / 2
            K[1, 2] = s * cam.K[1, 2] + (s - 1) / 2
            cam_s = Camera(K=K, R=cam.R, t=cam.t, width=cam.width * s, height=cam.height * s, dist=cam.dist)
            self.gb_s = rasterize(prep.geometry, cam_s)
            self.Io_s = _box_down(bake(self.gb_s, prep.geometry, scene.lighting, self.opts).irradiance, s)

    def _ratio(self, photo, fallback, Ir, Io):
        med = np.median(Io[np.asarray(self.prep.gbuffer.valid)], axis=0)
        ok = self.reliable & np.all(Io >= 1e-2 * med, -1)
        return np.where(ok[..., None], photo * Ir / np.maximum(Io, 1e-30), fallback)

    def __call__(self, photo, lt, ours) -> dict:
        out = {}
        if self.soft:
            Ir = np.asarray(self.bake(self.prep.gbuffer, self.prep.geometry, lt, self.opts).irradiance)
            out["ours_soft"] = self._ratio(photo, ours, Ir, self.Io)
        if self.s > 1:
            Ir = _box_down(self.bake(self.gb_s, self.prep.geometry, lt, self.opts).irradiance, self.s)
            out["ours_ss_soft"] = self._ratio(photo, ours, Ir, self.Io_s)
        return out


def evaluate_bundle(name: str, bundle_dir, s: dict, log=print, keep_images: bool = True) -> dict:
    """Relight every target of the bundle and compute the metrics. Returns a JSON-able dict
    (``targets -> method -> metrics``, evidence, timings); with ``keep_images`` also ``_images``."""
    import jax

    from ..bake import BakeOptions
    from ..pipeline import clip_level_of, prepare
    from ..relight import Relighter
    from ..scene import load_lighting, load_scene
    from ..vertex import build_vertex_relighter

    d = os.fspath(bundle_dir)
    scene = load_scene(os.path.join(d, "scene.yaml"))
    with open(os.path.join(d, "reference.json")) as f:
        ref = json.load(f)
    names = list(ref["targets"])
    bake_opts = BakeOptions(**s["bake"])
    t0 = time.perf_counter()
    prep = prepare(scene, options=bake_opts, interreflection="off")  # the paper's direct model (see indirect_eval)
    jax.block_until_ready(prep.relighter.albedo)
    times = {"prepare_s": time.perf_counter() - t0}
    if log:
        log(f"[{name}] prepare (raster + bake, {bake_opts.sun_samples} sun samples): {times['prepare_s']:.1f} s")
    valid = np.asarray(prep.gbuffer.valid)
    photo = np.asarray(scene.photo, np.float32)
    white = os.path.join(d, "white")
    D_o = _read(os.path.join(white, "direct_original.exr"))
    sky = _read(os.path.join(white, "sky.exr"))
    amb_o = np.asarray(scene.lighting.ambient, np.float32)

    vr = None
    vs = s["vertex"]
    if vs.get("enabled", True):
        vopts = dataclasses.replace(bake_opts, sun_samples=vs["sun_samples"] or bake_opts.sun_samples)
        t0 = time.perf_counter()
        vr = build_vertex_relighter(photo, prep.gbuffer, prep.geometry, scene.camera, scene.lighting, vopts,
                                    min_level=vs["min_level"], max_level=vs["max_level"], tol=vs["tol"])
        times["vertex_build_s"] = time.perf_counter() - t0
        times["vertex_vertices"] = int(vr.num_vertices)
        if log:
            log(f"[{name}] per-vertex build (max_level {vs['max_level']}, {vopts.sun_samples} sun samples): "
                f"{times['vertex_build_s']:.1f} s, {vr.num_vertices} vertices")

    diag = None
    if s["diagnostics"]["enabled"]:
        t0 = time.perf_counter()
        diag = _Diagnostics(scene, prep, bake_opts, s["diagnostics"])
        times["diagnostics_setup_s"] = time.perf_counter() - t0

    aux = os.path.join(d, "aux")
    noise_path = os.path.join(aux, f"photo_seed{s['noise_seed']}.exr")
    photo_d = _read(os.path.join(aux, "direct_original.exr")) if s["direct_world"] else None
    r_direct = None
    if photo_d is not None:
        r_direct = Relighter.build(photo_d, prep.gbuffer, prep.geometry, prep.bake,
                                   clip_level=clip_level_of(scene))
    result = {"scene": name, "family": s["family"], "bundle": d, "width": scene.camera.width,
              "height": scene.camera.height, "triangles": int(scene.mesh.num_triangles),
              "geometry_pixels": int(valid.sum()), "settings": {k: s[k] for k in ("bake", "vertex")},
              "noise_floor": image_metrics(_read(noise_path), photo, valid) if os.path.isfile(noise_path) else None,
              "targets": {}, "timings": times}
    images = {}
    for tname in names:
        lt = load_lighting(os.path.join(d, "targets", f"{tname}.yaml"))
        gt = _read(os.path.join(d, "gt", f"{tname}.exr"))
        D_r = _read(os.path.join(white, f"direct_{tname}.exr"))
        amb_r = np.asarray(lt.ambient, np.float32)
        t0 = time.perf_counter()
        ours = np.asarray(prep.relighter(lt))
        t_first = time.perf_counter() - t0
        t0 = time.perf_counter()
        ours = np.asarray(prep.relighter(lt))
        t_frame = time.perf_counter() - t0
        oracle, oracle_sky = _oracles(photo, D_o, D_r, sky, amb_o, amb_r)
        out = {"ours": ours, "oracle": oracle, "oracle_sky": oracle_sky, "photo": photo}
        if vr is not None:
            out["vertex"] = np.asarray(vr(lt))
        rec = {m: image_metrics(img, gt, valid) for m, img in out.items()}
        rec["timings"] = {"relight_first_call_s": t_first, "relight_frame_s": t_frame}
        if diag is not None:
            t0 = time.perf_counter()
            rec["diagnostics"] = {k: image_metrics(v, gt, valid) for k, v in diag(photo, lt, ours).items()}
            rec["timings"]["diagnostics_s"] = time.perf_counter() - t0
        share = None
        if photo_d is not None:
            gt_d = _read(os.path.join(aux, f"direct_{tname}.exr"))
            od, osd = _oracles(photo_d, D_o, D_r, sky, amb_o, amb_r)
            rec["direct_world"] = {"ours": image_metrics(np.asarray(r_direct(lt)), gt_d, valid),
                                   "oracle": image_metrics(od, gt_d, valid),
                                   "oracle_sky": image_metrics(osd, gt_d, valid)}
            share = np.clip(1.0 - _luma(gt_d) / np.maximum(_luma(gt), 1e-6), 0.0, 1.0)
            rec["indirect_share_mean"] = float(share[valid].mean())
        reg = regions(prep.gbuffer, D_o, D_r, sky, share)
        rec["regions"] = {"pixel_share": {k: float(v[valid].mean()) for k, v in reg.items()},
                          "sq_error_share": {m: error_shares(out[m], gt, valid, reg)
                                             for m in ("ours", "oracle", "oracle_sky") + (("vertex",) if vr else ())},
                          "ours_minus_oracle_sq_share": error_shares(ours, oracle, valid, reg)}
        rec["part_bias"] = part_bias(ours, gt, valid, np.asarray(prep.gbuffer.part), scene.mesh.part_names)
        nz = np.asarray(prep.gbuffer.normal)[..., 2]
        rec["orientation_bias"] = {m: orientation_bias(out[m], gt, valid, nz) for m in ("ours", "oracle", "oracle_sky")}
        result["targets"][tname] = rec
        if log:
            m = rec
            log(f"[{name}] {tname}: PSNR ours {m['ours']['psnr']:.2f}, oracle {m['oracle']['psnr']:.2f}, "
                f"oracle_sky {m['oracle_sky']['psnr']:.2f}"
                + (f", vertex {m['vertex']['psnr']:.2f}" if vr is not None else "")
                + f", photo {m['photo']['psnr']:.2f} dB")
        if keep_images:
            images[tname] = {"gt": gt, "ours": ours, "oracle": oracle, "indirect_share": share,
                             "valid": valid}
    if keep_images:
        result["_images"] = images
    return result


def run(cfg: dict, scenes=None, log=print, force: bool = False, keep_images: bool = True) -> dict:
    """Generate (or reuse) every bundle of ``cfg`` and evaluate it. Returns the report dict."""
    t_all = time.perf_counter()
    report = {"config": {k: v for k, v in cfg.items()}, "scenes": {}}
    for name in scenes or list(cfg["scenes"]):
        s = scene_settings(cfg, name)
        b = ensure_bundle(name, s, cfg["out_dir"], log=log, force=force)
        t0 = time.perf_counter()
        res = evaluate_bundle(name, b["dir"], s, log=log, keep_images=keep_images)
        res["timings"]["bundle_render_s"] = b["seconds"]
        res["timings"]["bundle_reused"] = b["reused"]
        res["timings"]["evaluate_s"] = time.perf_counter() - t0
        res["settings"]["diagnostics"] = s["diagnostics"]
        res["reference"] = {k: b["reference"].get(k) for k in ("renderer", "variant", "spp", "integrator",
                                                              "verify_camera", "render_seconds")}
        report["scenes"][name] = res
    report["total_s"] = time.perf_counter() - t_all
    return report


def strip_images(report: dict) -> dict:
    out = copy.deepcopy({k: v for k, v in report.items() if k != "scenes"})
    out["scenes"] = {n: {k: v for k, v in r.items() if k != "_images"} for n, r in report["scenes"].items()}
    return out


# ----------------------------------------------------------------------------------------------
# outputs: figure and Markdown
# ----------------------------------------------------------------------------------------------

def error_figure(report: dict, path, vmax: float = 0.15, step: int = 2) -> None:
    """Rows: scene/target. Columns: ground truth, ours, |ours - gt|, |oracle - gt|,
    |ours - oracle| (errors: mean absolute sRGB difference over channels, 0..``vmax``) and the
    interreflected share of the ground truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(n, t, im) for n, r in report["scenes"].items() for t, im in r.get("_images", {}).items()]
    if not rows:
        return
    cols = ["Mitsuba ground truth", "ours", "|ours - gt|", "|oracle - gt|", "|ours - oracle|",
            "interreflected share of gt"]
    H, W = rows[0][2]["gt"].shape[:2]
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(2.6 * len(cols), 2.6 * len(rows) * H / W + 0.6),
                             squeeze=False)
    for i, (n, t, im) in enumerate(rows):
        gt, ours, oracle, m = _srgb(im["gt"]), _srgb(im["ours"]), _srgb(im["oracle"]), im["valid"]
        err = lambda a, b: np.where(m, np.abs(a - b).mean(-1), np.nan)
        panels = [(gt, None), (ours, None), (err(ours, gt), "magma"), (err(oracle, gt), "magma"),
                  (err(ours, oracle), "magma"),
                  (np.where(m, im["indirect_share"], np.nan) if im["indirect_share"] is not None else None, "viridis")]
        for j, (p, cmap) in enumerate(panels):
            ax = axes[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            if p is None:
                ax.axis("off")
                continue
            p = p[::step, ::step]
            if cmap is None:
                ax.imshow(p)
            else:
                ax.imshow(p, cmap=cmap, vmin=0, vmax=1.0 if cmap == "viridis" else vmax)
            if i == 0:
                ax.set_title(cols[j], fontsize=9)
        axes[i, 0].set_ylabel(f"{n}\n{t}", fontsize=9)
    fig.subplots_adjust(left=0.04, right=0.92, top=0.97, bottom=0.01, wspace=0.03, hspace=0.05)
    cax = fig.add_axes([0.93, 0.35, 0.012, 0.3])
    sm = plt.cm.ScalarMappable(cmap="magma", norm=plt.Normalize(0, vmax))
    fig.colorbar(sm, cax=cax).set_label("abs. sRGB error", fontsize=8)
    cax2 = fig.add_axes([0.93, 0.05, 0.012, 0.25])
    sm2 = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(0, 1))
    fig.colorbar(sm2, cax=cax2).set_label("interreflected share", fontsize=8)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=72)
    plt.close(fig)


BEGIN, END = "<!-- BEGIN GENERATED (experiments/accuracy.py) -->", "<!-- END GENERATED -->"


def _f(x, fmt="{:.2f}"):
    return "-" if x is None else fmt.format(x)


def markdown_tables(report: dict) -> str:
    """The generated part of ``docs/accuracy.md``: settings, the main table, the error budget."""
    L = []
    cfg = report["config"]
    L.append(f"Settings: {cfg['resolution'][0]}x{cfg['resolution'][1]}, Mitsuba path tracing "
             f"(max_depth {cfg['max_depth']}, {cfg['spp']} spp, seed {cfg['seed']}; all-white direct renders "
             f"{cfg['white_spp']} spp, direct-only world {cfg['aux_spp']} spp); "
             f"total run time {report['total_s'] / 60:.1f} min"
             + (f" ({report['machine']})" if report.get("machine") else "") + ".")
    L.append("")
    L.append("| scene | triangles | bake | per-vertex build | Mitsuba variant | render (s) |")
    L.append("|---|---|---|---|---|---|")
    for n, r in report["scenes"].items():
        t = r["timings"]
        rs = sum((r["reference"].get("render_seconds") or {}).values())
        L.append(f"| {n} | {r['triangles']} | {r['settings']['bake']['sun_samples']} sun samples, "
                 f"{t['prepare_s']:.1f} s | levels {r['settings']['vertex']['min_level']}-{r['settings']['vertex']['max_level']}, "
                 f"{_f(t.get('vertex_build_s'), '{:.1f}')} s, {t.get('vertex_vertices', '-')} vertices | "
                 f"{r['reference'].get('variant')} | "
                 f"{'reused' if t['bundle_reused'] else f'{rs:.0f}'} |")
    L.append("")
    L.append("PSNR in dB on sRGB; SSIM, mean CIEDE2000 and relative L1 (linear) given as "
             "ours / oracle / oracle_sky / per-vertex. `photo` = the original photo left unrelit. "
             "In the closed room Mitsuba's sky map is 0, so oracle_sky is the direct-light ratio "
             "`D_r / D_o`, undefined where no lamp reaches (hence its huge relative L1 and bias).")
    L.append("")
    L.append("| scene | target | PSNR ours | PSNR oracle | PSNR oracle_sky | PSNR per-vertex | PSNR photo "
             "| SSIM | ΔE2000 | rel. L1 |")
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    order = ("ours", "oracle", "oracle_sky", "vertex")
    for n, r in report["scenes"].items():
        for t, m in r["targets"].items():
            g = lambda meth, k, fmt="{:.2f}": _f(m.get(meth, {}).get(k), fmt)
            L.append(f"| {n} | {t} | **{g('ours', 'psnr')}** | {g('oracle', 'psnr')} | {g('oracle_sky', 'psnr')} "
                     f"| {g('vertex', 'psnr')} | {g('photo', 'psnr')} "
                     f"| {' / '.join(g(x, 'ssim', '{:.3f}') for x in order)} "
                     f"| {' / '.join(g(x, 'de2000', '{:.2f}') for x in order)} "
                     f"| {' / '.join(g(x, 'rel_l1', '{:.3f}') for x in order)} |")
    L.append("")
    L.append("Error budget. *Noise floor*: PSNR of a second render of the original lighting (another "
             "seed) against the photo - two Monte Carlo renders of the same image. *Direct-only world*: "
             "the same relighting done on Mitsuba `direct` renders (no interreflection) of the photo and "
             "the target. *Share of squared error*: where ours' / the oracle's squared sRGB error lies "
             "(regions overlap; pixel share in brackets): shadow edges (2 px around a > 30% jump of "
             "Mitsuba's direct light), geometric edges (1 px), low sky visibility (< 0.75), mostly "
             "interreflected (> 50% of the ground truth).")
    L.append("")
    L.append("| scene | target | noise floor | direct world: ours / oracle / oracle_sky | full: ours - oracle "
             "| shadow edges | geometry edges | low sky | interreflected |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for n, r in report["scenes"].items():
        nf = r.get("noise_floor") or {}
        for t, m in r["targets"].items():
            dw = m.get("direct_world")
            dws = " / ".join(_f(dw[x]["psnr"]) for x in ("ours", "oracle", "oracle_sky")) if dw else "-"
            reg = m["regions"]
            cells = []
            for k in ("shadow_edges", "geometry_edges", "low_sky", "indirect"):
                if k not in reg["pixel_share"]:
                    cells.append("-")
                    continue
                cells.append(f"{100 * reg['sq_error_share']['ours'][k]:.0f}% / "
                             f"{100 * reg['sq_error_share']['oracle'][k]:.0f}% "
                             f"({100 * reg['pixel_share'][k]:.0f}%)")
            gap = m["ours"]["psnr"] - m["oracle"]["psnr"]
            L.append(f"| {n} | {t} | {_f(nf.get('psnr'))} | {dws} | {gap:+.2f} dB | " + " | ".join(cells) + " |")
    L.append("")
    L.append("Signed relative error `sum(method - gt) / sum(gt)` (linear) by surface orientation, ours / "
             "oracle / oracle_sky (pixel share in brackets; world +z is up in every scene).")
    L.append("")
    L.append("| scene | target | facing up | vertical | facing down |")
    L.append("|---|---|---|---|---|")
    for n, r in report["scenes"].items():
        for t, m in r["targets"].items():
            ob = m.get("orientation_bias")
            if not ob:
                continue
            cells = []
            for k in ("up", "vertical", "down"):
                b = [ob[x][k]["bias"] for x in ("ours", "oracle", "oracle_sky")]
                share = ob["ours"][k]["pixel_share"]
                fmt = lambda x: "-" if x is None else ("undef." if abs(x) > 9.99 else f"{100 * x:+.0f}%")
                cells.append("-" if b[0] is None else " / ".join(fmt(x) for x in b) + f" ({100 * share:.0f}%)")
            L.append(f"| {n} | {t} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("Signed relative error of ours by mesh part (parts seen by >= 1% of the geometry pixels; "
             "pixel share in brackets).")
    L.append("")
    L.append("| scene | target | per part |")
    L.append("|---|---|---|")
    for n, r in report["scenes"].items():
        for t, m in r["targets"].items():
            pb = m.get("part_bias")
            if pb:
                L.append(f"| {n} | {t} | " + ", ".join(f"{k} {100 * v['bias']:+.0f}% ({100 * v['pixel_share']:.0f}%)"
                                                       for k, v in pb.items()) + " |")
    drows = [(n, t, m) for n, r in report["scenes"].items() for t, m in r["targets"].items() if m.get("diagnostics")]
    if drows:
        L.append("")
        L.append("What the ours - oracle gap is made of (PSNR, dB): `ours soft` bakes the target's sun with "
                 "its 0.53 deg disc (ours draws a new sun's shadow hard); `ours soft, 2x2` also bakes both "
                 "lightings on 2x2 sub-pixel samples and takes the ratio of pixel averages, as Mitsuba's "
                 "pixels average their area (ours samples the pixel centre).")
        L.append("")
        L.append("| scene | target | ours | ours soft | ours soft, 2x2 | oracle |")
        L.append("|---|---|---|---|---|---|")
        for n, t, m in drows:
            dg = m["diagnostics"]
            L.append(f"| {n} | {t} | {m['ours']['psnr']:.2f} | {_f(dg.get('ours_soft', {}).get('psnr'))} | "
                     f"{_f(dg.get('ours_ss_soft', {}).get('psnr'))} | {m['oracle']['psnr']:.2f} |")
    return "\n".join(L)


DEFAULT_DOC = """# Accuracy against an independent renderer (Mitsuba 3)

Regenerate everything (bundles, `outputs/accuracy/accuracy.json`, the tables below and
`docs/accuracy_errors.png`):

    python experiments/accuracy.py                # settings: configs/accuracy.yaml

{begin}
{end}
"""


def write_markdown(report: dict, path) -> None:
    """Replace the generated block of ``path`` (keeping the hand-written text around it)."""
    body = markdown_tables(report)
    text = open(path).read() if os.path.isfile(path) else DEFAULT_DOC.format(begin=BEGIN, end=END)
    if BEGIN not in text or END not in text:
        text = text.rstrip() + "\n\n" + BEGIN + "\n" + END + "\n"
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        f.write(head + BEGIN + "\n" + body + "\n" + END + tail)
