"""The ``relight`` kind's run: relight a scene under target lightings and/or a sun sweep.

Writes, into the run folder: the original lighting, the photo, ``relit_NAME.exr/.png`` per target
(with diffuse and specular parts when ``specular`` is set), the Fig. 3 panel and its EXRs when
``figures: [fig3]``, the sweep's frames and video, and ``metrics.json`` (timings, ratio range,
PSNR against the bundle's ground truth).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from ..config import Context
from ..errors import SceneError
from ..progress import Progress
from ..timing import time_calls
from .media import write_gif, write_mp4
from .registry import Kind, register
from .relight_config import resolve, scene_path_of
from .runs import write_json

TIMING_FRAMES = 3


def scale_scene(scene, s: float):
    """The scene seen by a camera downscaled by ``s <= 1`` (:func:`relightjax.scene.resized_scene`)."""
    from ..scene import resized_scene

    if s >= 1:
        return scene
    return resized_scene(scene, max(1, round(scene.camera.width * s)), max(1, round(scene.camera.height * s)))


def sweep_lightings(sw: dict, ambient) -> list:
    """``(azimuth_deg, Lighting)`` per sweep step; azimuth from +x toward +y, elevation above
    the z = 0 plane (the bundled scene's up is +z); ``stop_deg`` excluded for a full circle."""
    from ..lights import Lighting

    full = math.isclose((sw["stop_deg"] - sw["start_deg"]) % 360.0, 0.0, abs_tol=1e-9)
    az = np.linspace(sw["start_deg"], sw["stop_deg"], sw["steps"], endpoint=not full or sw["steps"] == 1)
    el = math.radians(sw["elevation_deg"])
    amb = sw.get("ambient", ambient)
    out = []
    for a in az:
        r = math.radians(float(a))
        d = (math.cos(el) * math.cos(r), math.cos(el) * math.sin(r), math.sin(el))
        out.append((float(a), Lighting.create(ambient=amb, suns=[(d, sw["irradiance"], sw["angular_diameter_deg"])])))
    return out


def run(cfg: dict, path: str, open_run) -> None:
    """Run a resolved ``relight`` config: load and check the scene, then ``open_run()`` (the run
    folder, with ``config.yaml`` written) and the targets, sweep, figures and ``metrics.json``."""
    import jax

    from ..bake import BakeOptions
    from ..figures import ratio_figure
    from ..io import read_image, write_image
    from ..metrics import psnr_srgb, rel_l1
    from ..pipeline import estimate_lighting, prepare
    from ..scene import (
        lighting_to_yaml_dict,
        load_scene,
        parse_lighting,
        resize_area,
        save_lighting,
    )
    from ..specular import SpecularParams, glossy_relight

    timings: dict = {}
    t0 = time.perf_counter()
    scene = scale_scene(load_scene(scene_path_of(cfg)), cfg["resolution_scale"])
    timings["load_s"] = time.perf_counter() - t0
    names = scene.mesh.part_names
    for part in cfg["specular"]:
        if part not in names:
            Context(path).fail(f"specular.{part}", f"the scene's mesh has no part {part!r}; parts: {', '.join(names)}")
    if cfg["original"] == "given" and scene.lighting is None:
        Context(path).fail("original", "the scene has no 'lighting' block to use as the given original lighting "
                           "(use original: fit or crude)")

    run_dir = open_run()
    H, W = scene.camera.height, scene.camera.width
    metrics: dict = {"name": cfg["name"], "scene": scene_path_of(cfg), "width": W, "height": H,
                     "triangles": int(scene.mesh.num_triangles), "timings": timings, "targets": {}}

    t0 = time.perf_counter()
    if cfg["original"] == "given":
        original = scene.lighting
    else:
        from ..calibrate import NotIdentifiable

        try:
            original, info = estimate_lighting(scene, cfg["original"])
        except NotIdentifiable as e:
            raise SceneError(f"cannot estimate the lighting from the calibration card: {e}", path=scene.path,
                             key="calibration") from None
        timings["estimate_s"] = time.perf_counter() - t0
        metrics["estimate"] = info
        if scene.lighting is not None:
            d0 = np.asarray(scene.lighting.sun_direction)
            d1 = np.asarray(original.sun_direction)
            if d0.shape == d1.shape and d0.size:
                metrics["estimate"]["sun_error_deg_vs_given"] = float(
                    np.degrees(np.arccos(np.clip(np.sum(d0[0] * d1[0]), -1, 1))))
    save_lighting(original, os.path.join(run_dir, "original_lighting.yaml"))

    t0 = time.perf_counter()
    prep = prepare(scene, original=original, options=BakeOptions(**cfg["bake"]),
                   interreflection=cfg.get("interreflection", "auto"))
    jax.block_until_ready(prep.relighter.albedo)
    timings["bake_s"] = time.perf_counter() - t0
    metrics["interreflection"] = {k: v for k, v in prep.interreflection.items()}
    params = SpecularParams.create(names, cfg["specular"]) if cfg["specular"] else None
    valid = np.asarray(prep.gbuffer.valid)
    write_image(os.path.join(run_dir, "photo.png"), scene.photo)

    def relight(lighting):
        return glossy_relight(prep.relighter, prep, lighting, params)

    bar = Progress(f"{cfg['name']}: targets", len(cfg["targets"])) if cfg["targets"] else None
    for i, t in enumerate(cfg["targets"]):
        name = t["name"]
        lighting = parse_lighting({k: t[k] for k in ("ambient", "lights") if k in t}, path, f"targets[{i}]")
        t1 = time.perf_counter()
        img, aux = relight(lighting)
        img = np.asarray(img)
        entry = {"first_call_s": time.perf_counter() - t1,
                 "frame_ms": time_calls(lambda: relight(lighting)[0], TIMING_FRAMES, warmup=0)["median_ms"],
                 "lighting": lighting_to_yaml_dict(lighting)}
        write_image(os.path.join(run_dir, f"relit_{name}.exr"), img)
        write_image(os.path.join(run_dir, f"relit_{name}.png"), img)
        if params is not None:
            write_image(os.path.join(run_dir, f"diffuse_{name}.png"), aux["diffuse"])
            write_image(os.path.join(run_dir, f"specular_{name}.exr"), aux["specular"])
            write_image(os.path.join(run_dir, f"specular_{name}.png"), aux["specular"])
            entry["specular_max"] = float(np.max(np.asarray(aux["specular"])))
        ratio = np.asarray(aux["ratio"])
        entry["ratio_min"] = float(np.min(ratio[valid])) if valid.any() else 1.0
        entry["ratio_max"] = float(np.max(ratio[valid])) if valid.any() else 1.0
        if "fig3" in cfg["figures"]:
            write_image(os.path.join(run_dir, f"irradiance_o_{name}.exr"), prep.bake.irradiance)
            write_image(os.path.join(run_dir, f"irradiance_r_{name}.exr"), aux["irradiance"])
            write_image(os.path.join(run_dir, f"ratio_{name}.exr"), ratio)
            ratio_figure(os.path.join(run_dir, f"fig3_{name}.png"), scene.photo, prep.bake.irradiance,
                         aux["irradiance"], ratio, img, valid, title=f"{cfg['name']}: {name}")
        if cfg["metrics"] and t.get("gt"):
            gt = read_image(t["gt"])
            if gt.shape[:2] != (H, W):
                gt = resize_area(gt, W, H)
            entry["gt"] = t["gt"]
            entry["psnr_vs_gt_db"] = psnr_srgb(img, gt, valid)
            entry["rel_l1_vs_gt"] = rel_l1(img, gt, valid)
            entry["psnr_photo_vs_gt_db"] = psnr_srgb(scene.photo, gt, valid)  # the do-nothing baseline
        metrics["targets"][name] = entry
        bar.update(i + 1)

    if "sweep" in cfg:
        sw = cfg["sweep"]
        steps = sweep_lightings(sw, np.asarray(original.ambient).tolist())
        sdir = os.path.join(run_dir, "sweep")
        os.makedirs(sdir, exist_ok=True)
        bar = Progress(f"{cfg['name']}: sweep", len(steps))
        frames, ms = [], []
        for k, (az, lighting) in enumerate(steps):
            t1 = time.perf_counter()
            img = np.asarray(relight(lighting)[0])
            ms.append((time.perf_counter() - t1) * 1e3)
            frames.append(img)
            write_image(os.path.join(sdir, f"frame_{k:03d}.png"), img)
            if sw["exr"]:
                write_image(os.path.join(sdir, f"frame_{k:03d}.exr"), img)
            bar.update(k + 1)
        if sw["video"] in ("gif", "both"):
            write_gif(os.path.join(run_dir, "sweep.gif"), frames, sw["fps"])
        if sw["video"] in ("mp4", "both"):
            write_mp4(os.path.join(run_dir, "sweep.mp4"), frames, sw["fps"])
        metrics["sweep"] = {"frames": len(frames), "azimuth_deg": [a for a, _ in steps],
                            "frame_ms_median": float(np.median(ms[1:] if len(ms) > 1 else ms)),
                            "first_frame_ms": ms[0]}
    timings["total_s"] = sum(v for k, v in timings.items() if k.endswith("_s"))
    write_json(os.path.join(run_dir, "metrics.json"), metrics)


register(Kind("relight", resolve, run, "relight a scene under target lightings and/or a sun sweep (the default kind)"))
