"""Reflectance from the photo (inverse radiosity, host side, float64), the dense multi-bounce
operator and the ``auto`` rule."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import NumericalError
from .layout import Layout
from .options import AUTO_MIN_SHARE, AUTO_MIN_SLOPE, TransportOptions


# ---------------------------------------------------------------------------------------------
# reflectance from the photo (host side, float64)
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass
class Estimate:
    """Result of :func:`estimate`: ``reflectance (M, 3)``, ``exitance (M, 3)`` under the
    original lighting, the counts of clamped and hidden patches, the fixed point's residual and
    the auto-mode evidence (``indirect_share``, ``bounce_slope``: :func:`bounce_slope`)."""

    reflectance: np.ndarray
    exitance: np.ndarray
    clamped: int
    hidden: int
    visible: int
    residual: float
    indirect_share: float
    bounce_slope: float
    iterations: int


def gather_np(lay: Layout, B: np.ndarray, per_sample: bool = False) -> np.ndarray:
    """Host (numpy) twin of the device gather: patch exitances ``B (M, C)`` (or sub-sample
    exitances ``(S, C)`` with ``per_sample``) -> irradiance per pixel ``(N, C)`` through
    ``lay``'s links, smoothing and upsampling weights."""
    if not per_sample:
        B = B[lay.sample_patch]
    Bz = np.concatenate([B, np.zeros((1, B.shape[1]))], 0)
    Eg = Bz[lay.links_sample].mean(1)
    Eg = np.einsum("nj,njc->nc", lay.smooth_w, Eg[lay.smooth_idx])
    # tap by tap: the (N, 4, C) float64 temporary of one einsum was 96 MiB at 1 MP
    out = lay.up_w[:, 0, None] * Eg[lay.up_idx[:, 0]]
    for k in range(1, lay.up_idx.shape[1]):
        out += lay.up_w[:, k, None] * Eg[lay.up_idx[:, k]]
    return out


def sample_exitance(lay: Layout, B: np.ndarray, D_patch: np.ndarray, D_sample: np.ndarray | None) -> np.ndarray:
    """Host twin of :meth:`Transport.sample_exitance` for known patch exitances ``B (M, 3)``:
    ``B_s = B_p (D_s + E_p) / (D_p + E_p)`` with ``E_p = (F B)_p``, which is
    ``rho_p (D_s + E_p)`` whenever ``B_p = rho_p (D_p + E_p)`` and needs no reflectance (visible
    patches' exitances are observed). ``D_sample None``: every sub-sample takes its patch's
    exitance."""
    if D_sample is None:
        return B[lay.sample_patch]
    E = lay.F.astype(np.float64) @ B
    den = (D_patch + E)[lay.sample_patch]
    num = D_sample + E[lay.sample_patch]
    Bp = B[lay.sample_patch]
    return np.where(den > 0, Bp * num / np.where(den > 0, den, 1.0), Bp)


def solve_exitance(rho, F, D, B0=None, tol=1e-7, max_iter=2000):
    """Fixed point ``B = rho (D + F B)`` by Jacobi iteration (a contraction: rows of F sum to at
    most 1 and rho < 1). Raises :class:`NumericalError` if it does not converge."""
    B = rho * D if B0 is None else B0
    scale = max(float(np.max(np.abs(rho * D))), 1e-30)
    for it in range(max_iter):
        Bn = rho * (D + F @ B)
        err = float(np.max(np.abs(Bn - B))) / scale
        B = Bn
        if not np.isfinite(err):
            break
        if err < tol:
            return B, err
    raise NumericalError(f"the indirect-light transfer did not converge (relative change {err:.3g} after "
                         f"{max_iter} sweeps): reflectances too close to 1?")


