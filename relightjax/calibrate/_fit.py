"""The robust Levenberg-Marquardt light fit of the card model (:func:`fit_lighting`) and its
result with the covariance (:class:`LightFit`)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.flatten_util
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from ..errors import NumericalError
from ..geometry import Geometry
from ..irradiance import sun_term_jit
from ..lights import Lighting, safe_normalize
from ..shadow import orthonormal_basis
from ..xla import jit
from ._crude import grid_search, refine_direction
from ._indirect import hidden_sun_at, linearised_hidden
from ._model import OCCLUDER_BLOCK, card_model, card_radiance, linear_light_fit
from ._types import CardData, NotIdentifiable

__all__ = ["LightFit", "fit_lighting", "param_index"]

def param_index(y) -> dict:
    """``{name: indices (k,) int}``: where each named parameter of the pytree ``y`` sits in
    ``jax.flatten_util.ravel_pytree(y)``'s vector (the covariance and Jacobian columns), read off
    the ravel itself rather than assumed."""
    flat, unravel = jax.flatten_util.ravel_pytree(y)
    pos = unravel(jnp.arange(flat.size, dtype=flat.dtype))
    return {k: np.rint(np.asarray(v)).astype(int).reshape(-1) for k, v in pos.items()}


@dataclasses.dataclass
class LightFit:
    """Result of :func:`fit_lighting`.

    ``lighting`` the fitted lighting (one sun + ambient); ``sun_std_deg`` the 1-sigma angular
    uncertainty of the sun direction (largest axis); ``ambient_std``/``sun_std`` RGB 1-sigma;
    ``covariance (8, 8)`` of the parameters from ``sigma^2 (J^T W J)^-1``, its rows and columns
    named by ``param_index`` (``{"t": the sun direction's tangent chart (2), "la": log ambient
    RGB, "ls": log sun RGB}`` -> indices; :meth:`block`); residual statistics in the photo's units; ``result`` the solver's
    result of the winning start; ``starts`` how many starts were tried; ``indirect`` the card
    model's indirect light (``'none'``: the paper's model, else :attr:`Indirect.mode`).
    """

    lighting: Lighting
    sun_direction: np.ndarray
    sun_std_deg: float
    ambient_std: np.ndarray
    sun_std: np.ndarray
    covariance: np.ndarray
    residual_rms: float
    residual_median_abs: float
    inlier_fraction: float
    n_pixels: int
    n_sunlit: int
    result: str
    steps: int
    starts: int
    cost: float
    indirect: str = "none"
    # for :mod:`relightjax.estimate.diagnostics`: the weighted residuals ``(3 M,)`` and Jacobian
    # ``(3 M, 8)`` at the solution (photo units; channel-major rows, columns named by
    # ``param_index``, ``t`` in the tangent basis ``orthonormal_basis(s)``)
    residuals: np.ndarray | None = None
    jacobian: np.ndarray | None = None
    weight: np.ndarray | None = None
    param_index: dict = dataclasses.field(default_factory=dict)
    # every start after the widest soft visibility: ``[(direction (3,), cost, converged)]`` (cost as
    # :attr:`cost`: the hard model's mean per-pixel error), for a second minimum as good as the winner
    alternatives: list = dataclasses.field(default_factory=list)

    def block(self, a: str, b: str | None = None, cov: np.ndarray | None = None) -> np.ndarray:
        """The ``(a, b)`` block (``b = a`` by default) of ``cov`` (default :attr:`covariance`), a
        matrix whose rows and columns are the fit's parameters, by name (``'t'``, ``'la'``, ``'ls'``)."""
        cov = self.covariance if cov is None else cov
        return cov[np.ix_(self.param_index[a], self.param_index[a if b is None else b])]


def _chart(s0):
    e1, e2 = orthonormal_basis(s0)
    return lambda t: safe_normalize(s0 + t[0] * e1 + t[1] * e2)


def _residuals(y, args):
    s0, width, w, data, geom, n_blocks, scale, hmap = args
    s = _chart(s0)(y["t"])
    pred = card_model(s, jnp.exp(y["la"]), jnp.exp(y["ls"]), 1.0, data, geom, width, hmap, direction_only_jvp=True,
                      n_blocks=n_blocks)
    return (jnp.sqrt(w)[None, :] * (pred - data.L) / scale).reshape(-1)


