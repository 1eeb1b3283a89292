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

__all__ = ["soft_occlusion", "card_model", "card_radiance", "linear_light_fit", "linear_light_costs"]


def _visible_through(points, d, e1, e2, v0, v1, v2, normal, plane, width, tri_ids, ignore_tri):
    """``prod_t (1 - inside_t)`` ``(M,)`` over the triangles given (``(C, 3)`` arrays, their
    indices ``tri_ids (C,)``): the soft visibility through these occluders alone."""
    V = jnp.stack([v0, v1, v2])  # (3, C, 3)
    X = V @ e1
    Y = V @ e2
    Xn, Yn = jnp.roll(X, -1, 0), jnp.roll(Y, -1, 0)
    area2 = jnp.sum(X * Yn - Y * Xn, 0)
    s = jnp.sign(area2)
    elen = jnp.sqrt((Xn - X) ** 2 + (Yn - Y) ** 2)
    elen = jnp.where(elen > 0, elen, 1.0)
    qx = e1 @ points
    qy = e2 @ points
    # (3 edges, C, M) signed distances
    dist = s[None, :, None] * ((X[..., None] - qx) * (Yn[..., None] - qy) - (Y[..., None] - qy) * (Xn[..., None] - qx)) / elen[..., None]
    # a smooth minimum over the three edges (log-sum-exp at the same width) keeps the gradient
    # continuous where the nearest edge changes
    smin = -width * jax.nn.logsumexp(-dist / width, axis=0)
    inside = jax.nn.sigmoid(smin / width)  # (C, M)
    nd = normal @ d
    front = jax.lax.stop_gradient((plane[:, None] - normal @ points) * jnp.sign(nd)[:, None] > 0)
    use = front & (jnp.abs(area2) > 0)[:, None]
    if ignore_tri is not None:
        use = use & (tri_ids[:, None] != ignore_tri[None, :])
    return jnp.prod(jnp.where(use, 1.0 - inside, 1.0), axis=0)


# occluder blocks of the chunked soft occlusion (``n_blocks``): the light fit pads its occluder
# sets to one size and loops over this many triangles at a time, so one compiled solver serves
# every occluder set of a fit and a step costs what the set holds
OCCLUDER_BLOCK = 8


def soft_occlusion(points: Float[Array, "3 M"], direction: Float[Array, "3"], geom: Geometry, width,
                   ignore_tri=None, n_blocks=None) -> Float[Array, " M"]:
    """Differentiable occlusion toward a sun, in [0, 1]; the hard test as ``width -> 0``.

    Light-space signed distance of the point's projection to each occluder's nearest edge
    (positive inside), through a logistic of ``width`` (internal units): the shadow edge gets a
    smooth ramp whose position moves with the direction, so the gradient w.r.t. the sun is
    non-zero near shadow edges. The plane-side test (is the triangle between point and sun) is
    kept hard: it only changes where a point crosses an occluder's plane. Degenerate triangles
    (zero light-space area) occlude nothing.

    ``n_blocks`` (an int32 scalar, may be traced): only the first ``n_blocks *``
    :data:`OCCLUDER_BLOCK` triangles are occluders, visited a block at a time by a loop whose trip
    count is not part of the compiled program (the triangle count must be a multiple of the block).
    """
    d = direction
    e1, e2 = orthonormal_basis(d)
    if n_blocks is None:
        vis = _visible_through(points, d, e1, e2, geom.v0, geom.v1, geom.v2, geom.normal, geom.plane, width,
                               jnp.arange(geom.num_triangles), ignore_tri)
        return 1.0 - vis
    B = OCCLUDER_BLOCK
    if geom.num_triangles % B:
        raise ValueError(f"soft_occlusion(n_blocks=...) needs a triangle count that is a multiple of {B}, "
                         f"got {geom.num_triangles}")

    def block(k, vis):
        take = lambda a: jax.lax.dynamic_slice_in_dim(a, k * B, B, 0)  # noqa: E731
        return vis * _visible_through(points, d, e1, e2, take(geom.v0), take(geom.v1), take(geom.v2),
                                      take(geom.normal), take(geom.plane), width, k * B + jnp.arange(B), ignore_tri)

    vis = jax.lax.fori_loop(0, n_blocks, block, jnp.ones(points.shape[1], points.dtype))
    return 1.0 - vis


def _soft_term_plain(s, n, pts, tri, width, geom, n_blocks=None):
    return jnp.maximum(s @ n, 0.0) * (1.0 - soft_occlusion(pts, s, geom, width, tri, n_blocks))


_soft_term_in_s = jax.custom_jvp(_soft_term_plain)


@_soft_term_in_s.defjvp
def _soft_term_in_s_jvp(primals, tangents):
    """``max(0, n.s) (1 - soft_occlusion)`` ``(M,)`` differentiated in ``s`` alone (the tangents
    of the card, the mesh, the width and the block count are ignored): linearised once with the
    three tangents of ``s``, any tangent is mapped through that ``(M, 3)`` Jacobian, so
    ``jacfwd`` over the fit's 8 parameters (of which only the direction's 2 reach this term)
    costs 3 passes through the soft occlusion instead of 8."""
    s, n, pts, tri, width, geom, n_blocks = primals
    f = lambda d: _soft_term_plain(d, n, pts, tri, width, geom, n_blocks)  # noqa: E731
    # the primal does not depend on the batched tangents, so vmap keeps it (and its loop) unbatched
    y, J = jax.vmap(lambda t: jax.jvp(f, (s,), (t,)), out_axes=(None, 1))(jnp.eye(3, dtype=s.dtype))
    return y, J @ tangents[0]


