"""Experiment kinds: each a registered pair of functions, its schema and its run.

A config file chooses its kind with the top-level key ``kind`` (default ``relight``, so the
relight/sweep configs written before kinds existed stay valid). Keys every kind accepts:
``kind``, ``name`` (the run folder's name; default the file's stem) and ``small`` (a mapping
whose top-level keys replace the config's under ``relightjax run --small``: the tiny version
of an experiment that tests and CI run). A kind's ``resolve(raw, path)`` validates the rest
(unknown key: one :class:`~relightjax.errors.SceneError` sentence naming the file and the
dotted key) and returns the fully resolved config (plain YAML types, paths absolute, defaults
filled in; resolving it again gives it back), which the runner writes as ``config.yaml``.
``run(cfg, path, open_run)`` checks what it must before writing anything, then calls
``open_run()`` (the fresh run folder, ``config.yaml`` already in it; ``open_run.command`` is the
command line of the run, for reports) and writes its outputs.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Callable

from ..config import Context

__all__ = ["Kind", "KINDS", "register", "resolve_config", "apply_small", "DEFAULT_KIND", "COMMON_KEYS"]

DEFAULT_KIND = "relight"
COMMON_KEYS = ("kind", "name", "small")


@dataclasses.dataclass(frozen=True)
class Kind:
    """An experiment kind: ``resolve(raw, path) -> cfg`` and ``run(cfg, path, open_run) -> None``."""

    name: str
    resolve: Callable[[dict, str], dict]
    run: Callable[[dict, str, Callable[[], str]], None]
    summary: str


KINDS: dict[str, Kind] = {}


def register(kind: Kind) -> Kind:
    """Add ``kind`` to :data:`KINDS` (a name registered twice is a programming error)."""
    if kind.name in KINDS:
        raise ValueError(f"experiment kind {kind.name!r} is registered twice")
    KINDS[kind.name] = kind
    return kind


def kind_of(raw: dict, path: str) -> Kind:
    ctx = Context(path)
    d = ctx.mapping(raw, "")
    name = DEFAULT_KIND if d.get("kind") is None else ctx.choice(d["kind"], "kind", tuple(KINDS))
    return KINDS[name]


def apply_small(raw: dict, path: str) -> dict:
    """The config with its ``small`` block's top-level keys replacing its own (``small`` dropped);
    a config without one is refused (``--small`` would silently run the full experiment)."""
    ctx = Context(path)
    d = ctx.mapping(raw, "")
    if d.get("small") is None:
        ctx.fail("small", "the config has no 'small' block, so --small has nothing to apply (use --set instead)")
    small = ctx.mapping(d["small"], "small")
    if "small" in small or "kind" in small:
        ctx.fail("small", "a 'small' block cannot set 'small' or 'kind'")
    out = {k: copy.deepcopy(v) for k, v in d.items() if k != "small"}
    out.update(copy.deepcopy(small))
    return out


def resolve_config(raw: dict, path) -> dict:
    """Validate a raw config of any kind and fill in defaults: the fully resolved config."""
    import os

    path = os.fspath(path)
    kind = kind_of(raw, path)
    d = dict(raw)
    if d.get("small") is not None:  # kept out of the resolved config: it describes another run
        Context(path).mapping(d["small"], "small")
    d.pop("small", None)
    return kind.resolve(d, path)