class _LevenbergMarquardt(optx.AbstractGaussNewton):
    """optimistix's Levenberg-Marquardt (its damped Newton descent and classical trust region),
    which also stops once the Gauss-Newton step at the accepted point would move the parameters
    by less than ``sigma_frac`` of their 1-sigma uncertainty (``|Q^T r|^2 < sigma_frac^2 |r|^2 /
    dof``: the step's length in the metric ``J^T J / sigma^2``, sigma^2 = ``|r|^2 / dof``). In
    float32 the Cauchy test alone kept a converged solve going for ~10 more steps: each tried a
    step whose loss change was rounding noise, was rejected, and shrank the trust region 4x until
    the step was too small to change anything."""

    rtol: float
    atol: float
    norm: Callable = optx.max_norm
    descent: optx.DampedNewtonDescent = optx.DampedNewtonDescent(linear_solver=lx.QR())
    search: optx.ClassicalTrustRegion = optx.ClassicalTrustRegion()
    verbose: Callable = lambda **kw: None  # noqa: E731
    sigma_frac: float = 0.03

    def terminate(self, fn, y, args, options, state, tags):
        J = state.f_info.jac.as_matrix()  # (3 M, 8): the linearised residuals at the accepted point
        r = state.f_info.residual
        qtr = jnp.linalg.qr(J, mode="reduced")[0].T @ r
        dof = max(r.size - J.shape[1], 1)
        small = jnp.sum(qtr ** 2) * dof < self.sigma_frac ** 2 * jnp.sum(r ** 2)
        return state.terminate | (small & (state.num_accepted_steps > 0)), state.result


@jit(static_argnames=("rtol", "max_steps"))
def _solve(y0, s0, width, w, data, geom, n_blocks, scale, hmap, rtol, max_steps):
    # the damped step through a QR of the (3 M, 8) Jacobian (optimistix's default). The 8 x 8 normal
    # equations (lx.Normal(lx.Cholesky())) were 6.5x faster a step on the demo card at the same
    # answer, but they square the condition number: in float32 the bounce-light card of
    # tests/test_calibrate.py then reached max_steps from every start (docs/performance.md)
    solver = _LevenbergMarquardt(rtol=rtol, atol=rtol * 1e-2)
    args = (s0, width, w, data, geom, n_blocks, scale, hmap)
    sol = optx.least_squares(_residuals, solver, y0, args=args, max_steps=max_steps, throw=False)
    r = _residuals(sol.value, args)
    # the Jacobian at the solution (the covariance's, for the last solve of a fit): here rather than
    # in a program of its own, which cost a second compile of the whole model
    return sol.value, sol.result, sol.stats["num_steps"], r, _jacobian(sol.value, args)


_CULL_DEG = 20.0
_HOPS = 2  # recentred culls before a solve that keeps leaving its cone goes on every triangle
# starts after the widest soft visibility: one within this angle of a better one is in its basin,
# one whose cost is this many times the best's is not worth the rest of the schedule
_SAME_BASIN_DEG = 1.0
_COST_FACTOR = 2.0


