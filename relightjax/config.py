"""Strict YAML configuration: the loader, the validation context and ``--set`` overrides.

Every file the package reads (``scene.yaml``, lighting files, capture inputs, experiment
configs) goes through :func:`load_yaml`, a ``yaml.SafeLoader`` subclass that (a) rejects
duplicate keys, which plain ``safe_load`` resolves silently by keeping the last one, and (b)
reads ``1e-3`` as a number as YAML 1.2 does (PyYAML's YAML 1.1 rules make it the string
``'1e-3'``). :class:`Context` validates values and raises the one-sentence
:class:`~relightjax.errors.SceneError` naming the file and the dotted key;
:func:`check_keys` validates a nested mapping against a tree of defaults;
:func:`apply_overrides` applies ``--set a.b=value`` strings.
"""

from __future__ import annotations

import copy
import difflib
import re

import numpy as np
import yaml

from .errors import SceneError

__all__ = ["StrictLoader", "load_yaml", "describe", "join_key", "Context", "check_keys", "apply_overrides"]


class StrictLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate mapping keys (a silent-typo trap)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode) and not any(
                k.tag == "tag:yaml.org,2002:merge" for k, _ in node.value):
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=deep)
                try:
                    dup = key in seen
                    seen.add(key)
                except TypeError:  # unhashable key: the base class reports it
                    continue
                if dup:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r}", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


