"""The experiment kinds that compare with Mitsuba 3 renders (the optional ``reference`` extra):
``accuracy``, ``interreflection``, ``runtime_vs_error`` and ``crude_vs_fitted``.

Each kind's schema is its library's defaults (:mod:`relightjax.reference.accuracy`,
:mod:`~relightjax.reference.indirect_eval`, :mod:`~relightjax.reference.runtime`,
:mod:`~relightjax.reference.crude_vs_fitted`): a key the defaults lack is refused with the file
and dotted key, and so is a value of the wrong type. Paths are relative to the config file.
Every kind writes its JSON report, figure and Markdown into the run folder; ``json``,
``markdown`` and ``figure`` (where the kind has them) name further copies, usually the pages of
``docs/`` (``markdown`` is updated between its markers only), and ``null`` writes none.
``out_dir`` is the cache of rendered bundles, reused while their fingerprint matches (``null``:
inside the run folder). ``only`` picks a subset of ``scenes``; ``force`` re-renders bundles.
The reference modules are imported only when a kind runs or resolves, so the core never
imports them.
"""

from __future__ import annotations

import copy
import os
import time

from ..config import Context, check_keys, describe, join_key
from ..errors import SceneError
from .registry import Kind, register
from .relight_config import BUNDLED_PREFIX, bundled_scene, run_name
from .runs import write_json, write_text

_DOC_KEYS = ("json", "markdown", "figure")


def _reference(module: str):
    import importlib

    return importlib.import_module(f"relightjax.reference.{module}")


def _need_mitsuba(kind: str) -> None:
    """Refuse before anything is written when the renderer of the bundles is missing."""
    import importlib.util

    if importlib.util.find_spec("mitsuba") is None:
        raise SceneError(f"the {kind} experiment renders its bundles with Mitsuba 3, which is not installed "
                         "(pip install 'relightjax[reference]')")


def _log():
    t0 = time.perf_counter()
    return lambda m: print(f"{time.perf_counter() - t0:7.1f}s {m}", flush=True)


def _abs(ctx: Context, d: dict, key: str, base: str, default=None):
    """``d[key]`` as an absolute path (relative to the config's folder), or ``default`` when absent/null."""
    v = d.get(key)
    if v is None:
        return default
    return os.path.abspath(os.path.join(base, ctx.string(v, key, "a path")))


def _common(ctx: Context, d: dict, path: str, kind: str, defaults: dict, extra: dict, open_keys=("scenes",)) -> dict:
    """Check ``d`` against ``defaults`` + ``extra`` (+ kind and name); the resolved start."""
    allowed = {"kind": None, "name": None, **defaults, **extra}
    check_keys(ctx, d, allowed, "", open_keys)
    return {"kind": kind, "name": run_name(d, path, ctx)}


def _only(ctx: Context, d: dict, scenes: dict):
    v = d.get("only")
    if v is None:
        return None
    if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) for x in v):
        ctx.fail("only", f"expected a list of scene names, got {describe(v)}")
    for i, x in enumerate(v):
        if x not in scenes:
            ctx.fail(f"only[{i}]", f"no scene {x!r} in 'scenes' (has: {', '.join(scenes) or 'none'})")
    return list(v)


def _flag(ctx: Context, d: dict, key: str, default):
    v = d.get(key, default)
    if v is not None and not isinstance(v, bool):
        ctx.fail(key, f"expected true or false, got {describe(v)}")
    return v


def _check_scenes(ctx: Context, scenes, scene_keys, sub_defaults: dict) -> dict:
    scenes = {} if scenes is None else ctx.mapping(scenes, "scenes")
    for name, sc in scenes.items():
        key = join_key("scenes", name)
        sc = {} if sc is None else ctx.mapping(sc, key)
        ctx.keys(sc, tuple(sorted(scene_keys)), (), key)
        for k, dv in sub_defaults.items():
            if sc.get(k) is not None:
                check_keys(ctx, sc[k], dv, join_key(key, k), ("options",))
        if sc.get("options") is not None:
            ctx.mapping(sc["options"], join_key(key, "options"))
    return scenes


# ------------------------------------------------------------------------------------------ accuracy
_ACC_EXTRA = {"only": None, "force": False, "override_vertex": None, "override_diagnostics": None}


