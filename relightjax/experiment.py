"""``relightjax run CONFIG.yaml``: config-driven experiments (docs/experiments.md).

A config names a scene bundle, the original lighting (given, or estimated with crude/fit),
bake options, target lightings and/or a sun sweep, per-part specular parameters (the paper's
section 6) and which figures and metrics to write. The runner is thin: it validates the
config as strictly as a scene file (unknown keys are :class:`SceneError` naming the file and
dotted key), calls the library, and writes ``outputs/{name}/{timestamp}/`` with the fully
resolved ``config.yaml`` (itself a valid config that reruns the experiment), images (EXR +
PNG), ``metrics.json`` and figures.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import sys
import time

import numpy as np
import yaml

from .errors import SceneError

__all__ = ["add_parser", "run_config", "resolve_config", "apply_overrides", "scale_scene", "load_config"]

BUNDLED_PREFIX = "bundled:"
BUNDLE_TARGET_PREFIX = "bundle:"
_TOP_KEYS = ("name", "scene", "original", "interreflection", "bake", "resolution_scale", "targets", "sweep", "specular",
             "figures", "metrics")
_BAKE_KEYS = ("sun_samples", "sky_samples", "seed")
_TARGET_KEYS = ("name", "ambient", "lights", "gt")
_SWEEP_KEYS = ("type", "start_deg", "stop_deg", "steps", "elevation_deg", "irradiance", "ambient",
               "angular_diameter_deg", "fps", "exr", "video")
_VIDEO_FORMATS = ("gif", "mp4", "both")
_SPECULAR_KEYS = ("color", "shininess", "roughness")
_FIGURES = ("fig3",)
TIMING_FRAMES = 3


# ----------------------------------------------------------------------------- config
def bundled_scene(name: str) -> str:
    """The ``scene.yaml`` of a packaged scene (``bundled:demo``)."""
    from .demo import demo_scene_path

    if name != "demo":
        raise SceneError(f"unknown bundled scene {name!r} (available: demo)", key="scene")
    return demo_scene_path()


def load_config(path) -> dict:
    """Read a config file (strict YAML: duplicate keys are errors) as a raw mapping."""
    from .scene import _load_yaml

    return _load_yaml(os.fspath(path))


def apply_overrides(raw: dict, overrides) -> dict:
    """Apply ``--set a.b=value`` strings (values YAML-parsed; list items by index: ``targets.0.name``)."""
    from .scene import _StrictLoader

    out = copy.deepcopy(raw)
    for item in overrides or ():
        if "=" not in item:
            raise SceneError(f"expected KEY=VALUE, got {item!r}", key="--set")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise SceneError(f"expected a dotted key like bake.sun_samples, got {key!r}", key="--set")
        try:
            value = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
        except yaml.YAMLError as exc:
            raise SceneError(f"cannot parse the value {text!r} as YAML ({exc})", key="--set") from None
        node = out
        for i, p in enumerate(parts):
            last = i == len(parts) - 1
            if isinstance(node, list):
                if not p.isdigit() or int(p) >= len(node):
                    raise SceneError(f"{'.'.join(parts[:i]) or 'the config'} is a list of {len(node)} items; "
                                     f"{p!r} is not an index into it", key=f"--set {key}")
                p = int(p)
            elif not isinstance(node, dict):
                raise SceneError(f"{'.'.join(parts[:i])} is not a mapping", key=f"--set {key}")
            if last:
                node[p] = value
            else:
                if isinstance(node, dict) and not isinstance(node.get(p), (dict, list)):
                    node[p] = {}
                node = node[p]
    return out


def resolve_config(raw: dict, path) -> dict:
    """Validate a raw config and fill in defaults: the fully resolved config (plain YAML types).

    Paths are made absolute; string targets are read (``bundle:NAME`` is the scene bundle's
    ``targets/NAME.yaml``, with its ground truth ``gt/NAME.exr`` where present); every lighting
    is validated. ``resolve_config(resolved) == resolved``.
    """
    from .scene import _Ctx, _join, _load_yaml, parse_lighting

    path = os.fspath(path)
    base = os.path.dirname(os.path.abspath(path))
    ctx = _Ctx(path)
    d = ctx.mapping(raw, "")
    ctx.keys(d, _TOP_KEYS, ("scene",), "")
    out: dict = {}
    name = d.get("name")
    out["name"] = os.path.splitext(os.path.basename(path))[0] if name is None else \
        ctx.string(name, "name", "a run name")
    if any(c in out["name"] for c in "/\\") or out["name"] in (".", ".."):
        ctx.fail("name", f"expected a name usable as a folder, got {out['name']!r}")

    scene = ctx.string(d["scene"], "scene", "a scene.yaml path or 'bundled:demo'")
    if scene.startswith(BUNDLED_PREFIX):
        try:
            scene_path = bundled_scene(scene[len(BUNDLED_PREFIX):])
        except SceneError as exc:
            ctx.fail("scene", exc.detail)
        out["scene"] = scene
    else:
        scene_path = os.path.abspath(os.path.join(base, scene))
        out["scene"] = scene_path
    bundle = os.path.dirname(scene_path) if not os.path.isdir(scene_path) else scene_path

    out["original"] = "given" if d.get("original") is None else \
        ctx.choice(d["original"], "original", ("given", "fit", "crude"))
    out["interreflection"] = "auto" if d.get("interreflection") is None else \
        ctx.choice(d["interreflection"], "interreflection", ("auto", "on", "off"))

    b = {} if d.get("bake") is None else ctx.mapping(d["bake"], "bake")
    ctx.keys(b, _BAKE_KEYS, (), "bake")
    bake = {"sun_samples": 64, "sky_samples": 0, "seed": 0}
    for k in _BAKE_KEYS:
        if b.get(k) is not None:
            v = b[k]
            lo = 1 if k == "sun_samples" else 0
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                ctx.fail(f"bake.{k}", f"expected an integer >= {lo}, got {v!r}")
            bake[k] = int(v)
    out["bake"] = bake

    s = 1.0 if d.get("resolution_scale") is None else ctx.number(d["resolution_scale"], "resolution_scale")
    if not 0 < s <= 1:
        ctx.fail("resolution_scale", f"expected a number in (0, 1], got {s:g}")
    out["resolution_scale"] = s

    targets = [] if d.get("targets") is None else d["targets"]
    if not isinstance(targets, (list, tuple)):
        ctx.fail("targets", "expected a list of lightings (mappings), lighting file paths or 'bundle:NAME'")
    resolved_targets = []
    for i, t in enumerate(targets):
        key = f"targets[{i}]"
        if isinstance(t, str):
            if t.startswith(BUNDLE_TARGET_PREFIX):
                tname = t[len(BUNDLE_TARGET_PREFIX):]
                tpath = os.path.join(bundle, "targets", f"{tname}.yaml")
                if not os.path.isfile(tpath):
                    have = sorted(os.path.splitext(f)[0] for f in os.listdir(os.path.join(bundle, "targets"))) \
                        if os.path.isdir(os.path.join(bundle, "targets")) else []
                    ctx.fail(key, f"the scene bundle has no target {tname!r} (has: {', '.join(have) or 'none'})")
                gt = os.path.join(bundle, "gt", f"{tname}.exr")
                gt = gt if os.path.isfile(gt) else None
            else:
                tpath = os.path.abspath(os.path.join(base, t))
                tname, gt = os.path.splitext(os.path.basename(tpath))[0], None
            try:
                block = _load_yaml(tpath)
                parse_lighting(block, tpath, "")
            except SceneError as exc:
                ctx.fail(key, str(exc).rstrip("."))
            item = {"name": tname, **{k: block[k] for k in ("ambient", "lights") if k in block}}
            if gt is not None:
                item["gt"] = gt
        else:
            t = ctx.mapping(t, key)
            ctx.keys(t, _TARGET_KEYS, (), key)
            parse_lighting({k: t[k] for k in ("ambient", "lights") if k in t}, path, key)
            tname = f"target{i}" if t.get("name") is None else ctx.string(t["name"], _join(key, "name"), "a name")
            item = {"name": tname}
            item.update({k: t[k] for k in ("ambient", "lights") if t.get(k) is not None})
            if t.get("gt") is not None:
                item["gt"] = os.path.abspath(os.path.join(base, ctx.string(t["gt"], _join(key, "gt"), "an image path")))
        if any(r["name"] == item["name"] for r in resolved_targets):
            ctx.fail(key, f"duplicate target name {item['name']!r} (give each target a distinct 'name')")
        resolved_targets.append(item)
    out["targets"] = resolved_targets

    if d.get("sweep") is not None:
        w = ctx.mapping(d["sweep"], "sweep")
        ctx.keys(w, _SWEEP_KEYS, ("type", "steps", "elevation_deg", "irradiance"), "sweep")
        sw = {"type": ctx.choice(w["type"], "sweep.type", ("sun_azimuth",))}
        steps = w["steps"]
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            ctx.fail("sweep.steps", f"expected an integer >= 1, got {steps!r}")
        sw["start_deg"] = 0.0 if w.get("start_deg") is None else ctx.number(w["start_deg"], "sweep.start_deg")
        sw["stop_deg"] = 360.0 if w.get("stop_deg") is None else ctx.number(w["stop_deg"], "sweep.stop_deg")
        sw["steps"] = steps
        el = ctx.number(w["elevation_deg"], "sweep.elevation_deg")
        if not -90 < el < 90:
            ctx.fail("sweep.elevation_deg", f"expected degrees in (-90, 90), got {el:g}")
        sw["elevation_deg"] = el
        sw["irradiance"] = ctx.vector(w["irradiance"], 3, "sweep.irradiance", "[r, g, b]", nonneg=True).tolist()
        if w.get("ambient") is not None:
            sw["ambient"] = ctx.vector(w["ambient"], 3, "sweep.ambient", "[r, g, b]", nonneg=True).tolist()
        a = 0.53 if w.get("angular_diameter_deg") is None else ctx.number(w["angular_diameter_deg"],
                                                                          "sweep.angular_diameter_deg")
        if not 0 <= a < 20:
            ctx.fail("sweep.angular_diameter_deg", f"expected degrees in [0, 20), got {a:g}")
        sw["angular_diameter_deg"] = a
        fps = 10.0 if w.get("fps") is None else ctx.number(w["fps"], "sweep.fps")
        if fps <= 0:
            ctx.fail("sweep.fps", f"expected a positive frame rate, got {fps:g}")
        sw["fps"] = fps
        exr = False if w.get("exr") is None else w["exr"]
        if not isinstance(exr, bool):
            ctx.fail("sweep.exr", f"expected true or false, got {exr!r}")
        sw["exr"] = exr
        sw["video"] = "gif" if w.get("video") is None else ctx.choice(w["video"], "sweep.video", _VIDEO_FORMATS)
        out["sweep"] = sw
    if not out["targets"] and "sweep" not in out:
        ctx.fail("targets", "the config has neither 'targets' nor a 'sweep': nothing to relight")

    spec = {} if d.get("specular") is None else ctx.mapping(d["specular"], "specular")
    out["specular"] = {}
    for part, p in spec.items():
        key = f"specular.{part}"
        p = ctx.mapping(p, key)
        ctx.keys(p, _SPECULAR_KEYS, ("color",), key)
        color = ctx.vector(p["color"], 3, f"{key}.color", "[r, g, b] in [0, 1]", nonneg=True)
        if np.any(color > 1):
            ctx.fail(f"{key}.color", f"expected a reflectance [r, g, b] in [0, 1], got {color.tolist()}")
        item = {"color": color.tolist()}
        has_m, has_r = p.get("shininess") is not None, p.get("roughness") is not None
        if has_m == has_r:
            ctx.fail(key, "expected exactly one of 'shininess' (Blinn-Phong exponent) or 'roughness' (0 < r <= 1)")
        if has_m:
            m = ctx.number(p["shininess"], f"{key}.shininess")
            if m <= 0:
                ctx.fail(f"{key}.shininess", f"expected a positive exponent, got {m:g}")
            item["shininess"] = m
        else:
            r = ctx.number(p["roughness"], f"{key}.roughness")
            if not 0 < r <= 1:
                ctx.fail(f"{key}.roughness", f"expected a roughness in (0, 1], got {r:g}")
            item["roughness"] = r
        out["specular"][str(part)] = item

    figs = [] if d.get("figures") is None else d["figures"]
    if not isinstance(figs, (list, tuple)):
        ctx.fail("figures", f"expected a list of figure names ({', '.join(_FIGURES)})")
    out["figures"] = [ctx.choice(f, f"figures[{i}]", _FIGURES) for i, f in enumerate(figs)]
    m = True if d.get("metrics") is None else d["metrics"]
    if not isinstance(m, bool):
        ctx.fail("metrics", f"expected true or false, got {m!r}")
    out["metrics"] = m
    return out


def scene_path_of(cfg: dict) -> str:
    s = cfg["scene"]
    return bundled_scene(s[len(BUNDLED_PREFIX):]) if s.startswith(BUNDLED_PREFIX) else s


# ----------------------------------------------------------------------------- scene helpers
def _resize(img: np.ndarray, w: int, h: int) -> np.ndarray:
    import cv2

    return cv2.resize(np.ascontiguousarray(img, np.float32), (w, h), interpolation=cv2.INTER_AREA)


def scale_scene(scene, s: float):
    """The scene seen by a camera downscaled by ``s <= 1``: ``K`` scaled (pixel centres stay at
    integer coordinates), the photo resized with ``cv2.INTER_AREA`` (masks: area > 1/2)."""
    from .camera import Camera

    if s >= 1:
        return scene
    cam = scene.camera
    W, H = max(1, round(cam.width * s)), max(1, round(cam.height * s))
    sx, sy = W / cam.width, H / cam.height
    K = cam.K.copy()
    K[0, :2] *= sx
    K[1, 1] *= sy
    K[0, 2] = sx * (cam.K[0, 2] + 0.5) - 0.5
    K[1, 2] = sy * (cam.K[1, 2] + 0.5) - 0.5
    camera = Camera(K=K, R=cam.R, t=cam.t, width=W, height=H, dist=cam.dist)
    photo = _resize(scene.photo, W, H).reshape(H, W, 3)
    invalid = _resize(scene.photo_invalid.astype(np.float32), W, H) > 0
    cal = scene.calibration
    if cal is not None and cal.mask is not None:
        cal = dataclasses.replace(cal, mask=_resize(cal.mask.astype(np.float32), W, H) > 0.5)
    return dataclasses.replace(scene, camera=camera, photo=photo, photo_invalid=invalid, calibration=cal)


def sweep_lightings(sw: dict, ambient) -> list:
    """``(azimuth_deg, Lighting)`` per sweep step; azimuth from +x toward +y, elevation above
    the z = 0 plane (the bundled scene's up is +z); ``stop_deg`` excluded for a full circle."""
    from .lights import Lighting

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


# ----------------------------------------------------------------------------- running
class _Progress:
    """A one-line progress indicator on stderr (``label  3/36  1.2 s``)."""

    def __init__(self, label: str, total: int):
        self.label, self.total, self.t0 = label, total, time.perf_counter()

    def update(self, i: int):
        sys.stderr.write(f"\r{self.label} {i}/{self.total}  {time.perf_counter() - self.t0:.1f} s")
        if i >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _new_run_dir(root: str, name: str) -> str:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    parent = os.path.join(root, name)
    os.makedirs(parent, exist_ok=True)
    for k in range(1000):
        d = os.path.join(parent, stamp if k == 0 else f"{stamp}-{k}")
        try:
            os.mkdir(d)
            return d
        except FileExistsError:
            continue
    raise SceneError("cannot create a fresh run folder", path=parent)


def _write_text(path: str, text: str):
    from .io import atomic_path

    with atomic_path(path) as tmp, open(tmp, "x", encoding="utf-8") as fh:
        fh.write(text)


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _median_ms(fn, n: int) -> float:
    import jax

    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e3)