# YAML 1.2 floats: "1e-3", "2E5" (no dot) are numbers, not strings.
StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def load_yaml(path: str) -> dict:
    """Read a YAML file as a mapping (strict: duplicate keys, tags and non-mappings are SceneErrors)."""
    try:
        with open(path, "rb") as fh:
            data = yaml.load(fh, Loader=StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except FileNotFoundError:
        raise SceneError("file not found", path=path) from None
    except IsADirectoryError:
        raise SceneError("expected a YAML file, got a folder", path=path) from None
    except OSError as exc:
        raise SceneError(f"cannot read the file ({exc.strerror or exc})", path=path) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        what = exc.problem or exc.context or "invalid YAML"
        if isinstance(exc, yaml.constructor.ConstructorError):  # well-formed, but not allowed
            if "constructor for the tag" in what:
                what += " (the file is read as plain data: tags that build objects are refused)"
            raise SceneError(f"YAML error{where}: {what}", path=path) from None
        raise SceneError(f"YAML syntax error{where}: {what}", path=path) from None
    except (yaml.YAMLError, ValueError, TypeError, RecursionError) as exc:
        raise SceneError(f"cannot parse the YAML ({type(exc).__name__}: {exc})", path=path) from None
    if data is None:
        raise SceneError("the file is empty (expected a YAML mapping)", path=path)
    if not isinstance(data, dict):
        raise SceneError(f"expected a YAML mapping (key: value lines) at the top level, got "
                         f"{describe(data)}", path=path)
    return data


def short(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def describe(v) -> str:
    """Say what a YAML value is, for 'expected X, got Y' messages."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return f"the boolean {str(v).lower()}"
    if isinstance(v, str):
        return f"the string {short(repr(v))}"
    if isinstance(v, (int, float)):
        try:
            return short(repr(v))
        except ValueError:  # int too large to print (Python's int->str limit)
            return "a huge integer"
    if isinstance(v, (list, tuple)):
        return f"a list of {len(v)} item{'s' if len(v) != 1 else ''}"
    if isinstance(v, dict):
        return "a mapping"
    return f"a value of type {type(v).__name__}"


def printable(text: str) -> str:
    # messages are one line: escape newlines and other control characters from user strings
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)


def join_key(prefix: str, key) -> str:
    """The dotted key ``prefix.key`` (``key`` alone at the top level)."""
    return f"{prefix}.{key}" if prefix else str(key)


class Context:
    """The file being validated; ``fail`` raises the one-sentence SceneError."""

    def __init__(self, path: str):
        self.path = path

    def fail(self, key: str, message: str):
        raise SceneError(printable(message), path=self.path, key=printable(key) if key else None)

    def mapping(self, value, key: str) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"expected a mapping (key: value pairs), got {describe(value)}")
        return value

    def keys(self, d: dict, allowed, required, prefix: str) -> None:
        for k in d:
            if not isinstance(k, str) or k not in allowed:
                close = difflib.get_close_matches(k, allowed, n=1) if isinstance(k, str) else []
                hint = (f" (did you mean '{close[0]}'?)" if close
                        else f" (allowed: {', '.join(allowed)})")
                self.fail(join_key(prefix, k), f"unknown key {short(repr(k))}{hint}")
        for k in required:
            if k not in d:
                self.fail(join_key(prefix, k), "missing required key")
            if d[k] is None:
                self.fail(join_key(prefix, k), "required key is null (expected a value)")

    def records(self, value, key: str, what: str, fields) -> list:
        """``value`` (``None``: none) as ``[(dotted key, mapping), ...]``: a list of mappings,
        each with exactly the keys ``fields``; ``what`` names the list's items in the error."""
        if value is None:
            return []
        if not isinstance(value, (list, tuple)):
            self.fail(key, f"expected a list of {what}, got {describe(value)}")
        out = []
        for i, item in enumerate(value):
            k = f"{key}[{i}]"
            self.keys(self.mapping(item, k), fields, fields, k)
            out.append((k, item))
        return out

    def number(self, v, key: str, what: str = "a finite number") -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(key, f"expected {what}, got {describe(v)}")
        try:
            x = float(v)
        except OverflowError:
            x = float("inf")
        if not np.isfinite(x):
            self.fail(key, f"expected {what}, got {describe(v)}")
        return x

    def integer(self, v, key: str) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            self.fail(key, f"expected a positive integer (pixels), got {describe(v)}")
        return int(v)

    def vector(self, v, n: int, key: str, what: str, nonneg: bool = False) -> np.ndarray:
        expected = f"a list of {n} finite {'non-negative ' if nonneg else ''}numbers {what}"
        if isinstance(v, np.ndarray):
            v = v.tolist()
        if not isinstance(v, (list, tuple)) or len(v) != n:
            self.fail(key, f"expected {expected}, got {describe(v)}")
        out = np.empty(n)
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                self.fail(key, f"expected {expected}, but item {i} is {describe(x)}")
            out[i] = self.number(x, key, expected)
            if nonneg and out[i] < 0:
                self.fail(key, f"expected {expected}, but item {i} is {describe(x)}")
        return out

    def matrix(self, v, rows: int, cols: int, key: str) -> np.ndarray:
        expected = f"a {rows}x{cols} matrix ({rows} lists of {cols} finite numbers)"
        if isinstance(v, np.ndarray):
            v = v.tolist()
        if not isinstance(v, (list, tuple)) or len(v) != rows:
            self.fail(key, f"expected {expected}, got {describe(v)}")
        out = np.empty((rows, cols))
        for r, row in enumerate(v):
            if not isinstance(row, (list, tuple)) or len(row) != cols:
                self.fail(key, f"expected {expected}, but row {r} is {describe(row)}")
            for c, x in enumerate(row):
                if isinstance(x, bool) or not isinstance(x, (int, float)):
                    self.fail(key, f"expected {expected}, but row {r}, column {c} is {describe(x)}")
                out[r, c] = self.number(x, key, f"{expected} (row {r}, column {c})")
        return out

    def string(self, v, key: str, what: str) -> str:
        if not isinstance(v, str) or not v.strip():
            self.fail(key, f"expected {what}, got {describe(v)}")
        return v

    def choice(self, v, key: str, options) -> str:
        if not isinstance(v, str) or v not in options:
            opts = " or ".join(f"'{o}'" for o in options)
            self.fail(key, f"expected {opts}, got {describe(v)}")
        return v


def check_keys(ctx: Context, d, defaults: dict, prefix: str = "", open_keys=()) -> None:
    """Validate the mapping ``d`` against the tree ``defaults``: every key of ``d`` must be one of
    ``defaults`` (recursively into mappings, except under ``open_keys``, whose contents the caller
    checks), and a value whose default is a bool, a number, a string or a list must be one too
    (``null`` is allowed: it means the default)."""
    d = ctx.mapping(d, prefix) if prefix else d
    ctx.keys(d, tuple(defaults), (), prefix)
    for k, v in d.items():
        dv, key = defaults[k], join_key(prefix, k)
        if v is None or dv is None:
            continue
        if isinstance(dv, dict):
            if k in open_keys:
                ctx.mapping(v, key)
            else:
                check_keys(ctx, v, dv, key, open_keys)
        elif isinstance(dv, bool):
            if not isinstance(v, bool):
                ctx.fail(key, f"expected true or false, got {describe(v)}")
        elif isinstance(dv, (int, float)):
            ctx.number(v, key)
            if isinstance(dv, int) and not isinstance(v, int):
                ctx.fail(key, f"expected an integer, got {describe(v)}")
        elif isinstance(dv, str):
            ctx.string(v, key, "a string")
        elif isinstance(dv, list) and not isinstance(v, (list, tuple)):
            ctx.fail(key, f"expected a list, got {describe(v)}")


def apply_overrides(raw: dict, overrides) -> dict:
    """Apply ``--set a.b=value`` strings (values YAML-parsed; list items by index: ``targets.0.name``)."""
    out = copy.deepcopy(raw)
    for item in overrides or ():
        if "=" not in item:
            raise SceneError(f"expected KEY=VALUE, got {item!r}", key="--set")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise SceneError(f"expected a dotted key like bake.sun_samples, got {key!r}", key="--set")
        try:
            value = yaml.load(text, Loader=StrictLoader)  # noqa: S506 - a SafeLoader subclass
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
