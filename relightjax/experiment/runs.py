"""``relightjax run CONFIG.yaml``: load, override, resolve, then the kind's run in a fresh folder.

Every run writes ``{outdir or 'outputs'}/{name}/{timestamp}/`` with the fully resolved
``config.yaml`` (itself a valid config that reruns the experiment) beside the kind's outputs.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np
import yaml

from ..config import apply_overrides, load_yaml
from ..errors import SceneError
from .registry import KINDS, apply_small, resolve_config


def load_config(path) -> dict:
    """Read a config file (strict YAML: duplicate keys are errors) as a raw mapping."""
    return load_yaml(os.fspath(path))


def new_run_dir(root: str, name: str) -> str:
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


def write_text(path: str, text: str):
    from ..io import atomic_path

    with atomic_path(path) as tmp, open(tmp, "x", encoding="utf-8") as fh:
        fh.write(text)


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def write_json(path: str, data) -> None:
    """``data`` as indented JSON (numpy scalars and arrays as numbers and lists), atomically."""
    write_text(path, json.dumps(data, indent=2, default=_jsonable))


def command_line(path: str, overrides=(), small: bool = False) -> str:
    """The ``relightjax run`` command of a run (what a report says regenerates it)."""
    import shlex

    rel = os.path.relpath(path) if not os.path.relpath(path).startswith("..") else os.path.abspath(path)
    return " ".join(["relightjax", "run", shlex.quote(rel)] + (["--small"] if small else [])
                    + [f"--set {shlex.quote(o)}" for o in overrides or ()])


class RunFolder:
    """The run's folder, created on the first call (``{root}/{name}/{timestamp}/`` with the resolved
    ``config.yaml`` in it); ``command`` is the command line that made the run."""

    def __init__(self, root: str, cfg: dict, command: str):
        self.root, self.cfg, self.command, self._dir = root, cfg, command, None

    def __call__(self) -> str:
        if self._dir is None:
            d = new_run_dir(self.root, self.cfg["name"])
            write_text(os.path.join(d, "config.yaml"),
                       yaml.safe_dump(self.cfg, sort_keys=False, default_flow_style=None))
            self._dir = d
        return self._dir


def run_config(path, overrides=(), outdir: str | None = None, small: bool = False) -> str:
    """Run the experiment of config ``path``: its ``small`` block applied when ``small``, then the
    ``--set`` ``overrides``; returns the run folder ``{outdir or 'outputs'}/{name}/{timestamp}/``."""
    path = os.fspath(path)
    raw = load_config(path)
    if small:
        raw = apply_small(raw, path)
    cfg = resolve_config(apply_overrides(raw, overrides), path)
    folder = RunFolder(outdir or "outputs", cfg, command_line(path, overrides, small))
    KINDS[cfg["kind"]].run(cfg, path, folder)
    return folder()


def cmd_run(args) -> int:
    run_dir = run_config(args.config, args.set, args.output, small=args.small)
    print(f"wrote {run_dir}/")
    return 0


def add_parser(subparsers):
    """Register ``relightjax run CONFIG.yaml [-o DIR] [--small] [--set key=value ...]``."""
    p = subparsers.add_parser("run", help=f"run an experiment config (configs/*.yaml; its 'kind': {', '.join(KINDS)})")
    p.add_argument("config", help="experiment CONFIG.yaml; its 'kind' key picks the experiment (docs/experiments.md)")
    p.add_argument("-o", "--output", default=None,
                   help="root folder of the runs (default ./outputs): writes DIR/NAME/TIMESTAMP/")
    p.add_argument("--small", action="store_true",
                   help="apply the config's 'small' block first (the tiny version tests and CI run)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (YAML-parsed), e.g. --set resolution_scale=0.5 "
                        "--set bake.sun_samples=16 (repeatable)")
    p.set_defaults(func=cmd_run)
    return p


def run_script(script: str, config: str, doc: str, argv=None) -> int:
    """The thin ``experiments/*.py`` entry points: ``relightjax run ../configs/CONFIG`` (relative to
    the script) with the scripts' flags spelled as overrides (``--scenes A B`` is ``--set
    only=[A, B]``, ``--no-docs`` sets the config's ``json``, ``markdown`` and ``figure`` to null,
    ``--force`` is ``--set force=true``). Bad input: one sentence on stderr, exit status 2."""
    import argparse
    import sys

    config = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(script))), "configs", config)
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("config_file", nargs="?", help="the config (as --config)")
    ap.add_argument("--config", default=config, help=f"the config (default {config})")
    ap.add_argument("--small", action="store_true", help="the config's 'small' block (tests, CI)")
    ap.add_argument("--scenes", nargs="*", help="a subset of the config's scenes")
    ap.add_argument("--force", action="store_true", help="re-render bundles even when they match")
    ap.add_argument("--no-docs", action="store_true", help="write into the run folder only, not into docs/")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="as relightjax run --set")
    ap.add_argument("-o", "--output", help="root folder of the runs (default ./outputs)")
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    a.config = a.config_file or a.config
    sets = list(a.set)
    if a.scenes:
        sets.append("only=[" + ", ".join(a.scenes) + "]")
    if a.force:
        sets.append("force=true")
    try:
        if a.no_docs:
            raw = load_config(a.config)
            sets += [f"{k}=null" for k in ("json", "markdown", "figure") if k in raw]
        run_dir = run_config(a.config, sets, a.output, small=a.small)
    except SceneError as e:
        print(f"relightjax: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {run_dir}/")
    return 0
