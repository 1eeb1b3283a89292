"""Spherical area lamps: a point light with a ``radius`` (issue 12), one shadow model for the bake and the frame.

A uniform Lambertian sphere of radius ``R`` and radiant intensity ``I`` (the same in every
direction: radiance ``L = I / (pi R^2)`` over its disc) lights a Lambertian receiver at distance
``d`` from its centre, normal at ``theta`` to the centre's direction, with

    ``E = L int_cap V cos w dw``,   unoccluded: ``E = I cos(theta) / d^2``

(Nusselt: the cap's projected solid angle is ``pi sin^2(alpha) cos(theta)``, ``sin alpha = R / d``,
exact while the sphere is entirely above the receiver's horizon, ``cos(theta) >= R / d``): an
unoccluded receiver sees exactly the hard point light at the centre. What the radius changes is
the shadow: the penumbra is the *cosine-weighted lit fraction of the lamp's disc*

    ``f = int_cap V cos dw / int_cap cos dw``,   ``E = (I cos(theta) / d^2) f``.

Sampling: ``K`` fixed points ``y_k`` inside the ball, drawn from the density
``g(y) ~ 1 / sqrt(R^2 - |y - c|^2)`` (:func:`ball_points`), serve every receiver. The chord
integral of ``g`` along any line through the ball is the same (``pi``, whatever the line's
distance from the centre: the Abel transform of a uniform disc), so seen from *any* receiver,
near or far, the points weighted by their unshadowed point terms ``H_k = max(0, n.l_k) / r_k^2``
are distributed over the directions of the cap with density ``cos w``: the ratio

    ``f ~= sum_k H_k V_k / sum_k H_k``

converges to ``f`` (and ``mean_k H_k`` to the unoccluded sphere irradiance, horizon clipping
included). The term is ``H_c f`` with ``H_c`` the centre's point term: an unoccluded pixel gets
``f = 1`` exactly (``num == den`` in float32), i.e. the hard point term bit for bit, and a radius
of 0 is the hard point light. Between ``cos(theta) = R/d`` and ``-R/d`` (the lamp straddles the
receiver's horizon, a band of ``2 asin(R/d)`` at the terminator) the centre's ``max(0, cos)`` is
kept, as the hard point light has it.

Points are stratified (``m x m`` direction strata, radial strata through a seeded permutation)
and scaled by the lamp's radius per frame, so a traced radius moves them.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .geometry import Geometry
from .irradiance import Surface, point_term


def ball_radius_quantile(w: np.ndarray) -> np.ndarray:
    """Radii in the unit ball with density ``~ 1 / sqrt(1 - r^2)`` at quantiles ``w`` in [0, 1]:
    the radial CDF is ``(2 beta - sin 2 beta) / pi`` with ``r = sin beta``; solved by bisection."""
    w = np.asarray(w, np.float64)
    lo, hi = np.zeros_like(w), np.full_like(w, math.pi / 2)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        below = (2 * mid - np.sin(2 * mid)) / math.pi < w
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return np.sin(0.5 * (lo + hi))


def ball_points(uv: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Unit-ball points ``(k, 3)`` (density ``~ 1 / sqrt(1 - r^2)``): directions from the strata
    ``uv (k, 2)`` in [0, 1)^2 (uniform on the sphere: ``z = 1 - 2u``, ``phi = 2 pi v``), radii from
    the quantiles ``w (k,)``."""
    uv = np.asarray(uv, np.float64)
    z = 1 - 2 * uv[:, 0]
    s = np.sqrt(np.maximum(0.0, 1 - z * z))
    phi = 2 * math.pi * uv[:, 1]
    d = np.stack([s * np.cos(phi), s * np.sin(phi), z], 1)
    return (d * ball_radius_quantile(w)[:, None]).astype(np.float32)


def lamp_samples(n: int, seed: int) -> np.ndarray:
    """``n`` stratified, jittered unit-ball points ``(n, 3)`` for the bake (``m = ceil(sqrt(n))``
    direction strata per axis, radial strata paired through a seeded permutation); ``n <= 1``:
    the centre."""
    if n <= 1:
        return np.zeros((1, 3), np.float32)
    rng = np.random.default_rng(seed)
    m = int(math.ceil(math.sqrt(n)))
    i, j = np.divmod(np.arange(m * m), m)
    uv = np.stack([(i + rng.random(m * m)) / m, (j + rng.random(m * m)) / m], 1)[rng.permutation(m * m)[:n]]
    w = (rng.permutation(n) + rng.random(n)) / n
    return ball_points(uv, w)


def frame_lamp_points(uv: np.ndarray, seed: int) -> np.ndarray:
    """The frame's unit-ball points for the footprint's ``k`` disc strata ``uv (k, 2)`` (cell
    centres), radial quantiles at cell centres paired through a seeded permutation."""
    k = uv.shape[0]
    w = (np.random.default_rng(seed + 1).permutation(k) + 0.5) / k
    return ball_points(uv, w)


def lamp_parts(surf: Surface, centre: Float[Array, "3"], radius, unit: Float[Array, "3"], geom: Geometry):
    """One lamp sample's ``(H_k V_k, H_k)`` at ``surf``: the shadowed and unshadowed point terms
    toward ``centre + radius * unit`` (internal frame, ``radius`` internal units)."""
    y = centre + radius * unit
    return point_term(surf, y, geom), point_term(surf, y, geom, shadows=False)


def lamp_term(surf: Surface, centre: Float[Array, "3"], radius, unit_points: Float[Array, "K 3"],
              geom: Geometry) -> Float[Array, " N"]:
    """A spherical lamp's unit term ``H_c sum_k H_k V_k / sum_k H_k`` (module docstring) over the
    ``K`` unit-ball points ``unit_points`` scaled by ``radius`` (internal units) about
    ``centre``; a ``lax.scan``, one sample's memory."""
    def body(acc, u):
        a, b = lamp_parts(surf, centre, radius, u, geom)
        return (acc[0] + a, acc[1] + b), None

    z = jnp.zeros((surf.size,), surf.position.dtype)
    (num, den), _ = jax.lax.scan(body, (z, z), unit_points)
    hc = point_term(surf, centre, geom, shadows=False)
    return lamp_finish(hc, num, den)


def lamp_finish(hc, num, den):
    """``hc * num / den`` where ``den > 0`` (0 elsewhere: the whole lamp below the horizon)."""
    ok = den > 0
    return jnp.where(ok, hc * (num / jnp.where(ok, den, 1.0)), 0.0)
