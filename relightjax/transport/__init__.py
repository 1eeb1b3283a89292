"""Indirect light: photo-driven multi-bounce transport (beyond the paper).

The paper's ratio ``L_r = L_o I_r / I_o`` holds for any irradiance model; the paper's own model
(sun + constant ambient) leaves out the light that surfaces bounce onto each other, which in a
lamp-lit room is most of it. This module adds that term to both ``I_o`` and ``I_r``:

    I(x) = D(x) + E(x),   E(x) = int_H B(y(x, w)) cos / pi dw,   B = rho * (D + E)   (radiosity)

with ``D`` the direct irradiance of :mod:`relightjax.irradiance` (sky included), ``B`` the
exitance of the surface ``y`` a ray from ``x`` hits and ``rho`` its diffuse reflectance.

Discretisation (precomputed once per scene in :func:`build`, host side):

- **Patches**: ``M`` area-balanced clusters of the mesh's surface sides that can matter (the
  sides the camera sees and every side that rays from those reach, breadth first: a closed
  room's outer walls get none), each the Voronoi cell of a centre in a
  (position, normal, part) embedding, so a cell never spans a crease or two parts; each patch
  keeps its dense sub-samples (about ``patch_samples``), where its direct light is evaluated
  every frame with the ordinary shadow rays.
- **Form factors** ``F (M, M)``: ``patch_rays`` cosine-weighted rays per patch (Embree through
  trimesh), each hit linked to the patch it lands in; escaped rays give the patch's sky
  visibility. Rows sum to at most 1 (they are fractions of rays), so with ``rho < 1`` the
  transfer is a contraction.
- **Final gather**: ``gather_rays`` rays from a grid of pixels (stride ``gather_stride``, plus
  extra points where a pixel has no grid neighbour on its own surface), linked to patches;
  pixels interpolate the grid bilinearly, only from neighbours on the same plane and part.
  The escaped share of these rays is the pixels' sky visibility (gathered bounce light and a
  constant ambient on top would count the sky twice).
- **Reflectance from the photo** (inverse radiosity, in the spirit of Yu et al. 1999): for the
  surfaces the camera sees, ``rho = pi L_o / (D_o + E_o)`` consistent with the ratio itself,
  solved as a fixed point together with the patches' exitance ``B_o`` (:func:`estimate`);
  a patch the camera does not see takes the median of the visible patches of its part, else
  :attr:`TransportOptions.prior_reflectance` (or a per-part value given by the scene). Values
  at or above ``max_reflectance`` are clamped and counted.
- **Operator**: ``T_c = F (I - diag(rho_c) F)^-1 diag(rho_c)`` per channel, dense (the
  direct-to-indirect structure of Hasan et al. 2006): the patches' multi-bounce indirect
  irradiance is ``E_p = T D_patch``. The last bounce is read at the patches' sub-samples,
  ``B_s = rho_p (D_s + E_p)`` with each sub-sample's own direct light ``D_s`` (a shadow smaller
  than a patch still changes the bounce light it casts), and a frame's indirect light at the
  pixels is ``E = G B_s`` - one ``M x M`` product per channel, a gather of ``gather_rays``
  links per grid point and a 4-tap interpolation per pixel (:meth:`Transport.indirect`).

With zero reflectance (or nothing to bounce off) ``E = 0`` and the paper's ratio is recovered.

Modules: :mod:`.options` (modes, options, counts), :mod:`.rays` (host rays), :mod:`.layout`
(patches, form factors, gather links, interpolation), :mod:`.solve` (reflectance estimate,
operator, the ``auto`` rule), :mod:`.device` (the per-frame transport), :mod:`.precompute`
(:func:`build`, all of it for a photo).
"""

from __future__ import annotations

from .device import Indirect, Transport, combine_indirect, compress_links, compress_rows, device_transport, light_weights, sample_unit_terms
from .layout import Layout, build_layout
from .options import AUTO_MIN_SHARE, AUTO_MIN_SLOPE, MODES, PROBE, TransportOptions, gather_stride_for, patch_count
from .precompute import build
from .rays import RayCaster, offset_origins
from .solve import Estimate, bounce_slope, decide, estimate, gather_np, incident_operator, operator, sample_exitance, solve_exitance
from ..errors import NumericalError
from ..irradiance import Surface

__all__ = ["AUTO_MIN_SHARE", "AUTO_MIN_SLOPE", "MODES", "PROBE", "Estimate", "Indirect", "Layout", "NumericalError",
           "RayCaster", "Surface", "Transport", "TransportOptions", "bounce_slope", "build", "build_layout",
           "combine_indirect", "compress_links", "compress_rows", "decide", "device_transport", "estimate", "gather_stride_for", "light_weights",
           "gather_np", "incident_operator", "offset_origins", "operator", "sample_exitance", "patch_count", "sample_unit_terms", "solve_exitance"]
