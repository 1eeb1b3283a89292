"""The ``relight`` kind's schema: a scene, the original lighting, targets and/or a sun sweep.

A config names a scene bundle, the original lighting (given, or estimated with crude/fit),
bake options, target lightings and/or a sun sweep, per-part specular parameters (the paper's
section 6) and which figures and metrics to write (docs/experiments.md). It is validated as
strictly as a scene file: unknown keys are :class:`~relightjax.errors.SceneError` naming the
file and dotted key. The kind's run is :mod:`relightjax.experiment.relight_run`.
"""

from __future__ import annotations

import os

import numpy as np

from ..config import Context, join_key, load_yaml
from ..errors import SceneError

BUNDLED_PREFIX = "bundled:"
BUNDLE_TARGET_PREFIX = "bundle:"
TOP_KEYS = ("kind", "name", "scene", "original", "interreflection", "bake", "resolution_scale", "targets", "sweep",
            "specular", "figures", "metrics")
_BAKE_KEYS = ("sun_samples", "sky_samples", "seed")
_TARGET_KEYS = ("name", "ambient", "lights", "gt")
_SWEEP_KEYS = ("type", "start_deg", "stop_deg", "steps", "elevation_deg", "irradiance", "ambient",
               "angular_diameter_deg", "fps", "exr", "video")
VIDEO_FORMATS = ("gif", "mp4", "both")
_SPECULAR_KEYS = ("color", "shininess", "roughness")
FIGURES = ("fig3",)


def bundled_scene(name: str) -> str:
    """The ``scene.yaml`` of a packaged scene (``bundled:demo``; :func:`relightjax.demo.demo_scene_path`,
    found without importing the demo's pipeline)."""
    from importlib import resources

    if name != "demo":
        raise SceneError(f"unknown bundled scene {name!r} (available: demo)", key="scene")
    return str(resources.files("relightjax") / "data" / "demo" / "scene.yaml")


def run_name(d: dict, path: str, ctx: Context) -> str:
    """The run's folder name: ``name`` or the config file's stem (every kind)."""
    name = d.get("name")
    out = os.path.splitext(os.path.basename(path))[0] if name is None else ctx.string(name, "name", "a run name")
    if any(c in out for c in "/\\") or out in (".", ".."):
        ctx.fail("name", f"expected a name usable as a folder, got {out!r}")
    return out


def resolve(raw: dict, path) -> dict:
    """Validate a raw config and fill in defaults: the fully resolved config (plain YAML types).

    Paths are made absolute; string targets are read (``bundle:NAME`` is the scene bundle's
    ``targets/NAME.yaml``, with its ground truth ``gt/NAME.exr`` where present); every lighting
    is validated. ``resolve_config(resolved) == resolved``.
    """
    path = os.fspath(path)
    base = os.path.dirname(os.path.abspath(path))
    ctx = Context(path)
    d = ctx.mapping(raw, "")
    ctx.keys(d, TOP_KEYS, ("scene",), "")
    out: dict = {"kind": "relight", "name": run_name(d, path, ctx)}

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
    ir = d.get("interreflection")
    ir = {False: "off", True: "on"}.get(ir, ir) if isinstance(ir, bool) else ir  # YAML 1.1 reads off/on as booleans
    out["interreflection"] = "auto" if ir is None else ctx.choice(ir, "interreflection", ("auto", "on", "off"))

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
    if targets:
        from ..scene import parse_lighting  # after the cheap checks: it loads colour-science and trimesh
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
                block = load_yaml(tpath)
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
            tname = f"target{i}" if t.get("name") is None else ctx.string(t["name"], join_key(key, "name"), "a name")
            item = {"name": tname}
            item.update({k: t[k] for k in ("ambient", "lights") if t.get(k) is not None})
            if t.get("gt") is not None:
                item["gt"] = os.path.abspath(os.path.join(base, ctx.string(t["gt"], join_key(key, "gt"), "an image path")))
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
        sw["video"] = "gif" if w.get("video") is None else ctx.choice(w["video"], "sweep.video", VIDEO_FORMATS)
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
        ctx.fail("figures", f"expected a list of figure names ({', '.join(FIGURES)})")
    out["figures"] = [ctx.choice(f, f"figures[{i}]", FIGURES) for i, f in enumerate(figs)]
    m = True if d.get("metrics") is None else d["metrics"]
    if not isinstance(m, bool):
        ctx.fail("metrics", f"expected true or false, got {m!r}")
    out["metrics"] = m
    return out


def scene_path_of(cfg: dict) -> str:
    s = cfg["scene"]
    return bundled_scene(s[len(BUNDLED_PREFIX):]) if s.startswith(BUNDLED_PREFIX) else s


