"""The light a card pixel receives besides the direct sun, gathered from the photo
(:func:`indirect_light`), and the sun's share through the card's hidden points
(:func:`hidden_sun`). Rays are Embree closest hits (:class:`~relightjax.transport.RayCaster`, the
transport's host ray caster), not a kernel of their own."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import SceneError
from ..geometry import Geometry
from ..irradiance import Surface, sun_term
from ..raster import GBuffer
from ..sampling import cosine_directions
from ..transport import RayCaster
from ..xla import jit
from ._types import CardData, Indirect

__all__ = ["indirect_light", "hidden_sun", "linearised_hidden", "hidden_sun_at"]


def _gather(P, N, k, seed, caster, look):
    """Trace ``k`` cosine rays from each point (Embree closest hits, :class:`~relightjax.transport.RayCaster`);
    ``look(H, tri, D)`` gives (radiance, seen) per hit. Returns ``hit, tri, H, L, seen, D``, each
    ``(len(P), k, ...)``; a miss has ``tri = -1`` and ``H`` the ray's origin."""
    D = cosine_directions(N, k, seed)
    kk = D.shape[1]
    O = np.repeat(P[:, None], kk, 1)
    tri, loc = caster(O.reshape(-1, 3), D.reshape(-1, 3))
    tri = tri.reshape(len(P), kk).astype(np.int32)
    hit = tri >= 0
    H = np.where(hit[..., None], loc.reshape(len(P), kk, 3), O)
    L, seen = look(H.reshape(-1, 3), tri.reshape(-1), D.reshape(-1, 3))
    return hit, tri, H, L.reshape(len(P), kk, 3), seen.reshape(len(P), kk) & hit, D


def indirect_light(data: CardData, photo, gb: GBuffer, geom: Geometry, camera, card_mask=None, photo_ok=None,
                   mode: str = "scene", up=(0.0, 0.0, 1.0), rays: int = 256, seed: int = 0,
                   max_rays: int = 1 << 20) -> Indirect:
    """Gather the sky view and the bounce light of each card pixel from the photo (:class:`Indirect`).

    ``'scene'``: ``rays`` stratified cosine-weighted rays per pixel (fewer, down to 16, when the
    card has many pixels: at most ``max_rays`` rays in all) against the mesh (Embree closest hits,
    logarithmic in the triangles); a ray that escapes sees the sky;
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
        uv = camera.project_host(Hw)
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

    caster = RayCaster(geom)
    k = int(max(16, min(rays, max_rays // max(M, 1))))
    hit, tri, H, L, seen, D = _gather(P, Nn, k, seed, caster, look)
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
        k2 = int(max(4, min(max(rays // 4, 16), max_rays // len(Q))))
        h2, tri2, _, L2, seen2, _ = _gather(Qp, nq, k2, seed + 1, caster, look)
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


# the host-side callers' hidden-point sun terms (the light fit, its diagnostics, the direction
# uncertainty): one compiled program for all (eager, every call ran op by op)
linearised_hidden = jit(lambda ind, s0, geom: hidden_sun(ind, None, geom, linearise_at=s0))


def hidden_sun_at(ind: Indirect, s, geom: Geometry) -> np.ndarray:
    """:func:`hidden_sun` exactly at ``s``, ``(3, M)`` float64 on the host, through
    :data:`linearised_hidden`: linearised at ``s`` itself, the frozen visibility and cosine clamp
    are ``s``'s own, so ``s . G`` is the exact term (and no second program is compiled)."""
    s32 = jnp.asarray(s, jnp.float32)
    G = np.asarray(linearised_hidden(ind, s32, geom), np.float64)
    return np.einsum("x,cxp->cp", np.asarray(s32, np.float64), G)