def _resolve_accuracy(raw: dict, path: str, kind: str = "accuracy", extra=None, drop=()) -> dict:
    acc = _reference("accuracy")
    ctx, base = Context(path), os.path.dirname(os.path.abspath(path))
    d = ctx.mapping(raw, "")
    extra = dict(_ACC_EXTRA) if extra is None else extra
    out = _common(ctx, d, path, kind, {k: v for k, v in acc.DEFAULTS.items() if k not in drop}, extra)
    _check_scenes(ctx, d.get("scenes"), acc.SCENE_KEYS,
                  {k: acc.DEFAULTS[k] for k in ("bake", "vertex", "diagnostics")})
    lib = {k: v for k, v in d.items() if k in acc.DEFAULTS and k not in ("out_dir",) + _DOC_KEYS}
    cfg = acc.load_config(None, lib)
    for k in ("out_dir",) + _DOC_KEYS:
        cfg[k] = _abs(ctx, d, k, base)
    out.update({k: v for k, v in cfg.items() if k not in drop})
    out["only"] = _only(ctx, d, cfg["scenes"])
    for k in ("force", "override_vertex", "override_diagnostics"):
        if k in extra:
            out[k] = _flag(ctx, d, k, extra[k])
    return out


def _lib_config(cfg: dict, defaults: dict, run_dir: str) -> dict:
    lib = {k: copy.deepcopy(cfg[k]) for k in defaults if k in cfg}
    lib["out_dir"] = cfg["out_dir"] or os.path.join(run_dir, "bundles")
    return lib


def _run_accuracy(cfg: dict, path: str, open_run) -> None:
    acc = _reference("accuracy")
    _need_mitsuba("accuracy")
    run_dir, log = open_run(), _log()
    lib = _lib_config(cfg, acc.DEFAULTS, run_dir)
    for name in list(lib["scenes"]):
        sc = lib["scenes"][name] = dict(lib["scenes"][name] or {})
        for key, flag in (("vertex", cfg["override_vertex"]), ("diagnostics", cfg["override_diagnostics"])):
            if flag is not None:
                sc[key] = dict(sc.get(key) or {}, enabled=flag)
    load0, start = os.getloadavg()[0], time.strftime("%H:%M:%S")
    report = acc.run(lib, scenes=cfg["only"], log=log, force=cfg["force"])
    report["machine"] = (f"{os.cpu_count()} CPUs, 1-min load average {load0:.1f} at the start and "
                         f"{os.getloadavg()[0]:.1f} at the end")
    report["started"], report["command"] = start, open_run.command
    for out in (os.path.join(run_dir, "accuracy.json"), cfg["json"]):
        if out:
            _write_json(out, acc.strip_images(report))
    for fig in (os.path.join(run_dir, "accuracy_errors.png"), cfg["figure"]):
        if fig:
            acc.error_figure(report, fig)
    write_text(os.path.join(run_dir, "accuracy.md"), acc.markdown_tables(report) + "\n")
    if cfg["markdown"]:
        acc.write_markdown(report, cfg["markdown"])
    log(f"wrote {run_dir}" + "".join(f", {cfg[k]}" for k in _DOC_KEYS if cfg[k]))


def _write_json(path: str, data) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)  # a copy outside the run folder: docs/, outputs/
    write_json(path, data)


# ----------------------------------------------------------------------------------- interreflection
def _resolve_interreflection(raw: dict, path: str) -> dict:
    ctx = Context(path)
    d = dict(ctx.mapping(raw, ""))
    transport = d.pop("transport", None)
    out = _resolve_accuracy(d, path, "interreflection", {"only": None, "force": False}, drop=("figure",))
    t = {} if transport is None else ctx.mapping(transport, "transport")
    if t:
        import dataclasses

        from ..transport import TransportOptions

        names = tuple(f.name for f in dataclasses.fields(TransportOptions))
        ctx.keys(t, names, (), "transport")
    out["transport"] = copy.deepcopy(t)
    return out


def _run_interreflection(cfg: dict, path: str, open_run) -> None:
    acc, ev = _reference("accuracy"), _reference("indirect_eval")
    _need_mitsuba("interreflection")
    run_dir, log = open_run(), _log()
    lib = _lib_config(cfg, acc.DEFAULTS, run_dir)
    lib["transport"] = cfg["transport"]
    rep = ev.run(lib, scenes=cfg["only"], log=log, force=cfg["force"])
    rep["command"] = open_run.command
    for out in (os.path.join(run_dir, "interreflection.json"), cfg["json"]):
        if out:
            _write_json(out, rep)
    write_text(os.path.join(run_dir, "interreflection.md"), ev.markdown(rep))
    if cfg["markdown"]:
        ev.write_tables(rep, cfg["markdown"])
    log(f"wrote {run_dir}")