def bounce_slope(L, D, E, ok, part) -> float:
    """Evidence for indirect light in the photo itself: the within-part regression slope of
    ``y = log(pi L / D)`` (the reflectance the direct model implies) on
    ``x = log((D + E) / D)`` (how much the transport adds). If the photo's light did bounce,
    ``pi L = rho (D + E)`` and ``y = log rho + x``: slope 1; in a world where nothing bounces,
    ``pi L = rho D``: slope 0. Per-part means are removed (albedo differs between parts); the
    texture within a part is noise uncorrelated with ``x``; the 5% most extreme residuals on
    either side are trimmed. ``L, D, E (N, 3)``; returns NaN when ``x`` does not vary."""
    lum = lambda a: a @ np.array([0.2126, 0.7152, 0.0722])
    l, d, e = lum(L), lum(D), lum(E)
    ok = ok & (l > 0) & (d > 1e-3 * max(float(np.median(d[ok])) if ok.any() else 0.0, 1e-30)) & (e >= 0)
    if ok.sum() < 64:
        return float("nan")
    y = np.log(l[ok] / d[ok])
    x = np.log1p(e[ok] / d[ok])
    p = part[ok]
    uniq, inv = np.unique(p, return_inverse=True)
    cnt = np.bincount(inv)
    x = x - (np.bincount(inv, x) / cnt)[inv]
    y = y - (np.bincount(inv, y) / cnt)[inv]
    lo, hi = np.quantile(y, [0.05, 0.95])
    keep = (y >= lo) & (y <= hi)
    sxx = float(np.sum(x[keep] ** 2))
    if sxx <= 1e-9 * max(int(keep.sum()), 1):
        return float("nan")
    return float(np.sum(x[keep] * y[keep]) / sxx)


def _solve_hidden(rho, F, D, B, hid, tol=1e-7, max_iter=2000):
    """Exitance of the hidden patches ``B_h = rho_h (D_h + F_h. B)`` with the visible ones held
    at their observed values (Jacobi; a contraction since rho < 1)."""
    B = B.copy()
    if not hid.any():
        return B
    Fh = F[hid]
    scale = max(float(np.max(np.abs(B))), 1e-30)
    for _ in range(max_iter):
        new = rho[hid] * (D[hid] + Fh @ B)
        err = float(np.max(np.abs(new - B[hid]))) / scale
        B[hid] = new
        if err < tol:
            return B
    raise NumericalError(f"the indirect light of the surfaces the camera does not see did not converge "
                         f"(relative change {err:.3g} after {max_iter} sweeps)")


def estimate(lay: Layout, photo, reliable, direct_px, direct_patch, part_px, options: TransportOptions,
             direct_sample: np.ndarray | None = None) -> Estimate:
    """Patch reflectances consistent with the photo (inverse radiosity, Yu et al. 1999).

    ``photo (N, 3)`` linear, ``reliable (N,)``, ``direct_px (N, 3)`` and ``direct_patch (M, 3)``
    the direct irradiance (sky included) under the original lighting, ``part_px (N,)``;
    ``direct_sample (S, 3)`` that of the sub-samples, which the final gather reads
    (:func:`sample_exitance`; None: the patch-resolution gather).

    A patch with reliable pixels is *visible*: its exitance is observed, ``B = pi mean(L)``.
    The exitance of the hidden patches follows from theirs, ``B_h = rho_h (D_h + F_h. B)``.
    With every exitance known, a visible patch's reflectance is ``sum pi L / sum (D + E)`` over
    its pixels (``E`` gathered from ``B`` at the pixels: dark pixels weigh little); a hidden
    patch takes the median of the visible patches of its part, else the value given for the
    part, else the area-weighted median of every visible patch, else ``prior_reflectance``.
    Hidden reflectances depend on visible ones and back: a few damped rounds. (Iterating on the
    visible exitance as well, ``B_v = rho_v (D + F B)``, is unstable when rho > 1/2 in a closed
    room: its gain at the fixed point is ``-pi L / D``.) The returned exitance is the forward
    solution ``B = rho (D + F B)`` with the final reflectances.
    """
    o = options
    L = np.asarray(photo, np.float64)
    Dp = np.asarray(direct_px, np.float64)
    Dm = np.asarray(direct_patch, np.float64)
    Ds = None if direct_sample is None else np.asarray(direct_sample, np.float64)
    M = lay.num_patches
    F = lay.F.astype(np.float64)
    pp = lay.pixel_patch
    sel = reliable & (pp >= 0)
    given = {int(k): np.asarray(v, np.float64) for k, v in dict(o.part_reflectance).items()}
    cnt = np.bincount(pp[sel], minlength=M)
    num = np.stack([np.bincount(pp[sel], np.pi * L[sel, c], minlength=M) for c in range(3)], 1)
    vis = cnt >= 2
    hid = ~vis
    B = np.zeros((M, 3))
    B[vis] = num[vis] / cnt[vis, None]
    rho = np.full((M, 3), float(o.prior_reflectance))
    for k, v in given.items():
        rho[lay.part == k] = v
    clamped = 0
    for it in range(o.iterations):
        B = _solve_hidden(rho, F, Dm, B, hid)
        E = gather_np(lay, sample_exitance(lay, B, Dm, Ds), per_sample=True)
        den = np.stack([np.bincount(pp[sel], (Dp + E)[sel, c], minlength=M) for c in range(3)], 1)
        ok = vis & np.all(den > 0, 1)
        new = rho.copy()
        new[ok] = num[ok] / den[ok]
        over = np.any(new[ok] > o.max_reflectance, 1)
        clamped = int(over.sum())
        new = np.clip(new, 0.0, o.max_reflectance)
        if ok.any():
            w = lay.area[ok]
            glob = np.array([_weighted_median(new[ok, c], w) for c in range(3)])
        else:
            glob = np.full(3, float(o.prior_reflectance))
        for q in np.unique(lay.part):
            inpart = lay.part == q
            target = inpart & ~ok
            if not target.any():
                continue
            if int(q) in given:
                new[target] = given[int(q)]
            elif (inpart & ok).any():
                new[target] = np.median(new[inpart & ok], 0)
            else:
                new[target] = glob
        # damping of the hidden patches' update (their value feeds back through E)
        rho = np.where(hid[:, None] & (it > 0), 0.5 * (rho + new), new)
        vis_final = ok
    B = _solve_hidden(rho, F, Dm, B, hid)
    E = gather_np(lay, sample_exitance(lay, B, Dm, Ds), per_sample=True)
    Bf, _ = solve_exitance(rho, F, Dm, B0=B)
    res = float(np.max(np.abs(Bf - rho * (Dm + F @ Bf)))) / max(float(np.max(np.abs(Bf))), 1e-30)
    luma = lambda x: x @ np.array([0.2126, 0.7152, 0.0722])
    v = pp >= 0
    share = float(np.sum(luma(E[v])) / max(np.sum(luma(Dp[v] + E[v])), 1e-30))
    return Estimate(reflectance=rho, exitance=Bf, clamped=clamped, hidden=int(M - vis_final.sum()),
                    visible=int(vis_final.sum()), residual=res, indirect_share=share,
                    bounce_slope=bounce_slope(L, Dp, E, reliable, part_px), iterations=o.iterations)