def card_model(s: Float[Array, "3"], ambient: Float[Array, "3"], sun: Float[Array, "3"], gain, data: CardData,
               geom: Geometry, width=None, hidden_map=None, direction_only_jvp: bool = False,
               n_blocks=None) -> Float[Array, "3 M"]:
    """Predicted card values ``gain * rho/pi * (I_a + E max(0, n.s) V)``, ``(3, M)``; with the
    data's :class:`Indirect` light ``gain * rho/pi * (I_a sky + bounce + E (max(0, n.s) V + hidden(s)))``.
    ``width=None`` uses hard visibility; ``hidden_map`` the hidden points' sun term linearised
    (:func:`hidden_sun` with ``linearise_at``), else it is evaluated exactly at ``s``.
    ``direction_only_jvp``: the soft term's derivatives are taken in ``s`` only (the card and
    mesh held constant; what the light fit needs, at a third of the cost of its Jacobian).
    ``n_blocks``: the soft visibility over the first ``n_blocks`` occluder blocks only
    (:func:`soft_occlusion`)."""
    n = data.surf.normal
    cos = jnp.maximum(s @ n, 0.0)
    if width is None:
        term = sun_term(data.surf, s, geom)
    elif direction_only_jvp:
        term = _soft_term_in_s(s, data.surf.normal, data.surf.position, data.surf.tri, jnp.asarray(width, s.dtype), geom,
                               n_blocks)
    else:
        term = cos * (1.0 - soft_occlusion(data.surf.position, s, geom, width, data.surf.tri, n_blocks))
    ind = data.indirect
    h = None
    if ind is not None:
        h = hidden_sun(ind, s, geom) if hidden_map is None else jnp.einsum("x,cxp->cp", s, hidden_map)
    return card_radiance(term, h, ambient, sun, gain, data)


def card_radiance(term, hidden, ambient, sun, gain, data: CardData, xp=jnp):
    """``gain * rho/pi * (I_a + E term)`` ``(3, M)`` from the sun term ``(M,)``; with the data's
    :class:`Indirect` light ``gain * rho/pi * (I_a sky + bounce + E (term + hidden))`` (``hidden``
    the hidden points' sun term ``(3, M)``). ``xp=np`` evaluates it in NumPy float64 on the host
    (the light fit's ranking of its starts), else in JAX (:func:`card_model`)."""
    a = (lambda v: np.asarray(v, np.float64)) if xp is np else jnp.asarray  # noqa: E731
    ind = data.indirect
    amb, E = a(ambient)[:, None], a(sun)[:, None]
    if ind is None:
        irr = amb + E * term[None, :]
    else:
        irr = amb * a(ind.sky) + a(ind.bounce) + E * (term[None, :] + hidden)
    return gain * a(data.albedo)[:, None] / xp.pi * irr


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


def linear_light_costs(terms, data: CardData) -> np.ndarray:
    """The residual cost of :func:`linear_light_fit` for each of ``terms (K, M)`` at once,
    ``(K,)`` float64: per direction and channel the 2 x 2 normal equations of the same weighted
    least squares, the intensities clamped at ``1e-6`` as there (the rare rank-deficient
    direction - no card pixel lit - goes through :func:`linear_light_fit` itself). Ranks the
    hemisphere grid and the refinement caps, ~1500 directions, without a solve per direction."""
    terms = np.asarray(terms, np.float64)
    w = np.asarray(data.weight, np.float64)
    y = np.asarray(data.L, np.float64) * np.pi / np.asarray(data.albedo, np.float64)[:, None]
    ind = data.indirect
    sky = np.ones_like(y) if ind is None else np.asarray(ind.sky, np.float64)
    b = (y - (0.0 if ind is None else np.asarray(ind.bounce, np.float64))) * w  # (3, M)
    a1 = sky * w  # (3, M): the ambient column; the sun column is terms * w for every channel
    a2 = terms * w  # (K, M)
    s11 = np.sum(a1 * a1, 1)  # (3,)
    s12 = a2 @ a1.T  # (K, 3)
    s22 = np.sum(a2 * a2, 1)[:, None]  # (K, 1)
    r1 = np.sum(a1 * b, 1)  # (3,)
    r2 = a2 @ b.T  # (K, 3)
    det = s11 * s22 - s12 * s12
    ok = np.all(det > 1e-9 * s11 * np.maximum(s22, 1e-300), 1)
    safe = np.where(det > 0, det, 1.0)
    amb = np.maximum((s22 * r1 - s12 * r2) / safe, 1e-6)
    sun = np.maximum((s11 * r2 - s12 * r1) / safe, 1e-6)
    # |A x - b|^2 = x^T (A^T A) x - 2 x^T A^T b + b^T b, per channel
    bb = np.sum(b * b, 1)
    cost = np.sum(amb * amb * s11 + 2 * amb * sun * s12 + sun * sun * s22 - 2 * (amb * r1 + sun * r2) + bb, 1)
    for k in np.nonzero(~ok)[0]:
        cost[k] = linear_light_fit(terms[k].astype(np.float32), data)[2]
    return cost