# ---------------------------------------------------------------------------------- runtime_vs_error
def _resolve_runtime(raw: dict, path: str) -> dict:
    rve = _reference("runtime")
    ctx, base = Context(path), os.path.dirname(os.path.abspath(path))
    d = ctx.mapping(raw, "")
    defaults = {k: v for k, v in rve.DEFAULTS.items() if k != "small"}
    out = _common(ctx, d, path, "runtime_vs_error", defaults, {"only": None})
    _check_scenes(ctx, d.get("scenes"), rve.SCENE_KEYS, {k: defaults[k] for k in ("base", "grid")})
    lib = {k: v for k, v in d.items() if k in defaults and k not in ("out_dir", "reuse_dirs") + _DOC_KEYS}
    cfg = rve.load_config(None, overrides=lib)
    cfg.pop("small", None)
    for k in ("out_dir",) + _DOC_KEYS:
        cfg[k] = _abs(ctx, d, k, base)
    reuse = d.get("reuse_dirs") or []
    cfg["reuse_dirs"] = [os.path.abspath(os.path.join(base, ctx.string(x, f"reuse_dirs[{i}]", "a folder")))
                         for i, x in enumerate(reuse)]
    out.update(cfg)
    out["only"] = _only(ctx, d, cfg["scenes"])
    return out


def _run_runtime(cfg: dict, path: str, open_run) -> None:
    rve = _reference("runtime")
    _need_mitsuba("runtime_vs_error")
    run_dir, log = open_run(), _log()
    lib = {k: copy.deepcopy(v) for k, v in cfg.items() if k not in ("kind", "name", "only")}
    lib["out_dir"] = cfg["out_dir"] or run_dir
    if cfg["only"]:
        lib["scenes"] = {k: v for k, v in lib["scenes"].items() if k in cfg["only"]}
    report = rve.run(lib, log=log)
    report["command"] = open_run.command
    fig = os.path.join(run_dir, "runtime_vs_error.png")
    for out in (os.path.join(run_dir, "runtime_vs_error.json"), cfg["json"]):
        if out:
            _write_json(out, report)
    rve.figure(report, fig)
    write_text(os.path.join(run_dir, "runtime_vs_error.md"), rve.markdown(report, "runtime_vs_error.png") + "\n")
    if cfg["figure"]:
        rve.figure(report, cfg["figure"])
    if cfg["markdown"]:
        f = cfg["figure"] or fig
        rve.write_section(cfg["markdown"], rve.markdown(report, os.path.relpath(f, os.path.dirname(cfg["markdown"]))))
    log(f"wrote {run_dir}" + "".join(f", {cfg[k]}" for k in _DOC_KEYS if cfg[k]))


# ----------------------------------------------------------------------------------- crude_vs_fitted
_CONDITION = {"name": "", "noise": 0.0, "jpeg": 0}
_FIT = {"name": "", "indirect": "", "margin": 0, "face_margin": 0, "conditions": []}
_VARIANT = {"name": "", "builder": "", "card_size": 0.0, "max_depth": 0, "spp": 0, "targets": True, "width": 0,
            "height": 0, "fits": []}
_CVF = {"bundles": ["bundled:demo"], "conditions": [{"name": "clean"}], "fits": None, "margin": 0, "face_margin": 0,
        "variants": [], "seed": 0, "sun_samples": 64, "output": None, "markdown": None}


def _items(ctx: Context, v, key: str, schema: dict) -> list:
    if not isinstance(v, (list, tuple)):
        ctx.fail(key, f"expected a list of mappings, got {describe(v)}")
    out = []
    for i, item in enumerate(v):
        k = f"{key}[{i}]"
        check_keys(ctx, ctx.mapping(item, k), schema, k)
        if item.get("name") is None:
            ctx.fail(join_key(k, "name"), "missing required key")
        if key.endswith("fits") and item.get("indirect") is not None:
            ctx.choice(item["indirect"], join_key(k, "indirect"), ("scene", "sky", "ground", "none"))
        if "fits" in item and item["fits"] is not None:
            item = dict(item, fits=_items(ctx, item["fits"], join_key(k, "fits"), _FIT))
        out.append(copy.deepcopy(item))
    return out


