"""Light estimation from the calibration card (paper section 5), crude and fitted.

The card (``calibration.parts`` of the mesh and/or ``calibration.mask``) is a white object of
known albedo ``rho`` with several orientations. Each of its pixels obeys the paper's model

    L = gain * rho / pi * (I_a + E * max(0, n.s) * V(s))

in the sun direction ``s``, ambient ``I_a`` and sun irradiance ``E`` (RGB). A white card in a
real scene also receives light bounced off the ground and off its own faces, which that model
takes for sky (a vertical face sees only half the sky, but the ground and the card's base
instead). :func:`card_pixels` therefore gathers, by default, each card pixel's view of the sky
and the radiance the photo shows of everything else it sees (:func:`indirect_light`, rays
against the mesh), and the fit uses

    L = gain * rho / pi * (I_a * sky + bounce + E * (max(0, n.s) * V(s) + hidden(s)))

with no new unknown: ``I_a`` is then the sky's irradiance on an unoccluded surface (the
SCENE_FORMAT ``ambient``), ``bounce`` is observed, ``hidden`` the sun's share of the light from
card points the camera does not see (the back of the fin).

- :func:`crude_estimate` is the paper's manual procedure: the sun direction from the shadow of
  an object of known height (its base and shadow-tip pixels), or - when no points are given - the
  best direction on a grid of the hemisphere; ambient from card pixels in shade; sun from card
  pixels in sun against shade, with the cosine fall-off.
- :func:`fit_lighting` is a robust optimistix Levenberg-Marquardt fit of that model over the
  sun direction (a tangent-plane chart around the current estimate: no arccos, no pole), log
  ambient and log sun RGB (so both stay positive and the problem is scaled), and optionally a log
  gain. Hard visibility has zero gradient, so the fit uses a *soft* visibility
  (:func:`soft_occlusion`) whose width shrinks over the rounds; outlier pixels are down-weighted
  by iteratively reweighted least squares (Cauchy weights); several starts (the crude estimate
  and the best distinct grid directions) guard against wrong basins. It returns the lighting,
  its covariance from ``J^T W J``, residual statistics and the solver's result, and raises
  :class:`~relightjax.errors.NumericalError` for a failed solve or an unidentifiable sun
  (card entirely in shade) instead of returning it silently.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from .errors import NumericalError, SceneError
from .geometry import Geometry
from .irradiance import Surface, sun_term
from .lights import Lighting, safe_normalize
from .raster import GBuffer
from .sampling import cosine_directions  # noqa: F401 - re-exported (the card tracer uses it)
from .shadow import orthonormal_basis


class Indirect(eqx.Module):
    """Light reaching the card's pixels other than the direct sun, from :func:`indirect_light`.

    The irradiance of card pixel ``p`` is ``I_a * sky_p + bounce_p + E * (max(0, n.s) V + hidden_p(s))``
    (per channel, ``(3, M)`` arrays): ``sky`` the cosine-weighted fraction of the hemisphere that
    sees the sky (the uniform sky of irradiance ``I_a`` on an unoccluded surface: the
    SCENE_FORMAT ``ambient``), ``bounce`` the irradiance from the scene's radiance as the photo
    shows it. Scene points the rays hit that the camera does not see are predicted: other parts
    by the mean radiance the card's rays see of that part; the card's own hidden points (the back
    of a fin, the base behind it) by the card model itself, whose terms - the ambient and bounce
    parts folded into ``sky`` and ``bounce``, the sun part from the points ``hid_*`` (weight
    ``hid_w``, pixel ``hid_pix``) - depend on the lighting.

    ``mode``: ``'scene'`` (rays against the mesh), ``'ground'`` (view factors ``(1 +- n.u)/2``
    of the sky and of a ground of the mean observed radiance around the card, no self-bounce) or
    ``'sky'`` (the sky's occlusion by the mesh alone, no bounce: a photo of direct light only).
    """

    sky: Float[Array, "3 M"]
    bounce: Float[Array, "3 M"]
    hid_position: Float[Array, "3 Q"]
    hid_normal: Float[Array, "3 Q"]
    hid_tri: Array
    hid_pix: Array
    hid_w: Float[Array, "3 Q"]
    mode: str = eqx.field(static=True, default="scene")
    rays: int = eqx.field(static=True, default=0)

    @property
    def num_hidden(self) -> int:
        return int(self.hid_pix.shape[0])


class CardData(eqx.Module):
    """Card pixels: ``L (3, M)`` observed linear values, ``surf`` their surface samples,
    ``weight (M,)`` (0 for dropped pixels), ``albedo (3,)``, ``pixels (M, 2)`` int (row, col),
    ``footprint`` the median size of a card pixel on the card, internal units (0 if unknown),
    ``indirect`` the observed indirect light (:class:`Indirect`) or ``None`` (the paper's model)."""

    L: Float[Array, "3 M"]
    surf: Surface
    weight: Float[Array, " M"]
    albedo: Float[Array, "3"]
    pixels: Array
    footprint: float = eqx.field(static=True, default=0.0)
    indirect: Indirect | None = None

    @property
    def size(self) -> int:
        return int(self.L.shape[1])


class NotIdentifiable(NumericalError):
    """The data do not determine the sun (e.g. the card is entirely in shade)."""


def card_pixels(photo, gb: GBuffer, part_ids=(), mask=None, albedo=None, clip_level=None,
                photo_invalid=None, camera=None, geom: Geometry | None = None, indirect: str = "scene",
                up=(0.0, 0.0, 1.0), rays: int = 256, seed: int = 0, margin: int = 0,
                face_margin: int = 0) -> CardData:
    """Select the card's pixels: mesh parts ``part_ids`` and/or a ``mask (H, W)``; drop pixels that
    see no geometry, are clipped (``>= clip_level``), non-finite or flagged invalid. With the
    ``camera`` and ``geom`` the pixel footprint on the card is recorded (it sets the final
    soft-visibility width of the fit) and the indirect light the card receives is gathered from
    the photo (:func:`indirect_light`, ``indirect='scene'|'ground'|'sky'``, ``rays`` per pixel,
    ``seed``; ``'none'``: the paper's model, no bounce light; ``up``: the world's up vector, used
    by ``'ground'``). ``margin``: pixels within that many pixels of the card's outline are
    dropped (their photo value mixes the card and its background); ``face_margin``: the same at
    the creases between the card's faces. Both are off by default (docs/calibration.md): the
    fin's shadow starts at its foot, and on a card a few hundred pixels wide the crease pixels
    carry much of what the photo says about the sun."""
    valid = np.asarray(gb.valid)
    part = np.asarray(gb.part)
    sel = np.zeros_like(valid)
    if len(part_ids):
        sel |= np.isin(part, np.asarray(part_ids))
    if mask is not None:
        sel |= np.asarray(mask, bool)
    sel &= valid
    L = np.asarray(photo, np.float32)
    ok = np.all(np.isfinite(L), -1)
    if photo_invalid is not None:
        ok &= ~np.asarray(photo_invalid, bool)
    if clip_level is not None:
        ok &= ~np.any(L >= clip_level, -1)
    rows, cols = np.nonzero(sel)
    if len(rows) == 0:
        raise SceneError("no pixel of the calibration card is visible in the photo", key="calibration")
    pos = np.asarray(gb.position_internal)[rows, cols]
    nrm = np.asarray(gb.normal)[rows, cols]
    tri = np.asarray(gb.tri_id)[rows, cols]
    w = ok[rows, cols].astype(np.float32)
    if margin > 0 or face_margin > 0:
        nimg = np.asarray(gb.normal)
        Hh, Ww = sel.shape
        inner = sel.copy()
        for dr in range(-max(margin, face_margin), max(margin, face_margin) + 1):
            for dc in range(-max(margin, face_margin), max(margin, face_margin) + 1):
                if dr == 0 and dc == 0:
                    continue
                sh_sel = np.zeros_like(sel)
                sh_n = np.zeros_like(nimg)
                r0, r1 = max(dr, 0), Hh + min(dr, 0)
                c0, c1 = max(dc, 0), Ww + min(dc, 0)
                sh_sel[r0 - dr:r1 - dr, c0 - dc:c1 - dc] = sel[r0:r1, c0:c1]
                sh_n[r0 - dr:r1 - dr, c0 - dc:c1 - dc] = nimg[r0:r1, c0:c1]
                if max(abs(dr), abs(dc)) <= margin:
                    inner &= sh_sel
                if max(abs(dr), abs(dc)) <= face_margin:
                    inner &= ~sh_sel | (np.sum(sh_n * nimg, -1) > 0.999)
        w = w * inner[rows, cols]
    if w.sum() < 10:
        raise SceneError(f"only {int(w.sum())} usable calibration-card pixels (not clipped, finite); "
                         "at least 10 are needed", key="calibration")
    rho = np.full(3, 0.8, np.float32) if albedo is None else np.asarray(albedo, np.float32)
    Lc = np.where(ok[rows, cols][:, None], L[rows, cols], 0.0)
    footprint = 0.0
    if camera is not None and geom is not None:
        depth = np.asarray(gb.depth)[rows, cols]
        cosv = np.abs(np.sum(nrm * (geom.to_internal(camera.center) - pos), -1)) / np.maximum(
            np.linalg.norm(geom.to_internal(camera.center) - pos, axis=-1), 1e-12)
        footprint = float(np.median(depth / camera.K[0, 0] / np.maximum(cosv, 0.2)) / geom.scale)
    data = CardData(L=jnp.asarray(Lc.T), surf=Surface.from_points(pos, nrm, tri), weight=jnp.asarray(w),
                    albedo=jnp.asarray(rho), pixels=jnp.asarray(np.stack([rows, cols], 1)), footprint=footprint)
    if indirect not in ("none", "ground", "scene", "sky"):
        raise ValueError(f"indirect must be 'none', 'scene', 'ground' or 'sky', got {indirect!r}")
    if indirect != "none" and camera is not None and geom is not None:
        good = np.all(np.isfinite(L), -1) & valid
        if photo_invalid is not None:
            good &= ~np.asarray(photo_invalid, bool)
        if clip_level is not None:
            good &= ~np.any(L >= clip_level, -1)
        ind = indirect_light(data, L, gb, geom, camera, card_mask=sel, photo_ok=good, mode=indirect, up=up,
                             rays=rays, seed=seed)
        data = dataclasses.replace(data, indirect=ind)
    return data


# ---------------------------------------------------------------------------------------------
# indirect light gathered from the photo


def closest_hit(origins: Float[Array, "N 3"], directions: Float[Array, "N 3"], geom: Geometry):
    """Nearest triangle along each ray ``origin + t direction``, ``t > 0`` (internal frame):
    ``(t (N,), tri (N,))``, ``tri = -1`` and ``t = inf`` for a miss. Moller-Trumbore, a scan over
    the triangles: linear in rays times triangles, meant for the card's gather (about a million
    rays against a scene of up to some thousands of triangles; :func:`indirect_light` spends fewer
    rays on larger meshes), not for images."""
    O, D = origins, directions

    def body(c, x):
        tmin, idx = c
        v0, v1, v2, i = x
        e1, e2 = v1 - v0, v2 - v0
        p = jnp.cross(D, e2)
        det = p @ e1
        ok = jnp.abs(det) > 1e-12
        inv = 1.0 / jnp.where(ok, det, 1.0)
        tv = O - v0
        u = jnp.sum(tv * p, -1) * inv
        q = jnp.cross(tv, e1)
        v = jnp.sum(D * q, -1) * inv
        t = (q @ e2) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < tmin)
        return (jnp.where(hit, t, tmin), jnp.where(hit, i, idx)), None

    n = O.shape[0]
    init = (jnp.full((n,), jnp.inf, O.dtype), jnp.full((n,), -1, jnp.int32))
    (t, idx), _ = jax.lax.scan(body, init, (geom.v0, geom.v1, geom.v2, jnp.arange(geom.num_triangles, dtype=jnp.int32)))
    return t, idx


_closest_hit = jax.jit(closest_hit)


def _trace(O, D, geom, chunk=1 << 16):
    t, tri = [], []
    for i in range(0, len(O), chunk):
        a, b = _closest_hit(jnp.asarray(O[i:i + chunk], jnp.float32), jnp.asarray(D[i:i + chunk], jnp.float32), geom)
        t.append(np.asarray(a))
        tri.append(np.asarray(b))
    return np.concatenate(t), np.concatenate(tri)


def _gather(P, N, k, seed, geom, look):
    """Trace ``k`` cosine rays from each point; ``look(H, tri, D)`` gives (radiance, seen) per hit."""
    D = cosine_directions(N, k, seed)
    kk = D.shape[1]
    O = np.repeat(P[:, None], kk, 1)
    t, tri = _trace(O.reshape(-1, 3), D.reshape(-1, 3), geom)
    t, tri = t.reshape(len(P), kk), tri.reshape(len(P), kk)
    hit = tri >= 0
    H = O + np.where(hit, t, 0.0)[..., None] * D
    L, seen = look(H.reshape(-1, 3), tri.reshape(-1), D.reshape(-1, 3))
    return hit, tri, H, L.reshape(len(P), kk, 3), seen.reshape(len(P), kk) & hit, D


def indirect_light(data: CardData, photo, gb: GBuffer, geom: Geometry, camera, card_mask=None, photo_ok=None,
                   mode: str = "scene", up=(0.0, 0.0, 1.0), rays: int = 256, seed: int = 0,
                   max_rays: int = 1 << 20, max_tests: int = 1 << 31) -> Indirect:
    """Gather the sky view and the bounce light of each card pixel from the photo (:class:`Indirect`).

    ``'scene'``: ``rays`` stratified cosine-weighted rays per pixel (fewer, down to 16, when the
    card has many pixels or the mesh many triangles: at most ``max_rays`` rays and ``max_tests``
    ray-triangle tests in all) against the mesh; a ray that escapes sees the sky;
    one that hits a point the camera sees there (same triangle and side, in the frame, a usable
    pixel) takes that pixel's radiance, so the card's own faces light each other with their
    observed radiance; other hits are predicted (see :class:`Indirect`), the card's own hidden
    points through a second, shorter gather of their own sky view and bounce.
    ``'ground'``: the sky view factor ``(1 + n.u)/2`` and a ground of radiance ``L_g`` below the
    horizon, ``pi L_g (1 - n.u)/2``; ``L_g`` is the mean photo radiance of the non-card pixels near
    the ground around the card, weighted by their form factor to the card's centre.
    """
    photo = np.asarray(photo, np.float32)
    Hh, Ww = gb.shape
    valid = np.asarray(gb.valid)
    card_mask = np.zeros((Hh, Ww), bool) if card_mask is None else np.asarray(card_mask, bool)
    ok = valid & np.all(np.isfinite(photo), -1) if photo_ok is None else np.asarray(photo_ok, bool)
    rho = np.asarray(data.albedo, np.float64)
    P = np.asarray(data.surf.position, np.float64).T
    Nn = np.asarray(data.surf.normal, np.float64).T
    M = len(P)
    upv = np.asarray(up, np.float64) / np.linalg.norm(up)
    empty = {"hid_position": jnp.zeros((3, 0)), "hid_normal": jnp.zeros((3, 0)), "hid_tri": jnp.zeros((0,), jnp.int32),
             "hid_pix": jnp.zeros((0,), jnp.int32), "hid_w": jnp.zeros((3, 0))}
    if mode == "ground":
        # the ground around the card: non-card pixels within 4 card radii of its centre and
        # within 0.1 radii of the plane of its lowest point; weights: the form factor from the
        # card's centre (h^2 / (pi r^4) dA), dA the pixel's area on the ground
        w_card = np.asarray(data.weight) > 0
        Pw = geom.to_world(P[w_card])
        c = Pw.mean(0)
        R = float(np.max(np.linalg.norm(Pw - c, axis=1)))
        base = float(np.min(Pw @ upv))
        h = max(float(c @ upv) - base, 0.05 * R)
        X = np.asarray(gb.position, np.float64)
        rel = X - c
        ht = X @ upv - base
        horiz = np.linalg.norm(rel - np.outer(rel.reshape(-1, 3) @ upv, upv).reshape(rel.shape), axis=-1)
        sel = ok & ~card_mask & (np.abs(ht) < 0.1 * R) & (horiz < 4 * R)
        if sel.sum() < 10:
            raise SceneError("the 'ground' indirect light needs ground pixels around the card (none seen "
                             "within 4 card radii); use indirect='scene' or 'none'", key="calibration")
        depth = np.asarray(gb.depth, np.float64)
        nrm = np.asarray(gb.normal, np.float64)
        view = camera.center - X
        cosv = np.abs(np.sum(nrm * view, -1)) / np.maximum(np.linalg.norm(view, axis=-1), 1e-12)
        dA = (depth / camera.K[0, 0]) ** 2 / np.maximum(cosv, 0.1)
        r2 = horiz ** 2 + h ** 2
        wgt = np.where(sel, h * h / (np.pi * r2 * r2) * dA, 0.0)
        Lg = np.sum(wgt[..., None] * photo, (0, 1)) / np.sum(wgt)
        nu = Nn @ upv
        sky = np.broadcast_to(((1 + nu) / 2)[None], (3, M))
        bounce = np.pi * Lg[:, None] * ((1 - nu) / 2)[None]
        return Indirect(sky=jnp.asarray(sky, jnp.float32), bounce=jnp.asarray(bounce, jnp.float32), mode="ground",
                        rays=0, **empty)
    if mode not in ("scene", "sky"):
        raise ValueError(f"mode must be 'scene', 'sky' or 'ground', got {mode!r}")

    tri_n = np.asarray(geom.normal, np.float64)
    tri_part = np.asarray(geom.part)
    gtri = np.asarray(gb.tri_id)
    gdepth = np.asarray(gb.depth, np.float64)
    camc = geom.to_internal(camera.center).astype(np.float64)
    card_tris = np.zeros(geom.num_triangles, bool)
    card_tris[np.unique(np.asarray(data.surf.tri)[np.asarray(data.surf.tri) >= 0])] = True
    card_tris[np.unique(gtri[card_mask & valid])] = True

    def look(H, tri, D):
        """Photo radiance at hit points the camera sees (same triangle, same side, a usable pixel)."""
        hit = tri >= 0
        Hw = geom.to_world(H)
        uv = np.asarray(camera.project(jnp.asarray(Hw)))
        zc = (Hw @ camera.R.T + camera.t)[:, 2]
        ui, vi = np.round(uv[:, 0]), np.round(uv[:, 1])
        fin = np.isfinite(ui) & np.isfinite(vi)
        ui = np.where(fin, ui, -1).astype(np.int64)
        vi = np.where(fin, vi, -1).astype(np.int64)
        inimg = (ui >= 0) & (ui < Ww) & (vi >= 0) & (vi < Hh) & (zc > 0)
        uc, vc = np.clip(ui, 0, Ww - 1), np.clip(vi, 0, Hh - 1)
        tn = tri_n[np.maximum(tri, 0)]
        side = np.sign(np.sum(tn * -D, -1)) == np.sign(np.sum(tn * (camc - H), -1))
        seen = hit & inimg & (gtri[vc, uc] == tri) & side & ok[vc, uc] & (np.abs(gdepth[vc, uc] - zc) < 0.01 * zc)
        return np.where(seen[:, None], photo[vc, uc], 0.0), seen

    T = max(geom.num_triangles, 1)
    k = int(max(16, min(rays, max_rays // max(M, 1), max_tests // (max(M, 1) * T))))
    hit, tri, H, L, seen, D = _gather(P, Nn, k, seed, geom, look)
    kk = hit.shape[1]
    part = np.where(hit, tri_part[np.maximum(tri, 0)], -1)
    # the radiance of parts where the camera does not see the hit: the mean of what the card's
    # rays see of that part (else of the part's usable pixels, else of everything seen)
    all_seen = L[seen].mean(0) if seen.any() else np.zeros(3)
    pmean = {}
    gpart = np.asarray(gb.part)
    for p in np.unique(tri_part):
        m = (part == p) & seen
        if m.any():
            pmean[p] = L[m].mean(0)
        elif np.any(ok & (gpart == p)):
            pmean[p] = photo[ok & (gpart == p)].mean(0)
        else:
            pmean[p] = all_seen

    def fill(L, hit, seen, tri, part, predict_card):
        hidden = hit & ~seen
        if predict_card:
            hidden = hidden & ~card_tris[np.maximum(tri, 0)]
        out = L.copy()
        for p, v in pmean.items():
            out[hidden & (part == p)] = v
        return out

    sky = 1.0 - hit.mean(1)
    if mode == "sky":  # the sky's occlusion alone (a photo of direct light only: no bounce)
        return Indirect(sky=jnp.asarray(np.broadcast_to(sky[None], (3, M)), jnp.float32),
                        bounce=jnp.zeros((3, M), jnp.float32), mode="sky", rays=kk, **empty)
    Lf = fill(L, hit, seen, tri, part, True)
    bounce = np.pi * Lf.mean(1)  # (M, 3)
    hid = hit & ~seen & card_tris[np.maximum(tri, 0)]
    pix, ray = np.nonzero(hid)
    Q = H[pix, ray]
    tq = tri[pix, ray]
    nq = tri_n[tq] * -np.sign(np.sum(tri_n[tq] * D[pix, ray], -1))[:, None]  # facing the ray's origin
    sky_t = np.broadcast_to(sky[None], (3, M)).copy()
    bounce_t = bounce.T.copy()
    if len(Q):
        qsurf = Surface.from_points(Q, nq, tq)
        Qp = np.asarray(qsurf.position, np.float64).T
        k2 = int(max(4, min(max(rays // 4, 16), max_rays // len(Q), max_tests // (len(Q) * T))))
        h2, tri2, _, L2, seen2, _ = _gather(Qp, nq, k2, seed + 1, geom, look)
        part2 = np.where(h2, tri_part[np.maximum(tri2, 0)], -1)
        L2 = fill(L2, h2, seen2, tri2, part2, False)
        qsky = 1.0 - h2.mean(1)
        qb = np.pi * L2.mean(1)  # (Q, 3)
        # a hidden card point's radiance rho/pi (I_a qsky + qb + E sun_q): its share pi/k of the
        # pixel's irradiance is rho/k (...)
        np.add.at(sky_t.T, pix, (rho[None] * qsky[:, None]) / kk)
        np.add.at(bounce_t.T, pix, rho[None] * qb / kk)
        hid_w = np.broadcast_to((rho / kk)[:, None], (3, len(Q)))
        extra = {"hid_position": qsurf.position, "hid_normal": qsurf.normal, "hid_tri": jnp.asarray(tq, jnp.int32),
                 "hid_pix": jnp.asarray(pix, jnp.int32), "hid_w": jnp.asarray(hid_w, jnp.float32)}
    else:
        extra = empty
    return Indirect(sky=jnp.asarray(sky_t, jnp.float32), bounce=jnp.asarray(bounce_t, jnp.float32), mode="scene",
                    rays=kk, **extra)


def hidden_sun(ind: Indirect, s, geom: Geometry, linearise_at=None):
    """The sun's share of the light from the card's hidden points, ``(3, M)`` per unit sun
    irradiance: ``sum_q w_q max(0, n_q.s) V_q(s)`` per pixel. Exact at ``s`` (hard visibility:
    its gradient is the cosine's), or with ``linearise_at=s0`` the visibility and the cosine's
    clamp frozen at ``s0`` - linear in ``s``: a map ``G (3 rgb, 3 xyz, M)`` with
    ``term[c, p] = s . G[c, :, p]`` (the form :func:`card_model` takes as ``hidden_map``)."""
    M = ind.sky.shape[1]
    if ind.num_hidden == 0:
        return jnp.zeros((3, 3, M)) if linearise_at is not None else jnp.zeros((3, M))
    surf = Surface(position=ind.hid_position, normal=ind.hid_normal, tri=ind.hid_tri,
                   valid=jnp.ones(ind.hid_tri.shape, bool))
    if linearise_at is None:
        q = sun_term(surf, s, geom)
        return jax.ops.segment_sum((ind.hid_w * q[None]).T, ind.hid_pix, num_segments=M).T
    s0 = linearise_at
    lit = jax.lax.stop_gradient(sun_term(surf, s0, geom) > 0)
    g = jnp.where(lit[None], ind.hid_normal, 0.0)  # (3 xyz, Q)
    # (rgb, xyz, M): G[c, :, p] = sum_q w_cq g_q
    G = jax.vmap(lambda wc: jax.ops.segment_sum((wc[None] * g).T, ind.hid_pix, num_segments=M).T)(ind.hid_w)
    return G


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


def _linear_light_fit(term, data: CardData):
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


def hemisphere_grid(n: int, up) -> np.ndarray:
    """About ``n`` directions evenly spread over the hemisphere around ``up`` (Fibonacci)."""
    k = np.arange(2 * n) + 0.5
    z = 1 - 2 * k / (2 * n)
    r = np.sqrt(np.maximum(0, 1 - z * z))
    phi = k * math.pi * (3 - math.sqrt(5))
    P = np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)
    up = np.asarray(up, float) / np.linalg.norm(up)
    return P[P @ up > 0.02].astype(np.float32)


_sun_terms_batch = jax.jit(jax.vmap(lambda s, surf, geom: sun_term(surf, s, geom), in_axes=(0, None, None)))


def _terms_and_costs(dirs, data: CardData, geom: Geometry):
    B = 128
    pad = (-len(dirs)) % B
    D = np.concatenate([dirs, np.repeat(dirs[:1], pad, 0)]).astype(np.float32)
    terms = np.concatenate([np.asarray(_sun_terms_batch(jnp.asarray(D[i:i + B]), data.surf, geom))
                            for i in range(0, len(D), B)])[: len(dirs)]
    return terms, np.array([_linear_light_fit(t, data)[2] for t in terms])


def _refine_direction(s, data: CardData, geom: Geometry, radius_deg=4.0, n=256):
    """The best direction (hard visibility, linear light fit) within ``radius_deg`` of ``s``."""
    s = np.asarray(s, np.float64) / np.linalg.norm(s)
    t1 = np.cross(s, [1.0, 0, 0] if abs(s[0]) < 0.9 else [0, 1.0, 0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(s, t1)
    k = np.arange(n) + 0.5
    r = np.radians(radius_deg) * np.sqrt(k / n)
    phi = k * math.pi * (3 - math.sqrt(5))
    D = s + np.tan(r)[:, None] * (np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2)
    D = np.concatenate([s[None], D / np.linalg.norm(D, axis=1, keepdims=True)])
    _, costs = _terms_and_costs(D, data, geom)
    return D[int(np.argmin(costs))].astype(np.float32)


def _grid_search(data: CardData, geom: Geometry, up, n=1500, keep=4):
    dirs = hemisphere_grid(n, up)
    terms, costs = _terms_and_costs(dirs, data, geom)
    order = np.argsort(costs)
    picked = []
    for i in order:  # the best few directions at least 15 degrees apart
        if len(picked) >= keep:  # keep = 0: no grid starts (was: every direction kept)
            break
        if all(np.dot(dirs[i], dirs[j]) < math.cos(math.radians(15)) for j in picked):
            picked.append(i)
    return dirs[picked], terms[picked]


@dataclasses.dataclass
class CrudeResult:
    lighting: Lighting
    sun_direction: np.ndarray
    method: str  # 'shadow' (object of known height) or 'grid'
    n_sun: int
    n_shade: int


def crude_estimate(data: CardData, geom: Geometry, gb: GBuffer | None = None, shadow_base=None, shadow_tip=None,
                   object_height=None, up=(0.0, 0.0, 1.0), angular_diameter_deg=0.53) -> CrudeResult:
    """The paper's section-5 procedure.

    Sun direction: with ``shadow_base``/``shadow_tip`` pixels ``(u, v)`` (an object of height
    ``object_height`` world units standing on a surface, and the tip of its shadow) and the
    G-buffer, ``s = normalize(base + h * n_base - tip)``, with ``n_base`` the surface normal at the
    base; otherwise the best of ~1500 hemisphere directions around ``up`` (a crude automatic
    stand-in for the paper's measurement). Then, with card pixels classified in sun/shade by the
    shadow rays of that direction: ``I_a = median(pi L / rho)`` in shade and
    ``E = median((pi L / rho - I_a) / cos)`` in sun. The data's indirect light is not used (the
    paper's procedure has none: its ambient absorbs the bounce light).
    """
    data = dataclasses.replace(data, indirect=None)  # the paper's model: no bounce light
    if shadow_base is not None and shadow_tip is not None and object_height is not None:
        if gb is None:
            raise ValueError("the shadow construction needs the G-buffer")
        (ub, vb), (ut, vt) = (np.round(np.asarray(p, float)).astype(int) for p in (shadow_base, shadow_tip))
        H, W = gb.shape
        for name, (u, v) in (("shadow_base", (ub, vb)), ("shadow_tip", (ut, vt))):
            if not (0 <= u < W and 0 <= v < H) or not bool(gb.valid[v, u]):
                raise SceneError(f"pixel ({u}, {v}) does not see the scene's geometry", key=name)
        pb = geom.to_world(np.asarray(gb.position_internal[vb, ub]))
        pt = geom.to_world(np.asarray(gb.position_internal[vt, ut]))
        nb = np.asarray(gb.normal[vb, ub], float)
        top = pb + float(object_height) * nb
        s = top - pt
        s = s / np.linalg.norm(s)
        method = "shadow"
    else:
        dirs, _ = _grid_search(data, geom, up, keep=1)
        s = _refine_direction(dirs[0], data, geom, radius_deg=3.0).astype(float)
        method = "grid"
    s32 = jnp.asarray(s, jnp.float32)
    term = np.asarray(sun_term(data.surf, s32, geom))
    w = np.asarray(data.weight) > 0
    y = np.asarray(data.L).T * np.pi / np.asarray(data.albedo)[None]
    shade = w & (term <= 0)
    sun = w & (term > 0.2)
    if sun.sum() == 0:
        raise NotIdentifiable("no calibration-card pixel is in direct sun: the sun is not identifiable")
    if shade.sum() >= 10:
        amb = np.median(y[shade], 0)
        E = np.median((y[sun] - amb) / term[sun][:, None], 0)
    else:
        # every card face is lit: the paper's shade measurement is missing, so ambient is the
        # intercept of the cosine fall-off over the lit faces (needs faces of different slopes)
        amb, E, _ = _linear_light_fit(term, data)
    amb, E = np.maximum(amb, 0.0), np.maximum(E, 0.0)
    lt = Lighting.create(ambient=np.maximum(amb, 0.0), suns=[(s, E, angular_diameter_deg)])
    return CrudeResult(lighting=lt, sun_direction=s, method=method, n_sun=int(sun.sum()), n_shade=int(shade.sum()))


@dataclasses.dataclass
class LightFit:
    """Result of :func:`fit_lighting`.

    ``lighting`` the fitted lighting (one sun + ambient); ``sun_std_deg`` the 1-sigma angular
    uncertainty of the sun direction (largest axis); ``ambient_std``/``sun_std`` RGB 1-sigma;
    ``covariance (p, p)`` of the parameters ``(t1, t2, log I_a (3), log E (3))`` from
    ``sigma^2 (J^T W J)^-1``; residual statistics in the photo's units; ``result`` the solver's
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
    # ``(3 M, 8)`` at the solution (photo units; channel-major rows, parameters in ravel order
    # ``log I_a (3), log E (3), t (2)`` with ``t`` in the tangent basis ``orthonormal_basis(s)``)
    residuals: np.ndarray | None = None
    jacobian: np.ndarray | None = None
    weight: np.ndarray | None = None


def _chart(s0):
    e1, e2 = orthonormal_basis(s0)
    return lambda t: safe_normalize(s0 + t[0] * e1 + t[1] * e2)


def _residuals(y, args):
    s0, width, w, data, geom, scale, hmap = args
    s = _chart(s0)(y["t"])
    pred = card_model(s, jnp.exp(y["la"]), jnp.exp(y["ls"]), 1.0, data, geom, width, hmap)
    return (jnp.sqrt(w)[None, :] * (pred - data.L) / scale).reshape(-1)


@eqx.filter_jit
def _solve(y0, s0, width, w, data, geom, scale, hmap, rtol, max_steps):
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=rtol * 1e-2)
    args = (s0, width, w, data, geom, scale, hmap)
    sol = optx.least_squares(_residuals, solver, y0, args=args, max_steps=max_steps, throw=False)
    r = _residuals(sol.value, args)
    return sol.value, sol.result, sol.stats["num_steps"], r


_CULL_DEG = 20.0


def _angle(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def _occluders(data: CardData, geom: Geometry, s0, width: float, cone_deg: float = _CULL_DEG):
    """The card data and the triangles that can shadow the card for a sun within ``cone_deg`` of
    ``s0`` (a solve's reach; it is redone on every triangle if it goes further): a triangle is
    dropped when no card point lies behind its plane as seen from the sun (and the sun is not
    within the cone of that plane), or when its bounding circle in light space is farther from
    the card's than the cone's sweep over their distance plus a soft-visibility margin. The soft
    occlusion is a product over triangles, so a dropped triangle changes nothing as long as it
    could not shadow the card. Returns ``(data, geom)`` with the pixels' own-triangle indices
    remapped."""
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
    idx = np.nonzero(keep)[0]
    if len(idx) == geom.num_triangles:
        return data, geom
    remap = np.full(geom.num_triangles + 1, -1, np.int32)
    remap[idx] = np.arange(len(idx), dtype=np.int32)
    tri = np.asarray(data.surf.tri)
    sub = dataclasses.replace(geom, v0=geom.v0[idx], v1=geom.v1[idx], v2=geom.v2[idx], normal=geom.normal[idx],
                              plane=geom.plane[idx], part=geom.part[idx])
    surf = dataclasses.replace(data.surf, tri=jnp.asarray(remap[tri], jnp.int32))
    return dataclasses.replace(data, surf=surf), sub


def _hidden_map(data: CardData, s0, geom: Geometry):
    """The hidden card points' sun term linearised at ``s0`` (None without indirect light)."""
    ind = data.indirect
    if ind is None or ind.num_hidden == 0:
        return None
    return hidden_sun(ind, None, geom, linearise_at=jnp.asarray(s0, jnp.float32))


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
    the best distinct hemisphere-grid directions. Raises :class:`NotIdentifiable` when no card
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
    grid_dirs, grid_terms = _grid_search(data, geom, up, keep=max(int(n_starts), 0))
    starts += [d for d in grid_dirs]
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
            d_sub, g_sub = _occluders(data, geom, s0, widths[0])
            y1, result, n, r = _solve(y, s0, jnp.float32(width), w, d_sub, g_sub, scale, hmap, rtol, max_steps)
            if _angle(_chart(s0)(y1["t"]), s0) > _CULL_DEG:  # moved beyond the culling cone: redo on all triangles
                y1, result, n2, r = _solve(y, s0, jnp.float32(width), w, data, geom, scale, hmap, rtol, max_steps)
                n = n + n2
            y = y1
            steps += int(n)
            # recentre the chart on the new direction so t stays small (no drift, no pole)
            s0 = _chart(s0)(y["t"])
            y = {**y, "t": jnp.zeros(2, jnp.float32)}
        return dict(y=y, s0=s0, w=w, r=r, cost=_select_cost(y, s0), result=result, steps=steps,
                    ok=bool(result == optx.RESULTS.successful))

    def _select_cost(y, s0):
        # starts are compared on one footing: the unweighted mean per-pixel error of the hard
        # model (IRLS weights differ between starts, so their weighted costs do not compare)
        pred = card_model(_chart(s0)(y["t"]), jnp.exp(y["la"]), jnp.exp(y["ls"]), 1.0, data, geom)
        e = np.sqrt(np.sum((np.asarray(pred) - Lnp) ** 2, 0))[w_data > 0]
        return float(np.mean(e))

    # every start through the whole width schedule (one reweighting per width), the best final
    # cost wins and gets the remaining reweighting rounds at the final width
    cands = []
    for s_start in starts:
        s0 = jnp.asarray(_refine_direction(s_start, data, geom))
        amb, sun, _ = _linear_light_fit(np.asarray(sun_term(data.surf, s0, geom)), data)
        y = {"t": jnp.zeros(2, jnp.float32), "la": jnp.log(jnp.asarray(amb, jnp.float32)),
             "ls": jnp.log(jnp.asarray(sun, jnp.float32))}
        cands.append(run(s0, y, jnp.asarray(w_data), widths, 1))
    first = min(cands, key=lambda c: (not c["ok"], c["cost"]))
    best = run(first["s0"], first["y"], first["w"], widths[-1:], irls_rounds + 1)
    best["steps"] += sum(c["steps"] for c in cands)
    if not best["ok"]:
        raise NumericalError(f"the light fit did not converge from any of {len(starts)} starts "
                             f"(solver result: {best['result']})")
    y, s0, w = best["y"], best["s0"], best["w"]
    s = np.asarray(_chart(s0)(y["t"]))
    hard = np.asarray(sun_term(data.surf, jnp.asarray(s), geom))
    n_lit = int(np.sum((hard > 0.05) & (w_data > 0)))
    if n_lit < max(10, int(0.01 * M)):
        raise NotIdentifiable(f"only {n_lit} calibration-card pixels are in direct sun under the best fit: "
                              "the sun direction and strength are not identifiable from this photo")
    # uncertainty at the final width, with the final robust weights
    d_sub, g_sub = _occluders(data, geom, s0, widths[0])
    args = (s0, jnp.float32(widths[-1]), w, d_sub, g_sub, scale, _hidden_map(data, s0, geom))
    flat, unravel = jax.flatten_util.ravel_pytree(y)
    J = np.asarray(jax.jacfwd(lambda v: _residuals(unravel(v), args))(flat), np.float64) * float(scale)
    r = np.asarray(best["r"], np.float64) * float(scale)
    dof = max(len(r) - len(flat), 1)
    sigma2 = float(np.sum(r ** 2) / dof)
    JTJ = J.T @ J
    cov = sigma2 * np.linalg.pinv(JTJ)
    # ravel order of the dict: la (3), ls (3), t (2)
    cov_t = cov[6:8, 6:8]
    sun_std_deg = float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(cov_t).max(), 0.0))))
    amb = np.exp(np.asarray(y["la"], np.float64))
    E = np.exp(np.asarray(y["ls"], np.float64))
    rp = np.asarray(best["r"]).reshape(3, M) * float(scale) / np.sqrt(np.maximum(np.asarray(w), 1e-12))
    resid = np.sqrt(np.sum(rp ** 2, 0))[w_data > 0]
    inl = float(np.mean((np.asarray(w)[w_data > 0] / w_data[w_data > 0]) > 0.5))
    lt = Lighting.create(ambient=amb, suns=[(s, E, angular_diameter_deg)])
    return LightFit(lighting=lt, sun_direction=s, sun_std_deg=sun_std_deg,
                    ambient_std=amb * np.sqrt(np.maximum(np.diag(cov)[0:3], 0)),
                    sun_std=E * np.sqrt(np.maximum(np.diag(cov)[3:6], 0)), covariance=cov,
                    residual_rms=float(np.sqrt(np.mean(resid ** 2))), residual_median_abs=float(np.median(resid)),
                    inlier_fraction=inl, n_pixels=int(np.sum(w_data > 0)), n_sunlit=n_lit,
                    result="successful", steps=best["steps"], starts=len(starts), cost=best["cost"],
                    indirect="none" if data.indirect is None else data.indirect.mode,
                    residuals=r, jacobian=J, weight=np.asarray(w))