def _weighted_median(x, w) -> float:
    o = np.argsort(x)
    c = np.cumsum(w[o])
    return float(x[o][min(np.searchsorted(c, 0.5 * c[-1]), len(x) - 1)])


def _inverses(rho: np.ndarray, F64: np.ndarray):
    """``(c, (I - diag(rho_c) F)^-1 diag(rho_c))`` float64 for each channel, one at a time, the
    matrix inverted in place (LAPACK getrf/getri): with ``F`` and the caller's product, at most three
    (M, M) float64 arrays live at once, where ``np.linalg.inv(I - rho F)`` and its product held six
    (the identity, ``F``, ``rho F``, ``A``, LAPACK's copies; 32 MiB each at 2,019 patches)."""
    from scipy.linalg import inv as _inv

    M = F64.shape[0]
    for c in range(3):
        A = F64 * (-rho[:, c, None])
        A.flat[:: M + 1] += 1.0
        X = _inv(A, overwrite_a=True, check_finite=False)
        del A
        if not np.all(np.isfinite(X)):
            raise NumericalError("the indirect-light operator is not finite (singular transfer)")
        X *= rho[None, :, c]
        yield c, X
        del X


def operator(rho: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(3, M, M)`` float32 ``(I - diag(rho_c) F)^-1 diag(rho_c)``."""
    M = F.shape[0]
    out = np.empty((3, M, M), np.float32)
    for c, X in _inverses(rho, np.asarray(F, np.float64)):
        out[c] = X
    return out


def incident_operator(rho: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(3, M, M)`` float32 ``F (I - diag(rho_c) F)^-1 diag(rho_c)``: multi-bounce indirect
    irradiance of the patches per unit direct irradiance."""
    M = F.shape[0]
    out = np.empty((3, M, M), np.float32)
    F64 = np.asarray(F, np.float64)
    for c, X in _inverses(rho, F64):
        out[c] = F64 @ X
    return out


def decide(est: Estimate) -> bool:
    """The ``auto`` rule: on when the transport predicts indirect light that is a share of the
    photo's light that matters (>= :data:`AUTO_MIN_SHARE`) and the photo shows it: pixels of a
    part that get more bounce light relative to their direct light are brighter in the photo by
    that much (:func:`bounce_slope` >= :data:`AUTO_MIN_SLOPE`; in a world where nothing bounces
    the slope is 0 and the mode stays off)."""
    k = est.bounce_slope
    return bool(est.indirect_share >= AUTO_MIN_SHARE and np.isfinite(k) and k >= AUTO_MIN_SLOPE)
