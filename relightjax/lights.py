"""Lights and lightings as small pytrees.

A :class:`Lighting` holds every light of one kind on its own leading array axis (structure of
arrays), so a whole relight is differentiable with respect to every light parameter and can be
``jax.vmap``-ed over frames. Units follow docs/formats.md: a white Lambertian surface under
irradiance ``E`` shows pixel value ``E / pi``.

- ambient: the paper's constant ``I_a`` (irradiance on an unoccluded surface from the sky);
- suns: directional, ``direction`` points from the scene toward the sun (unit), ``irradiance`` on
  a surface facing the sun, ``angular_diameter_deg`` (> 0 gives penumbrae in the bake);
- points: ``position`` and radiant ``intensity``; irradiance ``intensity * cos(theta) / r^2``;
  an optional ``radius`` makes a spherical area lamp of that intensity (the same unoccluded
  irradiance, soft shadows: :mod:`relightjax.lamp`).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float


def safe_normalize(v: Float[Array, "... 3"], eps: float = 1e-30) -> Float[Array, "... 3"]:
    """Normalise along the last axis; finite value and gradient at the zero vector (returns 0)."""
    sq = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = sq > eps
    # double-where: the untaken branch must not produce NaN in the gradient (jax #1052)
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)
    return v * inv


class Lighting(eqx.Module):
    """A lighting: ambient plus any number of suns and point lights (SoA, lights on axis 0).

    Shapes: ``ambient (3,)``, ``sun_direction (S, 3)``, ``sun_irradiance (S, 3)``,
    ``sun_angular_diameter_deg (S,)``, ``point_position (P, 3)``, ``point_intensity (P, 3)``;
    S or P may be 0. All float32.

    ``point_position_lo (P, 3)`` or None: what float32 rounded off the float64 positions
    (``p64 - float32(p64)``, set by :meth:`create`), so a light far from the origin keeps its
    precision (1e5 m away a float32 coordinate is off by up to 4 mm): the internal frame is
    reached by recentring the pair ``(hi - centre_hi) + (lo - centre_lo)``, as exact as float64
    recentring on the host (:func:`point_internal`). A lighting built without it (None) or
    whose ``point_position`` is replaced without it gets float32 positions, as given.

    ``point_radius (P,)`` or None: spherical lamps' radii in world units (0: a hard point
    light); None (what :meth:`create` makes when no radius is > 0) is all zeros.
    """

    ambient: Float[Array, "3"]
    sun_direction: Float[Array, "S 3"]
    sun_irradiance: Float[Array, "S 3"]
    sun_angular_diameter_deg: Float[Array, " S"]
    point_position: Float[Array, "P 3"]
    point_intensity: Float[Array, "P 3"]
    point_position_lo: Float[Array, "P 3"] | None = None
    point_radius: Float[Array, " P"] | None = None

    @staticmethod
    def create(
        ambient=(0.0, 0.0, 0.0),
        suns=(),
        points=(),
    ) -> "Lighting":
        """Build from plain Python values.

        ``suns``: iterable of ``(direction, irradiance[, angular_diameter_deg])``;
        ``points``: iterable of ``(position, intensity[, radius])``. Sun directions are normalised.
        """
        suns = [tuple(s) for s in suns]
        points = [tuple(p) for p in points]
        sd = np.array([s[0] for s in suns], np.float64).reshape(-1, 3)
        n = np.linalg.norm(sd, axis=-1, keepdims=True)
        sd = sd / np.where(n > 0, n, 1.0)
        si = np.array([s[1] for s in suns], np.float32).reshape(-1, 3)
        sa = np.array([s[2] if len(s) > 2 else 0.0 for s in suns], np.float32).reshape(-1)
        pp64 = np.array([p[0] for p in points], np.float64).reshape(-1, 3)
        pp = pp64.astype(np.float32)
        pi_ = np.array([p[1] for p in points], np.float32).reshape(-1, 3)
        pr = np.array([p[2] if len(p) > 2 and p[2] is not None else 0.0 for p in points], np.float32).reshape(-1)
        return Lighting(
            ambient=jnp.asarray(np.asarray(ambient, np.float32).reshape(3)),
            sun_direction=jnp.asarray(sd.astype(np.float32)),
            sun_irradiance=jnp.asarray(si),
            sun_angular_diameter_deg=jnp.asarray(sa),
            point_position=jnp.asarray(pp),
            point_intensity=jnp.asarray(pi_),
            point_position_lo=jnp.asarray((pp64 - pp.astype(np.float64)).astype(np.float32)),
            point_radius=jnp.asarray(pr) if np.any(pr > 0) else None,
        )

    @property
    def num_suns(self) -> int:
        return int(self.sun_direction.shape[0])

    @property
    def num_points(self) -> int:
        return int(self.point_position.shape[0])

    def to_dict(self) -> dict:
        """The ``lighting`` block of docs/formats.md (suns first, then point lights)."""
        lights = []
        for d, e, a in zip(np.asarray(self.sun_direction), np.asarray(self.sun_irradiance),
                           np.asarray(self.sun_angular_diameter_deg)):
            item = {"type": "sun", "direction": [float(x) for x in d],
                    "irradiance": [float(x) for x in e]}
            if a > 0:
                item["angular_diameter_deg"] = float(a)
            lights.append(item)
        pos = np.asarray(self.point_position, np.float64)
        if self.point_position_lo is not None:
            pos = pos + np.asarray(self.point_position_lo, np.float64)
        for p, i, r in zip(pos, np.asarray(self.point_intensity), np.asarray(point_radii(self))):
            item = {"type": "point", "position": [float(x) for x in p], "intensity": [float(x) for x in i]}
            if r > 0:
                item["radius"] = float(r)
            lights.append(item)
        return {"ambient": [float(x) for x in np.asarray(self.ambient)], "lights": lights}


def point_radii(lighting: Lighting) -> Float[Array, " P"]:
    """The point lights' radii ``(P,)`` in world units (zeros where ``point_radius`` is None)."""
    if lighting.point_radius is None:
        return jnp.zeros((lighting.num_points,), jnp.float32)
    return lighting.point_radius


def point_internal(lighting: Lighting, j: int, centre, scale: float) -> Float[Array, "3"]:
    """Point light ``j``'s position in a geometry's internal frame (``(p - centre) / scale``,
    pure JAX): the float32 pair ``(hi, lo)`` minus the float32 pair of the float64 ``centre``;
    ``hi - centre_hi`` is exact for a light near the scene (Sterbenz), so the result keeps the
    float64 position's precision to float32 rounding of the internal coordinates."""
    c64 = np.asarray(centre, np.float64)
    c_hi = c64.astype(np.float32)
    c_lo = (c64 - c_hi.astype(np.float64)).astype(np.float32)
    p = lighting.point_position[j]
    d = (p - jnp.asarray(c_hi)) - jnp.asarray(c_lo)
    if lighting.point_position_lo is not None:
        d = d + lighting.point_position_lo[j]
    return d / jnp.asarray(scale, p.dtype)
