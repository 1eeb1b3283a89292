"""``relightjax demo``: the main job on the bundled scene (paper Figs. 1, 3 and 4)."""

from __future__ import annotations

import glob
import json
import os
import time
from importlib import resources

import jax
import numpy as np

from . import progress
from .bake import BakeOptions
from .errors import SceneError
from .figures import ratio_figure
from .io import read_image, write_image
from .metrics import psnr_srgb
from .pipeline import prepare
from .scene import load_lighting, load_scene
from .timing import time_calls


def demo_scene_path() -> str:
    """Path of the bundled demo scene's ``scene.yaml``."""
    return str(resources.files("relightjax") / "data" / "demo" / "scene.yaml")


def run_demo(outdir: str, options: BakeOptions = BakeOptions(), frames: int = 20, scene_path: str | None = None,
             interreflection: str = "auto", release_programs: bool = False) -> dict:
    """Relight the bundled scene under each of its target lightings; write images and figures.

    Writes into ``outdir``: ``relit_NAME.exr`` (linear) and ``.png`` (sRGB) per target,
    ``fig3_NAME.png`` (I_o | I_r | ratio | relit), ``photo.png`` and ``summary.json`` (bake
    time, median frame time, and PSNR against the bundled Mitsuba ground truth where present).
    ``release_programs``: :func:`~relightjax.pipeline.prepare`'s option (``relightjax demo`` sets it).
    """
    scene_path = scene_path or demo_scene_path()
    root = os.path.dirname(scene_path)
    targets = sorted(glob.glob(os.path.join(root, "targets", "*.yaml")))
    if not targets:
        raise SceneError("the demo bundle has no targets/*.yaml lighting files", path=root)
    os.makedirs(outdir, exist_ok=True)
    scene = load_scene(scene_path)
    t0 = time.perf_counter()
    with progress.step("preparing the bundled scene (rasterise, bake I_o)"):  # shown on a terminal only
        prep = prepare(scene, options=options, interreflection=interreflection, release_programs=release_programs)
        jax.block_until_ready(prep.relighter.albedo)
    bake_s = time.perf_counter() - t0
    H, W = prep.gbuffer.shape
    ir = prep.interreflection
    summary = {"scene": scene_path, "width": W, "height": H, "triangles": int(scene.mesh.num_triangles),
               "bake_s": bake_s, "sun_samples": options.sun_samples, "sky_samples": options.sky_samples,
               "interreflection": {k: v for k, v in ir.items()}, "targets": {}}
    write_image(os.path.join(outdir, "photo.png"), scene.photo)
    valid = np.asarray(prep.gbuffer.valid)
    print(f"bundled scene: {W}x{H}, {scene.mesh.num_triangles} triangles; bake {bake_s:.2f} s; "
          f"interreflection {'on' if ir.get('on') else 'off'} ({interreflection})")
    for tpath in targets:
        name = os.path.splitext(os.path.basename(tpath))[0]
        lighting = load_lighting(tpath)
        relit, aux = prep.relighter(lighting, return_aux=True)
        relit = np.asarray(relit)
        ms = time_calls(lambda: prep.relighter(lighting), frames)["median_ms"]
        write_image(os.path.join(outdir, f"relit_{name}.exr"), relit)
        write_image(os.path.join(outdir, f"relit_{name}.png"), relit)
        ratio_figure(os.path.join(outdir, f"fig3_{name}.png"), scene.photo, prep.bake.irradiance,
                     aux["irradiance"], aux["ratio"], relit, valid, title=f"bundled scene: {name}")
        entry = {"frame_ms": ms, "ratio_min": float(np.min(np.asarray(aux["ratio"])[valid])),
                 "ratio_max": float(np.max(np.asarray(aux["ratio"])[valid]))}
        gt = os.path.join(root, "gt", f"{name}.exr")
        if os.path.exists(gt):
            entry["psnr_vs_mitsuba_db"] = psnr_srgb(relit, read_image(gt), valid)
        summary["targets"][name] = entry
        extra = f", PSNR vs Mitsuba {entry['psnr_vs_mitsuba_db']:.2f} dB" if "psnr_vs_mitsuba_db" in entry else ""
        print(f"  {name}: {ms:.2f} ms/frame{extra} -> relit_{name}.png, fig3_{name}.png")
    path = os.path.join(outdir, "summary.json")
    from .io import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(summary, f, indent=2)
    print(f"wrote {outdir}/")
    return summary
