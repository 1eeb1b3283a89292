"""Sample patterns, in one place: the host-side (numpy) direction sets that the card fit
(:mod:`relightjax.calibrate`), the cardless search (:mod:`relightjax.estimate.sun_search`), the
bake's sky and sun-disc samples (:mod:`relightjax.irradiance`) and indirect light
(:mod:`relightjax.transport`) share.

- :func:`tangent_frame`: two unit vectors completing a unit vector (or a batch) to an
  orthonormal frame;
- :func:`fibonacci_sphere`, :func:`hemisphere_grid`: evenly spread directions (a Fibonacci
  lattice) on the sphere / the hemisphere around an up vector;
- :func:`spiral_cap`: a Fibonacci spiral over a cap of given radius around a direction (local
  searches);
- :func:`cosine_directions`: stratified cosine-weighted hemisphere directions about normals.

The jitted per-frame code builds its light-space frames with
:func:`relightjax.shadow.orthonormal_basis` (branch-free, for JAX); these are its host twins for
sample patterns, where a branch costs nothing. Two frames stay apart on purpose: the card fit's
tangent chart is Duff's basis itself (:func:`relightjax.estimate.diagnostics.chart_basis`, so its
covariances are in the fit's own axes), and :func:`tangent_frame`'s x/y-axis convention fixes
the sample patterns (changing it would rotate every sky and spiral sample set).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["tangent_frame", "fibonacci_sphere", "hemisphere_grid", "spiral_cap", "cosine_directions"]

_GOLDEN = math.pi * (3 - math.sqrt(5))


def tangent_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t1, t2)`` completing unit ``n`` (``(3,)`` or ``(N, 3)``) to a right-handed orthonormal
    frame ``(t1, t2, n)``: ``t1 = normalize(n x r)`` with ``r`` the x axis, or the y axis where
    ``n`` is within ~26 degrees of x; ``t2 = n x t1``. float64."""
    n = np.asarray(n, np.float64)
    ref = np.where(np.abs(n[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    t1 = np.cross(n, ref)
    t1 = t1 / np.linalg.norm(t1, axis=-1, keepdims=True)
    return t1, np.cross(n, t1)


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` unit directions ``(n, 3)`` float64 evenly spread over the sphere (a Fibonacci
    lattice: equal-area bands in ``z``, golden-angle steps in azimuth)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    r = np.sqrt(np.maximum(0, 1 - z * z))
    phi = k * _GOLDEN
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def hemisphere_grid(n: int, up) -> np.ndarray:
    """About ``n`` directions ``(~n, 3)`` float32 evenly spread over the hemisphere around ``up``
    (the lattice of ``2 n`` on the sphere, those more than ~1 degree above the horizon)."""
    P = fibonacci_sphere(2 * n)
    up = np.asarray(up, float) / np.linalg.norm(up)
    return P[P @ up > 0.02].astype(np.float32)


def spiral_cap(s, radius_deg: float, n: int) -> np.ndarray:
    """``s`` itself and ``n`` directions spread over the cap of ``radius_deg`` around it:
    ``(n + 1, 3)`` float64, a Fibonacci spiral in the tangent plane (equal area per point in
    ``tan``-radius), frame :func:`tangent_frame`."""
    s = np.asarray(s, np.float64) / np.linalg.norm(s)
    t1, t2 = tangent_frame(s)
    k = np.arange(n) + 0.5
    r = np.radians(radius_deg) * np.sqrt(k / n)
    phi = k * _GOLDEN
    D = s + np.tan(r)[:, None] * (np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2)
    return np.concatenate([s[None], D / np.linalg.norm(D, axis=1, keepdims=True)])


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
    t1, t2 = tangent_frame(N)
    x, y, z = r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1 - a))
    return x[..., None] * t1[:, None] + y[..., None] * t2[:, None] + z[..., None] * N[:, None]
