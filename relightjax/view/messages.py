"""The page-to-session message protocol of the viewer (:class:`~relightjax.view.session.ViewSession`).

Messages from the page (JSON objects; anything else is answered with ``{"type": "error"}`` and
the session carries on):

- ``{"type": "params", "seq": int, "params": {"lighting": LIGHTING, "mode": "relit" | "original"
  | "ratio", "exposure": stops}}`` with ``LIGHTING`` the mapping of a lighting file (validated by
  :func:`relightjax.scene.parse_lighting`, the same rules as a file);
- ``{"type": "ack", "seq": int}``: the frame ``seq`` was painted;
- ``{"type": "save_lighting"}`` / ``{"type": "save_image"}``: no other key; in particular never
  a path: the file goes to the page as a download, or into the folder named when the session
  was made (``save_dir``), under a name the session chooses;
- ``{"type": "stats"}``: counters (frames rendered, by format).
"""

from __future__ import annotations

import json

import numpy as np

from ..errors import SceneError
from ..lights import Lighting
from ..scene import lighting_to_yaml_dict, parse_lighting

__all__ = ["EXPOSURE_RANGE", "MODES", "MessageError", "parse_message", "parse_params"]

MODES = ("relit", "original", "ratio")
EXPOSURE_RANGE = (-10.0, 10.0)
_MESSAGE_KEYS = {"params": ("type", "seq", "params"), "ack": ("type", "seq"), "save_lighting": ("type",),
                 "save_image": ("type",), "stats": ("type",)}
_PARAM_KEYS = ("lighting", "mode", "exposure")


class MessageError(ValueError):
    """A message from the page that the session cannot use (answered with an error reply)."""


def _number(v, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise MessageError(f"{what}: expected a finite number, got {json.dumps(v)[:40]}")
    return float(v)


def parse_params(p) -> tuple[Lighting, dict]:
    """Validate the ``params`` of a message: ``(Lighting, plain dict of the parameters)``."""
    if not isinstance(p, dict):
        raise MessageError("params: expected an object with keys lighting, mode, exposure")
    extra = sorted(set(p) - set(_PARAM_KEYS))
    if extra:
        raise MessageError(f"params: unknown key {extra[0]!r} (expected {', '.join(_PARAM_KEYS)})")
    if "lighting" not in p:
        raise MessageError("params: missing key 'lighting'")
    try:
        lighting = parse_lighting(p["lighting"], "<message>", key_prefix="lighting")
    except SceneError as e:
        raise MessageError(str(e).removeprefix("<message>: ")) from None
    mode = p.get("mode", "relit")
    if mode not in MODES:
        raise MessageError(f"params.mode: expected one of {', '.join(MODES)}, got {json.dumps(mode)[:40]}")
    exposure = _number(p.get("exposure", 0.0), "params.exposure")
    if not EXPOSURE_RANGE[0] <= exposure <= EXPOSURE_RANGE[1]:
        raise MessageError(f"params.exposure: expected stops in [{EXPOSURE_RANGE[0]:g}, {EXPOSURE_RANGE[1]:g}], "
                           f"got {exposure:g}")
    return lighting, {"lighting": lighting_to_yaml_dict(lighting), "mode": mode, "exposure": exposure}


def parse_message(raw) -> dict:
    """A page message (JSON text or an already decoded object) checked against the protocol."""
    if isinstance(raw, (bytes, bytearray)):
        raise MessageError("expected a JSON text message, got binary data")
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except (ValueError, RecursionError):
            raise MessageError("the message is not valid JSON") from None
    if not isinstance(raw, dict):
        raise MessageError("expected a JSON object with a 'type'")
    kind = raw.get("type")
    if kind not in _MESSAGE_KEYS:
        raise MessageError(f"unknown message type {json.dumps(kind)[:40]} (expected one of {', '.join(_MESSAGE_KEYS)})")
    extra = sorted(set(raw) - set(_MESSAGE_KEYS[kind]))
    if extra:
        why = " (the session chooses where files go)" if kind.startswith("save") else ""
        raise MessageError(f"{kind}: unknown key {extra[0]!r}{why}")
    if "seq" in _MESSAGE_KEYS[kind]:
        seq = raw.get("seq")
        if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
            raise MessageError(f"{kind}: expected a non-negative integer 'seq', got {json.dumps(seq)[:40]}")
    return raw
