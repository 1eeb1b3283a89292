"""The whole precompute: layout, direct light at the patches, the reflectance estimate, the
operator and the per-light unit indirect terms."""

from __future__ import annotations

import time

import jax.numpy as jnp
import numpy as np

from .. import hostmem
from ..errors import NumericalError
from ..geometry import Geometry
from ..irradiance import Surface
from .device import Indirect, indirect_pass, device_transport, light_weights, sample_unit_terms
from .layout import Layout, build_layout
from .options import TransportOptions
from .solve import estimate

def build(gb, geom: Geometry, fx: float, photo, lighting, sun_terms_px, point_terms_px,
          bake_options, options: TransportOptions = TransportOptions(), clip_level=None, photo_invalid=None,
          layout: Layout | None = None, estimate_only: bool = False):
    """Precompute indirect light for the photo's pixels. ``photo (H, W, 3)`` linear;
    ``sun_terms_px (S0, N)``, ``point_terms_px (P0, N)`` the bake's unit direct terms.
    Returns ``(Indirect, pixel_sky (N,), Estimate)``; the bake's sky is replaced by
    ``pixel_sky`` (the escaped share of the gather rays). ``estimate_only``: stop after the
    reflectance estimate (the ``auto`` probe), returning ``(None, pixel_sky, Estimate)``."""
    t_all = time.perf_counter()
    lay = build_layout(gb, geom, fx, options) if layout is None else layout
    hostmem.release()  # the layout's ray and interpolation temporaries
    H, W = gb.shape
    N = H * W
    L = np.asarray(photo, np.float64).reshape(N, 3)
    valid = np.asarray(gb.valid).reshape(-1)
    ok = valid & np.all(np.isfinite(L), 1)
    if photo_invalid is not None:
        ok &= ~np.asarray(photo_invalid, bool).reshape(-1)
    if clip_level is not None:
        ok &= ~np.any(L >= clip_level, 1)
    L = np.where(np.isfinite(L), L, 0.0)
    t0 = time.perf_counter()
    samples = Surface.from_points(lay.sample_pos, lay.sample_nrm, lay.sample_tri)
    if geom.num_triangles >= 256:
        samples = samples.with_index(geom)
    units_patch, units_sample = sample_unit_terms(samples, jnp.asarray(lay.sample_patch, jnp.int32), lay.sample_weight,
                                                  lay.sky, geom, lighting, bake_options.sun_samples, bake_options.seed,
                                                  bake_options.shadows, per_sample=True)
    w = light_weights(lighting).astype(np.float64)
    units_px = np.concatenate([lay.pixel_sky[None].astype(np.float64), np.asarray(sun_terms_px, np.float64),
                               np.asarray(point_terms_px, np.float64)])
    Dp = np.einsum("lc,ln->nc", w, units_px)
    Dm = np.einsum("lc,lm->mc", w, units_patch)
    Ds = np.einsum("lc,ls->sc", w, units_sample) if options.sample_gather else None
    t_direct = time.perf_counter() - t0
    hostmem.release()  # the sub-samples' shadow-ray programs (hostmem.prepare_scope(programs=True))
    t0 = time.perf_counter()
    est = estimate(lay, L, ok, Dp, Dm, np.asarray(gb.part).reshape(-1), options, direct_sample=Ds)
    t_est = time.perf_counter() - t0
    if estimate_only:
        return None, lay.pixel_sky, est
    hostmem.release()  # the estimate's (M, M) float64 solves
    t0 = time.perf_counter()
    tr = device_transport(lay, est.reflectance, samples, sample_direct=options.sample_gather)
    t_op = time.perf_counter() - t0
    terms = jnp.stack([indirect_pass(tr, jnp.asarray(np.broadcast_to(u, (3, len(u))), jnp.float32)) for u in units_sample])
    if not bool(jnp.all(jnp.isfinite(terms))):
        raise NumericalError("indirect light came out non-finite")
    info = {"patches": lay.num_patches, "samples": int(len(lay.sample_patch)), "gather_points": int(len(lay.links)),
            "gather_rays": int(lay.links.shape[1]), "gather_stride": lay.stride, "rays": int(lay.timings["rays"]),
            "clamped_reflectances": est.clamped, "hidden_patches": est.hidden, "visible_patches": est.visible,
            "fixed_point_residual": est.residual, "indirect_share": est.indirect_share,
            "bounce_slope": est.bounce_slope,
            "timings": dict(lay.timings, direct_s=t_direct, estimate_s=t_est, operator_s=t_op,
                            total_s=time.perf_counter() - t_all)}
    return Indirect(transport=tr, terms=terms, info=info), lay.pixel_sky, est
