"""The accuracy experiment's cache: a Mitsuba bundle per scene, reused while its fingerprint (render
settings and scene description) is unchanged, re-rendered otherwise."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import time

import numpy as np

from .. import mitsuba as rm
from .. import scenes as families
from .settings import RENDER_KEYS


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


def fingerprint(desc, s: dict) -> str:
    render = {k: s[k] for k in RENDER_KEYS}
    blob = json.dumps({"render": render, "family": s["family"], "options": s["options"],
                       "description": description_digest(desc)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def bundle_files(desc, s) -> list:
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
    fp = fingerprint(desc, s)
    ref_path = os.path.join(out, "reference.json")
    if not force and os.path.isfile(ref_path):
        with open(ref_path) as f:
            ref = json.load(f)
        if (ref.get("accuracy", {}).get("fingerprint") == fp
                and all(os.path.isfile(os.path.join(out, p)) for p in bundle_files(desc, s))):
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
                        "render": {k: s[k] for k in RENDER_KEYS},
                        "aux": {"noise": f"original lighting, seed {s['noise_seed']}",
                                "direct_*": f"Mitsuba 'direct' integrator (= path depth 2), textured, with sky, {s['aux_spp']} spp",
                                "render_seconds": times}}
    with open(ref_path, "w") as f:  # written last: an interrupted bundle is re-rendered
        json.dump(info, f, indent=2)
    return {"dir": out, "reused": False, "reference": info, "seconds": time.perf_counter() - t0,
            "description": desc}
