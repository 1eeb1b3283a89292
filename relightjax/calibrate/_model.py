"""The card model: ``L = gain rho/pi (I_a sky + bounce + E (max(0, n.s) V(s) + hidden(s)))``
(:func:`card_model`), its differentiable soft visibility (:func:`soft_occlusion`) and the
closed-form intensities at a fixed sun (:func:`linear_light_fit`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..geometry import Geometry
from ..irradiance import sun_term
from ..shadow import orthonormal_basis
from ._indirect import hidden_sun
from ._types import CardData

__all__ = ["soft_occlusion", "card_model", "linear_light_fit"]


def soft_occlusion(points: Float[Array, "3 M"], direction: Float[Array, "3"], geom: Geometry, width,
                   ignore_tri=None) -> Float[Array, " M"]:
    """Differentiable occlusion toward a sun, in [0, 1]; the hard test as ``width -> 0``.

    Light-space signed distance of the point's projection to each occluder's nearest edge
    (positive inside), through a logistic of ``width`` (internal units): the shadow edge gets a
    smooth ramp whose position moves with the direction, so the gradient w.r.t. the sun is
    non-zero near shadow edges. The plane-side test (is the triangle between point and sun) is
    kept hard: it only changes where a point crosses an occluder's plane.
    """
    d = direction
    e1, e2 = orthonormal_basis(d)
    V = jnp.stack([geom.v0, geom.v1, geom.v2])  # (3, T, 3)
    X = V @ e1
    Y = V @ e2
    Xn, Yn = jnp.roll(X, -1, 0), jnp.roll(Y, -1, 0)
    area2 = jnp.sum(X * Yn - Y * Xn, 0)
    s = jnp.sign(area2)
    elen = jnp.sqrt((Xn - X) ** 2 + (Yn - Y) ** 2)
    elen = jnp.where(elen > 0, elen, 1.0)
    qx = e1 @ points
    qy = e2 @ points
    # (3 edges, T, M) signed distances
    dist = s[None, :, None] * ((X[..., None] - qx) * (Yn[..., None] - qy) - (Y[..., None] - qy) * (Xn[..., None] - qx)) / elen[..., None]
    # a smooth minimum over the three edges (log-sum-exp at the same width) keeps the gradient
    # continuous where the nearest edge changes
    smin = -width * jax.nn.logsumexp(-dist / width, axis=0)
    inside = jax.nn.sigmoid(smin / width)  # (T, M)
    nd = geom.normal @ d
    front = jax.lax.stop_gradient((geom.plane[:, None] - geom.normal @ points) * jnp.sign(nd)[:, None] > 0)
    use = front & (jnp.abs(area2) > 0)[:, None]
    if ignore_tri is not None:
        use = use & (jnp.arange(geom.num_triangles)[:, None] != ignore_tri[None, :])
    vis = jnp.prod(jnp.where(use, 1.0 - inside, 1.0), axis=0)
    return 1.0 - vis


def card_model(s: Float[Array, "3"], ambient: Float[Array, "3"], sun: Float[Array, "3"], gain, data: CardData,
               geom: Geometry, width=None, hidden_map=None) -> Float[Array, "3 M"]:
    """Predicted card values ``gain * rho/pi * (I_a + E max(0, n.s) V)``, ``(3, M)``; with the
    data's :class:`Indirect` light ``gain * rho/pi * (I_a sky + bounce + E (max(0, n.s) V + hidden(s)))``.
    ``width=None`` uses hard visibility; ``hidden_map`` the hidden points' sun term linearised
    (:func:`hidden_sun` with ``linearise_at``), else it is evaluated exactly at ``s``."""
    n = data.surf.normal
    cos = jnp.maximum(s @ n, 0.0)
    if width is None:
        term = sun_term(data.surf, s, geom)
    else:
        term = cos * (1.0 - soft_occlusion(data.surf.position, s, geom, width, data.surf.tri))
    ind = data.indirect
    if ind is None:
        irr = ambient[:, None] + sun[:, None] * term[None, :]
    else:
        h = hidden_sun(ind, s, geom) if hidden_map is None else jnp.einsum("x,cxp->cp", s, hidden_map)
        irr = ambient[:, None] * ind.sky + ind.bounce + sun[:, None] * (term[None, :] + h)
    return gain * data.albedo[:, None] / jnp.pi * irr


def linear_light_fit(term, data: CardData):
    """Closed-form per-channel least squares of ``pi L / rho = I_a + E term`` (weights); with the
    data's indirect light ``pi L / rho - bounce = I_a sky + E term`` (the hidden points' sun share
    left out: it is small, and this only ranks directions and starts the solve)."""
    w = np.asarray(data.weight)
    y = np.asarray(data.L) * np.pi / np.asarray(data.albedo)[:, None]
    ind = data.indirect
    if ind is None:
        A = np.stack([np.ones_like(term), term], 1) * w[:, None]
        sol, res, *_ = np.linalg.lstsq(A, (y * w[None]).T, rcond=None)
        amb, sun = np.maximum(sol[0], 1e-6), np.maximum(sol[1], 1e-6)
        r = (A @ np.stack([amb, sun])) - (y * w[None]).T
        return amb, sun, float(np.sum(r * r))
    sky, bounce = np.asarray(ind.sky), np.asarray(ind.bounce)
    amb, sun, cost = np.zeros(3), np.zeros(3), 0.0
    for c in range(3):
        A = np.stack([sky[c], term], 1) * w[:, None]
        b = (y[c] - bounce[c]) * w
        sol = np.linalg.lstsq(A, b, rcond=None)[0]
        amb[c], sun[c] = max(sol[0], 1e-6), max(sol[1], 1e-6)
        r = A @ np.array([amb[c], sun[c]]) - b
        cost += float(np.sum(r * r))
    return amb, sun, cost