def _resolve_cvf(raw: dict, path: str) -> dict:
    cvf = _reference("crude_vs_fitted")
    ctx, base = Context(path), os.path.dirname(os.path.abspath(path))
    d = ctx.mapping(raw, "")
    out = _common(ctx, d, path, "crude_vs_fitted", {**_CVF, "fits": []}, {})
    bundles = _CVF["bundles"] if d.get("bundles") is None else d["bundles"]
    if not isinstance(bundles, (list, tuple)):
        ctx.fail("bundles", f"expected a list of bundle folders or 'bundled:demo', got {describe(bundles)}")
    res = []
    for i, b in enumerate(bundles):
        b = ctx.string(b, f"bundles[{i}]", "a bundle folder or 'bundled:demo'")
        if b.startswith(BUNDLED_PREFIX):
            try:
                bundled_scene(b[len(BUNDLED_PREFIX):])
            except SceneError as exc:
                ctx.fail(f"bundles[{i}]", exc.detail)
            res.append(b)
        else:
            res.append(os.path.abspath(os.path.join(base, b)))
    out["bundles"] = res
    out["conditions"] = _items(ctx, d.get("conditions") or _CVF["conditions"], "conditions", _CONDITION)
    fits = d.get("fits")
    out["fits"] = [dict(f) for f in cvf.DEFAULT_FITS] if fits is None else _items(ctx, fits, "fits", _FIT)
    out["variants"] = _items(ctx, d.get("variants") or [], "variants", _VARIANT)
    for k in ("margin", "face_margin", "seed"):
        v = d.get(k, _CVF[k]) if d.get(k) is not None else _CVF[k]
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            ctx.fail(k, f"expected an integer >= 0, got {describe(v)}")
        out[k] = v
    v = _CVF["sun_samples"] if d.get("sun_samples") is None else d["sun_samples"]
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        ctx.fail("sun_samples", f"expected an integer >= 1, got {describe(v)}")
    out["sun_samples"] = v
    out["output"] = _abs(ctx, d, "output", base)
    out["markdown"] = _abs(ctx, d, "markdown", base)
    return out


def _run_cvf(cfg: dict, path: str, open_run) -> None:
    cvf = _reference("crude_vs_fitted")
    if cfg["variants"]:
        _need_mitsuba("crude_vs_fitted (its variants)")
    run_dir, log = open_run(), _log()
    kw = {k: cfg[k] for k in ("seed", "sun_samples", "margin", "face_margin")}
    rows, t0 = [], time.perf_counter()
    for b in cfg["bundles"]:
        folder = os.path.dirname(bundled_scene(b[len(BUNDLED_PREFIX):])) if b.startswith(BUNDLED_PREFIX) else b
        if not os.path.exists(os.path.join(folder, "scene.yaml")):
            log(f"skipping {b}: no scene.yaml (generate it first)")
            continue
        rows += cvf.evaluate_bundle(folder, cfg["conditions"], fits=cfg["fits"], log=log, **kw)
    for spec in cfg["variants"]:
        folder = cvf.render_variant(spec, os.path.join(cfg["output"] or run_dir, "variants"), log=log)
        rows += cvf.evaluate_bundle(folder, [{"name": "clean"}], fits=spec.get("fits") or cfg["fits"], log=log, **kw)
    write_json(os.path.join(run_dir, "results.json"), rows)
    md = cvf.report_markdown(rows, cfg["fits"], cfg["margin"], cfg["face_margin"], time.perf_counter() - t0,
                             open_run.command)
    write_text(os.path.join(run_dir, "crude_vs_fitted.md"), md)
    if cfg["markdown"]:
        cvf.write_report(cfg["markdown"], md)
    log(f"wrote {run_dir}" + (f", {cfg['markdown']}" if cfg["markdown"] else ""))


register(Kind("accuracy", _resolve_accuracy, _run_accuracy,
              "relighting Mitsuba-rendered scene families against Mitsuba's renders (docs/accuracy.md)"))
register(Kind("interreflection", _resolve_interreflection, _run_interreflection,
              "interreflection off / on / auto against Mitsuba (docs/interreflection.md)"))
register(Kind("runtime_vs_error", _resolve_runtime, _run_runtime,
              "relighting error against bake and frame time, one knob at a time (docs/performance.md)"))
register(Kind("crude_vs_fitted", _resolve_cvf, _run_cvf,
              "crude vs fitted light estimation on Mitsuba bundles (docs/crude_vs_fitted.md)"))
