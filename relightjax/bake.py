"""The offline bake of the original irradiance ``I_o`` (paper section 4.1), once per photo.

Accuracy is what matters here, not speed: soft sun shadows by seeded, stratified Monte Carlo
over the sun's disc (``angular_diameter_deg``), optional sky occlusion, point lights with
shadows. Besides ``I_o`` the bake keeps every light's *unit* term and the sky map, so the
:class:`~relightjax.relight.Relighter` can reuse whatever a new lighting does not change (and
relighting with the original lighting returns the photo exactly).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .geometry import Geometry
from .irradiance import (Surface, bucket_size, combine, pad_host, point_term, soft_sun_term, sky_visibility,
                         sphere_directions, sun_cone_samples)
from .lamp import lamp_samples, lamp_term
from .lights import Lighting, point_internal, point_radii
from .raster import GBuffer
from .xla import jit

if TYPE_CHECKING:
    from .transport import Indirect


@dataclasses.dataclass(frozen=True)
class BakeOptions:
    """``sun_samples``: directions per sun with angular size (1 = hard shadows);
    ``sky_samples``: sky directions for sky occlusion (0 = the paper's constant ambient);
    ``seed``: the Monte Carlo seed; ``shadows``: False gives unshadowed irradiance;
    ``footprint``: pixels on an original light's shadow edge get their unit term averaged over
    ``footprint x footprint`` sub-pixels, as the photo's pixel integrates it (1: pixel centres;
    applies when :func:`bake` is given the camera)."""

    sun_samples: int = 64
    sky_samples: int = 0
    seed: int = 0
    shadows: bool = True
    footprint: int = 2


class Bake(eqx.Module):
    """Result of :func:`bake` for an ``H x W`` G-buffer with S suns and P point lights.

    ``irradiance (H, W, 3)`` the original irradiance ``I_o``; ``sky (H, W)`` sky visibility
    (ones for constant ambient); ``sun_terms (S, H, W)``, ``point_terms (P, H, W)`` unit terms;
    ``lighting`` the original lighting; ``sun_samples``/``sky_samples`` as baked;
    ``indirect``: the :class:`~relightjax.transport.Indirect` light when interreflection is on
    (then ``irradiance`` is direct + indirect and ``sky`` the gather rays' escaped share).
    """

    irradiance: Float[Array, "H W 3"]
    sky: Float[Array, "H W"]
    sun_terms: Float[Array, "S H W"]
    point_terms: Float[Array, "P H W"]
    lighting: Lighting
    sun_samples: int = eqx.field(static=True, default=1)
    sky_samples: int = eqx.field(static=True, default=0)
    indirect: "Indirect | None" = None


def surface_from_gbuffer(gb: GBuffer, geom: Geometry | None = None, index: bool | None = None) -> Surface:
    """Flatten a G-buffer into shadow-ray-ready :class:`Surface` samples (N = H * W).

    With ``geom``, a :class:`~relightjax.accel.ShadowIndex` is attached for large meshes
    (``index=None``: at least :data:`~relightjax.accel.MIN_TRIANGLES` triangles; True/False:
    always/never), so shadow rays cost ~pixels x nearby triangles instead of pixels x triangles.
    """
    s = Surface.from_points(gb.position_internal.reshape(-1, 3), gb.normal.reshape(-1, 3),
                            gb.tri_id.reshape(-1), gb.valid.reshape(-1), geom=geom)
    return s if geom is None else s.with_index(geom, gb.shape, force=index)


def to_internal_points(geom: Geometry, p: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """World points (float32, pure JAX) in the internal frame: the float64 centre is subtracted
    as a float32 pair (its rounding does not add to the points')."""
    c64 = np.asarray(geom.centre, np.float64)
    c_hi = c64.astype(np.float32)
    c_lo = (c64 - c_hi.astype(np.float64)).astype(np.float32)
    return ((p - jnp.asarray(c_hi, p.dtype)) - jnp.asarray(c_lo, p.dtype)) / jnp.asarray(geom.scale, p.dtype)


def point_light_internal(geom: Geometry, lighting: Lighting, j: int) -> Float[Array, "3"]:
    """Point light ``j`` of ``lighting`` in the internal frame, with the float64 precision its
    :class:`~relightjax.lights.Lighting` keeps (``point_position_lo``)."""
    return point_internal(lighting, j, geom.centre, geom.scale)


_soft = jit(soft_sun_term)
_point = jit(point_term, static_argnames=("shadows",))
_sky = jit(sky_visibility)
_combine = jit(combine)


def bake_surface(surf: Surface, geom: Geometry, lighting: Lighting, options: BakeOptions = BakeOptions(),
                 sky=None):
    """Unit terms and ``I_o`` at arbitrary surface samples: ``(I_o (N,3), sky (N,), suns (S,N), points (P,N))``.
    ``sky (N,)``: a sky visibility to use instead of the options' (indirect light supplies the
    escaped share of its gather rays).

    Without a shadow index the samples are padded (invalid, on the host) to
    :func:`~relightjax.irradiance.bucket_size` and the results cut back to ``N``: every term is
    per sample, so the padding changes no value, and counts of one bucket share the compiled
    programs."""
    N = surf.size
    k = bucket_size(N) - N if surf.index is None else 0
    if k == 0:
        return _bake_surface_at(surf, geom, lighting, options, sky)
    if sky is not None:
        sky = jax.device_put(pad_host(np.asarray(sky, np.float32).reshape(N), k, 0.0))
    out = _bake_surface_at(surf.padded(k), geom, lighting, options, sky)
    cut = lambda a, axis: jax.device_put(np.ascontiguousarray(np.asarray(a)[(slice(None),) * axis + (slice(0, N),)]))
    return cut(out[0], 0), cut(out[1], 0), cut(out[2], 1), cut(out[3], 1)


def _bake_surface_at(surf: Surface, geom: Geometry, lighting: Lighting, options: BakeOptions, sky):
    N = surf.size
    if sky is not None:
        sky = jnp.where(surf.valid, jnp.asarray(sky, jnp.float32), 0.0)
    elif options.sky_samples > 0 and options.shadows:
        dirs = jnp.asarray(sphere_directions(options.sky_samples, options.seed))
        sky = _sky(surf, dirs, geom)
    else:
        sky = jnp.where(surf.valid, 1.0, 0.0).astype(jnp.float32)
    suns = []
    for i in range(lighting.num_suns):
        d = np.asarray(lighting.sun_direction[i])
        a = float(lighting.sun_angular_diameter_deg[i])
        if options.shadows:
            dirs = jnp.asarray(sun_cone_samples(d, a, options.sun_samples, options.seed + 1000 + i))
            suns.append(_soft(surf, dirs, geom))
        else:
            cos = jnp.maximum(jnp.asarray(d, jnp.float32) @ surf.normal, 0.0)
            suns.append(jnp.where(surf.valid, cos, 0.0))
    points = [point_light_term(surf, geom, lighting, j, options) for j in range(lighting.num_points)]
    sun_terms = jnp.stack(suns) if suns else jnp.zeros((0, N), jnp.float32)
    point_terms = jnp.stack(points) if points else jnp.zeros((0, N), jnp.float32)
    I = _combine(lighting.ambient, sky, lighting.sun_irradiance, sun_terms, lighting.point_intensity, point_terms)
    return I.T, sky, sun_terms, point_terms


_lamp = jit(lamp_term)


def point_light_term(surf: Surface, geom: Geometry, lighting: Lighting, j: int, options: BakeOptions):
    """Point light ``j``'s unit term at ``surf``: a hard point light, or with a radius > 0 (and
    shadows) a spherical lamp's soft shadow over ``options.sun_samples`` points of the lamp
    (:func:`~relightjax.lamp.lamp_term`, seeded like the suns' discs)."""
    pos = point_light_internal(geom, lighting, j)
    radius = float(point_radii(lighting)[j])
    if radius > 0 and options.shadows and options.sun_samples > 1:
        pts = jnp.asarray(lamp_samples(options.sun_samples, options.seed + 2000 + j))
        return _lamp(surf, pos, jnp.float32(radius / geom.scale), pts, geom)
    return _point(surf, pos, geom, shadows=options.shadows)


def _shadow_edges(term: np.ndarray, valid: np.ndarray, rel: float = 0.05) -> np.ndarray:
    """Pixels ``(H, W)`` whose 3x3 neighbourhood spans more than ``rel`` of the term's range,
    or that are in a penumbra."""
    from scipy.ndimage import maximum_filter, minimum_filter

    t = np.where(valid, term, 0.0)
    top = float(np.max(t)) if t.size else 0.0
    if top <= 0:
        return np.zeros_like(valid)
    span = maximum_filter(t, 3) - minimum_filter(np.where(valid, term, top), 3)
    return valid & (span > rel * top)


def refine_footprint(st, pt, gb: GBuffer, geom: Geometry, camera, lighting: Lighting, options: BakeOptions):
    """Average each light's unit term over ``options.footprint`` squared sub-pixels of the pixels on
    its shadow edges (the sub-pixels that see geometry; a sub-pixel of another surface counts,
    as in the photo). ``st (S, N)``, ``pt (P, N)`` numpy, changed in place; returns the count of
    refined pixels."""
    from .camera import Camera
    from .raster import rasterize

    s = int(options.footprint)
    H, W = gb.shape
    valid = np.asarray(gb.valid)
    terms = [(st, i) for i in range(st.shape[0])] + [(pt, j) for j in range(pt.shape[0])]
    edge = np.zeros((H, W), bool)
    for arr, i in terms:
        edge |= _shadow_edges(arr[i].reshape(H, W), valid)
    if s <= 1 or not edge.any():
        return 0
    v_all, u_all = np.nonzero(edge)
    jj, ii = np.divmod(np.arange(s * s), s)
    # rasterised at s x resolution in bands of image rows that hold edge pixels, so memory stays
    # at a band's worth (a whole 8 MP image at 2x is a 32 MP G-buffer)
    band = max(1, min(H, (1 << 19) // max(W * s * s, 1)))
    pos, nrm, tri, sv = [], [], [], []
    order = []
    for r0 in range(0, H, band):
        sel = (v_all >= r0) & (v_all < r0 + band)
        if not sel.any():
            continue
        h = min(band, H - r0)
        K = np.asarray(camera.K, np.float64).copy()
        # sub-pixel j of pixel u is centred at u - 1/2 + (j + 1/2)/s, i.e. at s u + j here
        K[0, 0] *= s
        K[1, 1] *= s
        K[0, 2] = s * camera.K[0, 2] + (s - 1) / 2
        K[1, 2] = s * (camera.K[1, 2] - r0) + (s - 1) / 2
        cam_s = Camera(K=K, R=camera.R, t=camera.t, width=W * s, height=h * s, dist=camera.dist)
        gs = rasterize(geom, cam_s)
        v, u = v_all[sel] - r0, u_all[sel]
        rows = (v[:, None] * s + jj[None]).reshape(-1)
        cols = (u[:, None] * s + ii[None]).reshape(-1)
        take = lambda a: np.asarray(a)[rows, cols]
        pos.append(take(gs.position_internal))
        nrm.append(take(gs.normal))
        tri.append(take(gs.tri_id))
        sv.append(take(gs.valid))
        order.append(np.nonzero(sel)[0])
    order = np.concatenate(order)
    v, u = v_all[order], u_all[order]
    sv = np.concatenate(sv)
    sub = Surface.from_points(np.concatenate(pos), np.concatenate(nrm), np.concatenate(tri), sv, geom=geom)
    if geom.num_triangles >= 256:
        sub = sub.with_index(geom)
    _, _, sst, spt = bake_surface(sub, geom, lighting, dataclasses.replace(options, sky_samples=0))
    n = sv.reshape(-1, s * s).sum(1)
    ok = n > 0
    flat = (v * W + u)[ok]
    for arr, sub_t in ((st, np.asarray(sst)), (pt, np.asarray(spt))):
        for i in range(arr.shape[0]):
            mean = sub_t[i].reshape(-1, s * s).sum(1)[ok] / n[ok]
            arr[i, flat] = mean
    return int(ok.sum())


def bake(gb: GBuffer, geom: Geometry, lighting: Lighting, options: BakeOptions = BakeOptions(),
         surf: Surface | None = None, sky=None, camera=None) -> Bake:
    """Bake the original irradiance map ``I_o`` of the photo's pixels (once, offline).

    ``surf``: the G-buffer's samples if already made (:func:`surface_from_gbuffer`, with its
    shadow index), so :func:`~relightjax.pipeline.prepare` builds them once for the bake and
    the Relighter. ``sky (H * W,)``: a sky visibility to use instead of the options' (the
    escaped share of the indirect light's gather rays, :func:`with_indirect`). ``camera``: the
    G-buffer's camera, for the footprint of shadow-edge pixels (:func:`refine_footprint`)."""
    H, W = gb.shape
    surf = surface_from_gbuffer(gb, geom) if surf is None else surf
    I, sky, st, pt = bake_surface(surf, geom, lighting, options, sky=sky)
    if camera is not None and options.footprint > 1 and options.shadows:
        st, pt = np.array(st), np.array(pt)
        if refine_footprint(st, pt, gb, geom, camera, lighting, options):
            st, pt = jnp.asarray(st), jnp.asarray(pt)
            I = _combine(lighting.ambient, sky, lighting.sun_irradiance, st, lighting.point_intensity, pt).T
    return Bake(irradiance=I.reshape(H, W, 3), sky=sky.reshape(H, W), sun_terms=st.reshape(lighting.num_suns, H, W),
                point_terms=pt.reshape(lighting.num_points, H, W), lighting=lighting, sun_samples=options.sun_samples,
                sky_samples=options.sky_samples)


def with_sky(baked: Bake, sky, valid) -> Bake:
    """The bake with another sky visibility ``(H * W,)`` (the indirect light's escaped share):
    ``I_o`` recombined from the same unit terms."""
    H, W = baked.irradiance.shape[:2]
    lt = baked.lighting
    s = jnp.where(jnp.asarray(valid).reshape(-1), jnp.asarray(sky, jnp.float32).reshape(-1), 0.0)
    I = _combine(lt.ambient, s, lt.sun_irradiance, baked.sun_terms.reshape(lt.num_suns, H * W), lt.point_intensity,
                 baked.point_terms.reshape(lt.num_points, H * W))
    return Bake(irradiance=jnp.moveaxis(I.reshape(3, H, W), 0, -1), sky=s.reshape(H, W), sun_terms=baked.sun_terms,
                point_terms=baked.point_terms, lighting=lt, sun_samples=baked.sun_samples, sky_samples=baked.sky_samples)


def with_indirect(baked: Bake, indirect: "Indirect") -> Bake:
    """The bake with indirect light added: ``I_o = D_o + sum_l rgb_l E_l`` (the unit indirect
    terms of :class:`~relightjax.transport.Indirect`, the same sum a frame makes, so relighting
    with the original lighting still returns the photo). ``baked`` must have been made with the
    indirect light's sky (:func:`bake` ``sky=``)."""
    from .transport import combine_indirect, light_weights

    H, W = baked.irradiance.shape[:2]
    E = combine_indirect(jnp.asarray(light_weights(baked.lighting)), indirect.terms)  # once per bake
    I = baked.irradiance + jnp.moveaxis(E.reshape(3, H, W), 0, -1)
    return Bake(irradiance=I, sky=baked.sky, sun_terms=baked.sun_terms, point_terms=baked.point_terms,
                lighting=baked.lighting, sun_samples=baked.sun_samples, sky_samples=baked.sky_samples,
                indirect=indirect)