def _srgb8(frame) -> np.ndarray:
    from .io import linear_to_srgb

    return np.round(np.clip(linear_to_srgb(np.clip(frame, 0, 1)), 0, 1) * 255).astype(np.uint8)


def _write_gif(path: str, frames: list, fps: float):
    from PIL import Image

    from .io import atomic_path

    imgs = [Image.fromarray(_srgb8(f)) for f in frames]
    with atomic_path(path) as tmp:
        imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=int(round(1000 / fps)),
                     loop=0)


def _write_mp4(path: str, frames: list, fps: float):
    """MPEG-4 Part 2 (``mp4v``) through OpenCV's bundled FFmpeg. Odd sizes are padded to even by
    repeating the last row/column (common decoders expect even dimensions, as 4:2:0 chroma does)."""
    import contextlib

    import cv2

    from .io import atomic_path

    H, W = frames[0].shape[:2]
    He, We = H + H % 2, W + W % 2
    with atomic_path(path) as tmp:
        # FFmpeg picks the container from the extension, which atomic_path's temporary lacks
        tmp_mp4 = tmp + ".mp4"
        writer = cv2.VideoWriter(tmp_mp4, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (We, He))
        try:
            if not writer.isOpened():
                raise SceneError("OpenCV cannot open an 'mp4v' video writer here (use sweep.video: gif)", path=path)
            for f in frames:
                img = np.pad(_srgb8(f), ((0, He - H), (0, We - W), (0, 0)), mode="edge")
                writer.write(np.ascontiguousarray(img[..., ::-1]))  # OpenCV wants BGR
            writer.release()
            os.replace(tmp_mp4, tmp)
        finally:
            writer.release()
            with contextlib.suppress(OSError):
                os.remove(tmp_mp4)