def _angle(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def _occluders(data: CardData, geom: Geometry, s0, width: float, cone_deg: float = _CULL_DEG):
    """The card data and the triangles that can shadow the card for a sun within ``cone_deg`` of
    ``s0`` (a solve's reach; a solve that goes further goes on from there with that direction's
    occluders, and on every triangle after a few such moves): a triangle is
    dropped when no card point lies behind its plane as seen from the sun (and the sun is not
    within the cone of that plane), or when its bounding circle in light space is farther from
    the card's than the cone's sweep over their distance plus a soft-visibility margin. The soft
    occlusion is a product over triangles, so a dropped triangle changes nothing as long as it
    could not shadow the card. Returns ``(data, geom)`` with the pixels' own-triangle indices
    remapped, the triangle set padded and its block count (:func:`_subset`)."""
    s0 = np.asarray(s0, np.float64)
    s0 = s0 / np.linalg.norm(s0)
    P = np.asarray(data.surf.position, np.float64)  # (3, M)
    V = np.stack([np.asarray(geom.v0), np.asarray(geom.v1), np.asarray(geom.v2)]).astype(np.float64)  # (3, T, 3)
    n = np.asarray(geom.normal, np.float64)
    plane = np.asarray(geom.plane, np.float64)
    nd = n @ s0
    side = (plane[:, None] - n @ P) * np.sign(nd)[:, None] > 0  # (T, M): the plane is between point and sun
    near_plane = np.abs(nd) < math.sin(math.radians(cone_deg))
    e1, e2 = (np.asarray(v, np.float64) for v in orthonormal_basis(jnp.asarray(s0, jnp.float32)))
    pc = P.mean(1)
    pr = float(np.max(np.linalg.norm(P - pc[:, None], axis=0)))
    tc = V.mean(0)  # (T, 3)
    tr = np.max(np.linalg.norm(V - tc[None], axis=-1), 0)
    d = tc - pc
    light = np.hypot(d @ e1, d @ e2)
    reach = (np.linalg.norm(d, axis=1) + pr + tr) * math.tan(math.radians(cone_deg)) + 20.0 * width
    keep = (side.any(1) | near_plane) & (light < pr + tr + reach) & (np.linalg.norm(n, axis=1) > 0)
    if not keep.any():
        keep[:] = False
        keep[np.asarray(data.surf.tri)[np.asarray(data.surf.tri) >= 0][:1]] = True
    return _subset(data, geom, np.nonzero(keep)[0])


def _padded_size(n: int) -> int:
    """The triangle count every occluder set of a fit is padded to: the scene's, rounded up to a
    whole number of :data:`OCCLUDER_BLOCK` (the solver loops over the kept blocks only, so one
    compiled program serves every set)."""
    return OCCLUDER_BLOCK * max(-(-n // OCCLUDER_BLOCK), 1)


def _subset(data: CardData, geom: Geometry, idx):
    """``(data, geom, n_blocks)`` keeping the triangles ``idx`` (ascending) first, padded to
    :func:`_padded_size` of the scene with degenerate triangles (zero area, normal and plane:
    :func:`soft_occlusion` skips them); the pixels' own-triangle indices remapped (-1 where their
    triangle is dropped); ``n_blocks`` the number of occluder blocks that hold the kept ones."""
    size = _padded_size(geom.num_triangles)
    pad = size - len(idx)
    sel = np.asarray(idx, np.int64)

    def take(a, fill=0):  # on the host: eager jnp ops here compiled once per set size
        a = np.asarray(a)[sel]
        return jnp.asarray(np.concatenate([a, np.full((pad,) + a.shape[1:], fill, a.dtype)]))

    sub = dataclasses.replace(geom, v0=take(geom.v0), v1=take(geom.v1), v2=take(geom.v2), normal=take(geom.normal),
                              plane=take(geom.plane), part=take(geom.part, -1), orient=take(geom.orient))
    remap = np.full(geom.num_triangles + 1, -1, np.int32)
    remap[idx] = np.arange(len(idx), dtype=np.int32)
    surf = dataclasses.replace(data.surf, tri=jnp.asarray(remap[np.asarray(data.surf.tri)], jnp.int32))
    n_blocks = jnp.int32(max(-(-len(idx) // OCCLUDER_BLOCK), 1))
    return dataclasses.replace(data, surf=surf), sub, n_blocks


def _hidden_map(data: CardData, s0, geom: Geometry):
    """The hidden card points' sun term linearised at ``s0`` (None without indirect light)."""
    ind = data.indirect
    if ind is None or ind.num_hidden == 0:
        return None
    return linearised_hidden(ind, jnp.asarray(s0, jnp.float32), geom)


# the fit's host loop calls the sun term a few dozen times with the same shapes: one compile,
# shared with the crude estimate and the diagnostics (unjitted, every call ran op by op)
_sun_term = sun_term_jit


def _hard_prediction(s, ambient, sun, data: CardData, geom: Geometry) -> np.ndarray:
    """:func:`card_model` with hard visibility (gain 1), ``(3, M)`` float64, from the shared
    compiled sun term and hidden-point map (a jitted hard card model was one more program)."""
    s = jnp.asarray(s, jnp.float32)
    term = np.asarray(_sun_term(data.surf, s, geom), np.float64)
    hidden = None if data.indirect is None else hidden_sun_at(data.indirect, s, geom)
    return card_radiance(term, hidden, ambient, sun, 1.0, data, xp=np)


def _jacobian(y, args):
    """``d residuals / d ravel(y)`` ``(3 M, 8)`` (forward mode: 8 parameters)."""
    flat, unravel = jax.flatten_util.ravel_pytree(y)
    return jax.jacfwd(lambda v: _residuals(unravel(v), args))(flat)


# ``(s, ds/dt (3, 2))`` of the chart at ``s0`` at ``t``
_chart_jacobian = jit(lambda s0, t: (_chart(s0)(t), jax.jacfwd(_chart(s0))(t)))


def _rechart(J: np.ndarray, s0, t, index: dict) -> np.ndarray:
    """``J`` (columns ``index["t"]`` the tangent coordinates of ``_chart(s0)`` at ``t``) with those
    columns in the chart centred on the point itself, ``s = _chart(s0)(t)``, at ``t = 0``: ``J_t A``
    with ``A = (ds/dt_old)^+ ds/dt_new`` (both tangent to the sphere at ``s``: the chain rule)."""
    s, old = _chart_jacobian(jnp.asarray(s0, jnp.float32), jnp.asarray(t, jnp.float32))
    _, new = _chart_jacobian(s, jnp.zeros(2, jnp.float32))
    A = np.linalg.pinv(np.asarray(old, np.float64)) @ np.asarray(new, np.float64)
    out = J.copy()
    out[:, index["t"]] = J[:, index["t"]] @ A
    return out


def fit_lighting(data: CardData, geom: Geometry, init: Lighting | None = None, up=(0.0, 0.0, 1.0),
                 widths=(9.0, 3.0, 1.0), irls_rounds: int = 2, n_starts: int = 3,
                 angular_diameter_deg: float = 0.53, rtol: float = 1e-6, max_steps: int = 200,
                 indirect: str = "auto") -> LightFit:
    """Fit sun direction, ambient and sun RGB to the card's pixels (see the module docstring).

    ``indirect``: ``'auto'`` models the indirect light the data carry (:func:`card_pixels`
    gathers it from the photo: ``'scene'`` by default), ``'none'`` ignores it (the paper's model,
    in which the bounce light is absorbed into the ambient), ``'scene'``/``'ground'`` require the
    data to carry that kind.

    ``init``: a starting lighting (e.g. the crude estimate), tried first; ``widths``: the soft
    visibility schedule in units of the final width, whose logistic edge has the spread of the
    photo's shadow edges: a pixel's box filter over its footprint on the card combined with the
    sun's penumbra at half the card's size;
    ``irls_rounds``: Cauchy reweighting rounds at each width; ``n_starts``: extra starts from
    the best distinct hemisphere-grid directions. Every start is solved at the widest width; only
    those that did not land within 1 degree of a better one and cost at most twice the best go
    through the rest of the schedule. The solver compiles once per fit (occluder sets padded to the
    scene's size, the soft visibility looping over the kept blocks only), and the soft term's Jacobian is taken in the direction alone. Raises :class:`NotIdentifiable` when no card
    pixel is in direct sun under the fit, :class:`NumericalError` when every start failed.
    """
    if indirect == "none":
        data = dataclasses.replace(data, indirect=None)
    elif indirect in ("scene", "ground", "sky"):
        have = None if data.indirect is None else data.indirect.mode
        if have != indirect:
            raise ValueError(f"fit_lighting(indirect={indirect!r}) needs card data gathered with "
                             f"card_pixels(..., indirect={indirect!r}) (these carry {have!r})")
    elif indirect != "auto":
        raise ValueError(f"indirect must be 'auto', 'none', 'scene', 'ground' or 'sky', got {indirect!r}")
    M = data.size
    w_data = np.asarray(data.weight, np.float32)
    Lnp = np.asarray(data.L)
    scale = jnp.float32(max(float(np.median(Lnp[:, w_data > 0])), 1e-6))
    P = np.asarray(data.surf.position)[:, w_data > 0]
    card_radius = float(np.max(np.linalg.norm(P - P.mean(1, keepdims=True), axis=0)))
    # match the spread of the photo's shadow edges: a pixel's box filter (std F / sqrt 12) and the
    # sun's penumbra at about half the card's size (a disc of diameter p: std p / 4); a logistic
    # of scale w has std pi w / sqrt 3
    penumbra = math.radians(angular_diameter_deg) * 0.5 * card_radius
    std = math.hypot(data.footprint / math.sqrt(12.0), penumbra / 4.0)
    final = max(std * math.sqrt(3.0) / math.pi, 1e-6 * card_radius)
    widths = tuple(float(f) * final for f in widths)
    starts = []
    if init is not None and init.num_suns:
        starts.append(np.asarray(init.sun_direction[0], np.float32))
    if n_starts > 0:
        starts += list(grid_search(data, geom, up, keep=int(n_starts)))
    if not starts:
        raise ValueError("fit_lighting needs a start: give init (e.g. the crude estimate) or n_starts >= 1")
    good = w_data > 0

    def reweight(r, w):
        # Cauchy weights; the scale is robust (median residual) but floored at 20% of the signal,
        # so on clean data the few shadow-edge pixels - the informative ones - keep their weight
        rr = np.asarray(r).reshape(3, M)
        rp = np.sqrt(np.sum(rr ** 2, 0)) / np.sqrt(np.maximum(np.asarray(w), 1e-12))
        c = max(4.0 * 1.4826 * float(np.median(rp[good])), 0.2)  # residuals are in units of `scale`
        return jnp.asarray(np.where(good, w_data / (1.0 + (rp / c) ** 2), 0.0).astype(np.float32))

    def run(s0, y, w, schedule, rounds):
        """Least squares through the width schedule, then ``rounds - 1`` reweighted solves at the
        last width (reweighting before convergence would down-weight exactly the shadow-edge
        pixels that a slightly wrong direction mispredicts)."""
        result, steps, r = None, 0, None
        plan = [(wd, False) for wd in schedule] + [(schedule[-1], True)] * (rounds - 1)
        for width, rew in plan:
            if rew:
                w = reweight(r, w)
            hmap = _hidden_map(data, s0, geom)
            d_sub, g_sub, nb = _occluders(data, geom, s0, widths[0])
            y1, result, n, r, J = _solve(y, s0, jnp.float32(width), w, d_sub, g_sub, nb, scale, hmap, rtol, max_steps)
            for hop in range(_HOPS + 1):
                if _angle(_chart(s0)(y1["t"]), s0) <= _CULL_DEG:
                    break
                # moved beyond the culling cone: go on from where it got to, with the occluders of
                # that direction (a cone of its own), or on every triangle after _HOPS such moves
                s0 = _chart(s0)(y1["t"])
                y = {**y1, "t": jnp.zeros(2, jnp.float32)}
                hmap = _hidden_map(data, s0, geom)
                d_sub, g_sub, nb = (_subset(data, geom, np.arange(geom.num_triangles)) if hop == _HOPS else
                                    _occluders(data, geom, s0, widths[0]))
                y1, result, n2, r, J = _solve(y, s0, jnp.float32(width), w, d_sub, g_sub, nb, scale, hmap, rtol,
                                              max_steps)
                n = n + n2
            y = y1
            steps += int(n)
            # recentre the chart on the new direction so t stays small (no drift, no pole)
            chart = (s0, y["t"])  # the last solve's chart (its Jacobian's t columns)
            s0 = _chart(s0)(y["t"])
            y = {**y, "t": jnp.zeros(2, jnp.float32)}
        return dict(y=y, s0=s0, w=w, r=r, J=J, chart=chart, cost=_select_cost(y, s0), result=result, steps=steps,
                    ok=bool(result == optx.RESULTS.successful))

    def _select_cost(y, s0):
        # starts are compared on one footing: the unweighted mean per-pixel error of the hard
        # model (IRLS weights differ between starts, so their weighted costs do not compare)
        pred = _hard_prediction(_chart(s0)(y["t"]), np.exp(np.asarray(y["la"])), np.exp(np.asarray(y["ls"])), data, geom)
        e = np.sqrt(np.sum((pred - Lnp) ** 2, 0))[w_data > 0]
        return float(np.mean(e))

    # every start through the widest soft visibility; a start that lands in the basin of a better
    # one (within _SAME_BASIN_DEG of it) or far above the best cost stops there, the others go
    # through the rest of the width schedule; the best final cost wins and gets the remaining
    # reweighting rounds at the final width
    rank = lambda c: (not c["ok"], c["cost"])  # noqa: E731
    cands = []
    for s_start in starts:
        s0 = jnp.asarray(refine_direction(s_start, data, geom))
        amb, sun, _ = linear_light_fit(np.asarray(_sun_term(data.surf, s0, geom)), data)
        y = {"t": jnp.zeros(2, jnp.float32), "la": jnp.log(jnp.asarray(amb, jnp.float32)),
             "ls": jnp.log(jnp.asarray(sun, jnp.float32))}
        cands.append(run(s0, y, jnp.asarray(w_data), widths[:1], 1))
    cands.sort(key=rank)
    kept = []
    for c in cands:
        if (not kept or (c["cost"] <= _COST_FACTOR * kept[0]["cost"]
                         and all(_angle(c["s0"], k["s0"]) > _SAME_BASIN_DEG for k in kept))):
            kept.append(c)
    steps0 = sum(c["steps"] for c in cands)
    if len(widths) > 1:
        kept = [run(c["s0"], c["y"], c["w"], widths[1:], 1) for c in kept]
    first = min(kept, key=rank)
    best = run(first["s0"], first["y"], first["w"], widths[-1:], irls_rounds + 1)
    best["steps"] += steps0 + sum(c["steps"] for c in kept)
    if not best["ok"]:
        raise NumericalError(f"the light fit did not converge from any of {len(starts)} starts "
                             f"(solver result: {best['result']})")
    y, s0, w = best["y"], best["s0"], best["w"]
    s = np.asarray(_chart(s0)(y["t"]))
    hard = np.asarray(_sun_term(data.surf, jnp.asarray(s), geom))
    n_lit = int(np.sum((hard > 0.05) & (w_data > 0)))
    if n_lit < max(10, int(0.01 * M)):
        raise NotIdentifiable(f"only {n_lit} calibration-card pixels are in direct sun under the best fit: "
                              "the sun direction and strength are not identifiable from this photo")
    # uncertainty at the final width, with the final robust weights: the last solve's Jacobian at
    # its solution, its direction columns taken to the chart centred on that solution
    index = param_index(y)
    J = _rechart(np.asarray(best["J"], np.float64), *best["chart"], index) * float(scale)
    r = np.asarray(best["r"], np.float64) * float(scale)
    dof = max(len(r) - J.shape[1], 1)
    sigma2 = float(np.sum(r ** 2) / dof)
    JTJ = J.T @ J
    cov = sigma2 * np.linalg.pinv(JTJ)
    cov_t = cov[np.ix_(index["t"], index["t"])]
    sun_std_deg = float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(cov_t).max(), 0.0))))
    amb = np.exp(np.asarray(y["la"], np.float64))
    E = np.exp(np.asarray(y["ls"], np.float64))
    rp = np.asarray(best["r"]).reshape(3, M) * float(scale) / np.sqrt(np.maximum(np.asarray(w), 1e-12))
    resid = np.sqrt(np.sum(rp ** 2, 0))[w_data > 0]
    inl = float(np.mean((np.asarray(w)[w_data > 0] / w_data[w_data > 0]) > 0.5))
    lt = Lighting.create(ambient=amb, suns=[(s, E, angular_diameter_deg)])
    return LightFit(lighting=lt, sun_direction=s, sun_std_deg=sun_std_deg,
                    ambient_std=amb * np.sqrt(np.maximum(np.diag(cov)[index["la"]], 0)),
                    sun_std=E * np.sqrt(np.maximum(np.diag(cov)[index["ls"]], 0)), covariance=cov,
                    residual_rms=float(np.sqrt(np.mean(resid ** 2))), residual_median_abs=float(np.median(resid)),
                    inlier_fraction=inl, n_pixels=int(np.sum(w_data > 0)), n_sunlit=n_lit,
                    result="successful", steps=best["steps"], starts=len(starts), cost=best["cost"],
                    indirect="none" if data.indirect is None else data.indirect.mode,
                    residuals=r, jacobian=J, weight=np.asarray(w), param_index=index,
                    alternatives=[(np.asarray(c["s0"], np.float64), float(c["cost"]), bool(c["ok"])) for c in cands])
