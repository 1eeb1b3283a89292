"""Sample patterns shared by the card tracer (:mod:`relightjax.calibrate`) and indirect light
(:mod:`relightjax.transport`): stratified cosine-weighted hemisphere directions."""

from __future__ import annotations

import math

import numpy as np


def cosine_directions(normals: np.ndarray, k: int, seed: int) -> np.ndarray:
    """``k`` (a square) stratified cosine-weighted directions about each normal ``(N, 3)`` ->
    ``(N, k, 3)``; the strata are jittered and rotated about the normal per point (seeded), so
    neighbouring pixels' estimates are independent."""
    g = max(round(math.sqrt(k)), 1)
    rng = np.random.default_rng(seed)
    N = np.asarray(normals, np.float64)
    a = (np.arange(g)[:, None] + rng.random((len(N), g, g))) / g
    b = (np.arange(g)[None, :] + rng.random((len(N), g, g))) / g
    a, b = a.reshape(len(N), -1), b.reshape(len(N), -1)
    r, phi = np.sqrt(a), 2 * math.pi * b
    ref = np.where(np.abs(N[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    t1 = np.cross(N, ref)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(N, t1)
    x, y, z = r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1 - a))
    return x[..., None] * t1[:, None] + y[..., None] * t2[:, None] + z[..., None] * N[:, None]