def run_config(path, overrides=(), outdir: str | None = None) -> str:
    """Run the experiment of config ``path`` (with ``--set`` ``overrides``); returns the run folder
    ``{outdir or 'outputs'}/{name}/{timestamp}/``."""
    import jax

    from .bake import BakeOptions
    from .figures import ratio_figure
    from .io import read_image, write_image
    from .metrics import psnr_srgb, rel_l1
    from .pipeline import estimate_lighting, prepare
    from .scene import _Ctx, lighting_to_yaml_dict, load_scene, parse_lighting, save_lighting
    from .specular import SpecularParams, glossy_relight

    path = os.fspath(path)
    cfg = resolve_config(apply_overrides(load_config(path), overrides), path)
    timings: dict = {}
    t0 = time.perf_counter()
    scene = scale_scene(load_scene(scene_path_of(cfg)), cfg["resolution_scale"])
    timings["load_s"] = time.perf_counter() - t0
    names = scene.mesh.part_names
    for part in cfg["specular"]:
        if part not in names:
            _Ctx(path).fail(f"specular.{part}", f"the scene's mesh has no part {part!r}; parts: {', '.join(names)}")
    if cfg["original"] == "given" and scene.lighting is None:
        _Ctx(path).fail("original", "the scene has no 'lighting' block to use as the given original lighting "
                        "(use original: fit or crude)")

    run_dir = _new_run_dir(outdir or "outputs", cfg["name"])
    _write_text(os.path.join(run_dir, "config.yaml"), yaml.safe_dump(cfg, sort_keys=False, default_flow_style=None))
    H, W = scene.camera.height, scene.camera.width
    metrics: dict = {"name": cfg["name"], "scene": scene_path_of(cfg), "width": W, "height": H,
                     "triangles": int(scene.mesh.num_triangles), "timings": timings, "targets": {}}

    t0 = time.perf_counter()
    if cfg["original"] == "given":
        original = scene.lighting
    else:
        from .calibrate import NotIdentifiable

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

    bar = _Progress(f"{cfg['name']}: targets", len(cfg["targets"])) if cfg["targets"] else None
    for i, t in enumerate(cfg["targets"]):
        name = t["name"]
        lighting = parse_lighting({k: t[k] for k in ("ambient", "lights") if k in t}, path, f"targets[{i}]")
        t1 = time.perf_counter()
        img, aux = relight(lighting)
        img = np.asarray(img)
        entry = {"first_call_s": time.perf_counter() - t1,
                 "frame_ms": _median_ms(lambda: relight(lighting)[0], TIMING_FRAMES),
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
                gt = _resize(gt, W, H).reshape(H, W, 3)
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
        bar = _Progress(f"{cfg['name']}: sweep", len(steps))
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
            _write_gif(os.path.join(run_dir, "sweep.gif"), frames, sw["fps"])
        if sw["video"] in ("mp4", "both"):
            _write_mp4(os.path.join(run_dir, "sweep.mp4"), frames, sw["fps"])
        metrics["sweep"] = {"frames": len(frames), "azimuth_deg": [a for a, _ in steps],
                            "frame_ms_median": float(np.median(ms[1:] if len(ms) > 1 else ms)),
                            "first_frame_ms": ms[0]}
    timings["total_s"] = sum(v for k, v in timings.items() if k.endswith("_s"))
    _write_text(os.path.join(run_dir, "metrics.json"), json.dumps(metrics, indent=2, default=_jsonable))
    return run_dir


# ----------------------------------------------------------------------------- CLI
def cmd_run(args) -> int:
    run_dir = run_config(args.config, args.set, args.output)
    print(f"wrote {run_dir}/")
    return 0


def add_parser(subparsers):
    """Register ``relightjax run CONFIG.yaml [-o DIR] [--set key=value ...]``."""
    p = subparsers.add_parser("run", help="run an experiment config (configs/*.yaml): relight, sweep, figures, metrics")
    p.add_argument("config", help="experiment CONFIG.yaml (docs/experiments.md)")
    p.add_argument("-o", "--output", default=None,
                   help="root folder of the runs (default ./outputs): writes DIR/NAME/TIMESTAMP/")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (YAML-parsed), e.g. --set resolution_scale=0.5 "
                        "--set bake.sun_samples=16 (repeatable)")
    p.set_defaults(func=cmd_run)
    return p
