"""The accuracy experiment's evaluation: relight every target of a bundle (per pixel, per vertex,
the oracles, the diagnostics) and compute the metrics; :func:`run` over every scene of a config."""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import time

import numpy as np

from ..common import box_down, read_linear
from .bundles import ensure_bundle
from .metrics import error_shares, image_metrics, luma, orientation_bias, part_bias, regions
from .settings import scene_settings


def white_inputs(bundle_dir, scene):
    """The oracles' inputs under the original lighting from a bundle's Mitsuba ``white/`` renders:
    ``(D_o (H, W, 3) direct irradiance, sky (H, W, 3) unit sky irradiance, ambient_o (3,))``."""
    white = os.path.join(bundle_dir, "white")
    return (read_linear(os.path.join(white, "direct_original.exr")), read_linear(os.path.join(white, "sky.exr")),
            np.asarray(scene.lighting.ambient, np.float32))


def white_direct(bundle_dir, target: str):
    """Mitsuba's direct irradiance of a bundle's target ``(H, W, 3)`` (``white/direct_<target>.exr``)."""
    return read_linear(os.path.join(bundle_dir, "white", f"direct_{target}.exr"))


def oracles(photo, D_o, D_r, sky, amb_o, amb_r):
    oracle = photo * (D_r + amb_r) / np.maximum(D_o + amb_o, 1e-6)
    oracle_sky = photo * (D_r + amb_r * sky) / np.maximum(D_o + amb_o * sky, 1e-6)
    return oracle, oracle_sky


class _Diagnostics:
    """The ``diagnostics`` variants of ours (see settings.DEFAULTS): ``ours_soft`` (the target's suns
    baked with their disc, at pixel centres) and ``ours_ss_soft`` (both lightings baked with
    discs on ``s x s`` sub-pixel samples; the ratio of pixel averages). Built on the core API
    (rasterize, bake, Camera) with a camera whose pixels are ``s`` times smaller."""

    def __init__(self, scene, prep, base_opts, d: dict):
        import dataclasses as dc

        from ...bake import bake
        from ...camera import Camera
        from ...raster import rasterize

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
            self.Io_s = box_down(bake(self.gb_s, prep.geometry, scene.lighting, self.opts).irradiance, s)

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
            Ir = box_down(self.bake(self.gb_s, self.prep.geometry, lt, self.opts).irradiance, self.s)
            out["ours_ss_soft"] = self._ratio(photo, ours, Ir, self.Io_s)
        return out


def evaluate_bundle(name: str, bundle_dir, s: dict, log=print, keep_images: bool = True) -> dict:
    """Relight every target of the bundle and compute the metrics. Returns a JSON-able dict
    (``targets -> method -> metrics``, evidence, timings); with ``keep_images`` also ``_images``."""
    import jax

    from ...bake import BakeOptions
    from ...pipeline import clip_level_of, prepare
    from ...relight import Relighter
    from ...scene import load_lighting, load_scene
    from ...vertex import build_vertex_relighter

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
    D_o, sky, amb_o = white_inputs(d, scene)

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
    photo_d = read_linear(os.path.join(aux, "direct_original.exr")) if s["direct_world"] else None
    r_direct = None
    if photo_d is not None:
        r_direct = Relighter.build(photo_d, prep.gbuffer, prep.geometry, prep.bake,
                                   clip_level=clip_level_of(scene))
    result = {"scene": name, "family": s["family"], "bundle": d, "width": scene.camera.width,
              "height": scene.camera.height, "triangles": int(scene.mesh.num_triangles),
              "geometry_pixels": int(valid.sum()), "settings": {k: s[k] for k in ("bake", "vertex")},
              "noise_floor": image_metrics(read_linear(noise_path), photo, valid) if os.path.isfile(noise_path) else None,
              "targets": {}, "timings": times}
    images = {}
    for tname in names:
        lt = load_lighting(os.path.join(d, "targets", f"{tname}.yaml"))
        gt = read_linear(os.path.join(d, "gt", f"{tname}.exr"))
        D_r = white_direct(d, tname)
        amb_r = np.asarray(lt.ambient, np.float32)
        t0 = time.perf_counter()
        ours = np.asarray(prep.relighter(lt))
        t_first = time.perf_counter() - t0
        t0 = time.perf_counter()
        ours = np.asarray(prep.relighter(lt))
        t_frame = time.perf_counter() - t0
        oracle, oracle_sky = oracles(photo, D_o, D_r, sky, amb_o, amb_r)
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
            gt_d = read_linear(os.path.join(aux, f"direct_{tname}.exr"))
            od, osd = oracles(photo_d, D_o, D_r, sky, amb_o, amb_r)
            rec["direct_world"] = {"ours": image_metrics(np.asarray(r_direct(lt)), gt_d, valid),
                                   "oracle": image_metrics(od, gt_d, valid),
                                   "oracle_sky": image_metrics(osd, gt_d, valid)}
            share = np.clip(1.0 - luma(gt_d) / np.maximum(luma(gt), 1e-6), 0.0, 1.0)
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
