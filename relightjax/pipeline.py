"""The pipeline as a few composable calls: scene -> geometry -> G-buffer -> bake -> Relighter.

Each call is one stage of DESIGN.md's data flow; :func:`prepare` chains them for a loaded
:class:`~relightjax.scene.Scene` (what the CLI and the demo use).
"""

from __future__ import annotations

import dataclasses
import os

import time

import numpy as np

from . import transport
from .bake import Bake, BakeOptions, bake, surface_from_gbuffer, with_indirect, with_sky
from .errors import SceneError
from .geometry import Geometry, prepare_geometry
from .lights import Lighting
from .raster import GBuffer, rasterize
from .relight import Relighter
from .scene import Scene
from .transport import TransportOptions

# 8/16-bit photos clip at their white point; 254.5/255 in sRGB is 0.9911 in linear
LDR_CLIP_LEVEL = 0.991
_HDR_EXTS = (".exr", ".hdr")


@dataclasses.dataclass
class Prepared:
    """What is computed once per scene: geometry, G-buffer, bake and the relighter."""

    scene: Scene
    geometry: Geometry
    gbuffer: GBuffer
    bake: Bake
    relighter: Relighter
    interreflection: dict = dataclasses.field(default_factory=dict)


def geometry_of(scene: Scene) -> Geometry:
    m = scene.mesh
    return prepare_geometry(m.vertices, m.faces, m.face_part)


def clip_level_of(scene: Scene) -> float | None:
    """The photo's clipping level: None for HDR files, :data:`LDR_CLIP_LEVEL` for 8/16-bit ones."""
    ext = os.path.splitext(scene.image_path or "")[1].lower()
    return None if ext in _HDR_EXTS else LDR_CLIP_LEVEL


def estimate_lighting(scene: Scene, method: str = "fit", gb: GBuffer | None = None, geom: Geometry | None = None,
                      shadow_base=None, shadow_tip=None, object_height=None, up=(0.0, 0.0, 1.0),
                      indirect: str = "scene"):
    """Estimate the original lighting from the scene's calibration card.

    ``method``: ``'crude'`` (the paper's section 5, :func:`~relightjax.calibrate.crude_estimate`)
    or ``'fit'`` (the optimistix fit started from the crude estimate). ``indirect``: the light
    the card receives besides the sun (:func:`~relightjax.calibrate.card_pixels`): ``'scene'``
    (bounce light gathered from the photo, the default), ``'sky'`` (sky occlusion only),
    ``'ground'`` or ``'none'`` (the paper's model). Returns
    ``(lighting, info)`` with ``info`` a dict of diagnostics (method, sun uncertainty, residuals).
    """
    from .calibrate import card_pixels, crude_estimate, fit_lighting

    if method not in ("fit", "crude"):
        raise SceneError(f"expected 'fit' or 'crude', got {method!r}", key="--method")
    if indirect not in ("scene", "sky", "ground", "none"):
        raise SceneError(f"expected 'scene', 'sky', 'ground' or 'none', got {indirect!r}", key="--indirect")
    cal = scene.calibration
    if cal is None:
        raise SceneError("the scene has no 'calibration' block, which light estimation needs",
                         path=scene.path, key="calibration")
    geom = geom if geom is not None else geometry_of(scene)
    gb = gb if gb is not None else rasterize(geom, scene.camera)
    ids = [scene.mesh.part_index(p) for p in cal.parts]
    data = card_pixels(scene.photo, gb, ids, cal.mask, cal.albedo, clip_level_of(scene), scene.photo_invalid,
                       camera=scene.camera, geom=geom, indirect=indirect)
    crude = crude_estimate(data, geom, gb, shadow_base, shadow_tip, object_height, up)
    info = {"method": method, "indirect": indirect, "crude_sun_from": crude.method, "card_pixels": data.size,
            "albedo_known": cal.albedo is not None}
    if method == "crude":
        return crude.lighting, info
    fit = fit_lighting(data, geom, init=crude.lighting, up=up)
    info.update(sun_std_deg=fit.sun_std_deg, ambient_std=fit.ambient_std.tolist(), sun_std=fit.sun_std.tolist(),
                residual_rms=fit.residual_rms, residual_median_abs=fit.residual_median_abs,
                inlier_fraction=fit.inlier_fraction, n_sunlit=fit.n_sunlit, solver_result=fit.result,
                steps=fit.steps, starts=fit.starts)
    return fit.lighting, info


def prepare(scene: Scene, original: Lighting | None = None, options: BakeOptions = BakeOptions(),
            interreflection: str = "auto", transport_options: TransportOptions | None = None) -> Prepared:
    """Rasterise the scene's camera, bake ``I_o`` under ``original`` (default: the scene's own
    ``lighting``) and build the :class:`Relighter`.

    ``interreflection``: ``'off'`` (the paper's direct model), ``'on'`` (multi-bounce indirect
    light in both ``I_o`` and ``I_r``, :mod:`relightjax.transport`) or ``'auto'`` (a cheap probe
    of the transport decides, :func:`relightjax.transport.decide`). ``transport_options``: its
    settings (default: :class:`~relightjax.transport.TransportOptions` with the scene's
    ``reflectance`` values). What was decided and measured is in ``Prepared.interreflection``.
    """
    lo = original if original is not None else scene.lighting
    if lo is None:
        raise SceneError("the scene has no original 'lighting' block, which relighting needs",
                         path=scene.path, key="lighting")
    if interreflection not in transport.MODES:
        raise SceneError(f"expected one of {', '.join(transport.MODES)}, got {interreflection!r}",
                         key="--interreflection")
    geom = geometry_of(scene)
    gb = rasterize(geom, scene.camera)
    surf = surface_from_gbuffer(gb, geom)  # once: with its shadow index on large meshes
    info: dict = {"mode": interreflection, "on": False}
    topts = transport_options if transport_options is not None else transport_options_of(scene)
    if interreflection == "off":
        baked = bake(gb, geom, lo, options, surf=surf)
    else:
        t0 = time.perf_counter()
        on = interreflection == "on"
        direct = bake(gb, geom, lo, options, surf=surf)  # the unit terms, once (the sky is replaced)
        if not on:
            probe = dataclasses.replace(transport.PROBE, part_reflectance=topts.part_reflectance, seed=topts.seed)
            _, est = _bake_indirect(scene, gb, geom, direct, lo, options, probe, estimate_only=True)
            on = transport.decide(est)
            info["probe"] = {"indirect_share": est.indirect_share, "bounce_slope": est.bounce_slope,
                             "seconds": time.perf_counter() - t0}
        if on:
            baked, est = _bake_indirect(scene, gb, geom, direct, lo, options, topts)
            info.update(baked.indirect.info)
        else:
            baked = direct
        info["on"] = bool(on)
        info["prepare_indirect_s"] = time.perf_counter() - t0
    r = Relighter.build(scene.photo, gb, geom, baked, clip_level=clip_level_of(scene),
                        photo_invalid=scene.photo_invalid, surf=surf)
    return Prepared(scene=scene, geometry=geom, gbuffer=gb, bake=baked, relighter=r, interreflection=info)


def transport_options_of(scene: Scene) -> TransportOptions:
    """Default transport settings with the scene's given per-part ``reflectance`` (scene.yaml)."""
    given = getattr(scene, "reflectance", None) or {}
    pairs = tuple((scene.mesh.part_index(k), tuple(float(x) for x in v)) for k, v in given.items())
    return TransportOptions(part_reflectance=pairs)


def _bake_indirect(scene, gb, geom, direct0: Bake, lo, options, topts, estimate_only=False):
    lay = transport.build_layout(gb, geom, float(scene.camera.K[0, 0]), topts)
    direct = with_sky(direct0, lay.pixel_sky, np.asarray(gb.valid))
    H, W = gb.shape
    ind, _, est = transport.build(gb, geom, float(scene.camera.K[0, 0]), scene.photo, lo,
                                  np.asarray(direct.sun_terms).reshape(lo.num_suns, H * W),
                                  np.asarray(direct.point_terms).reshape(lo.num_points, H * W), options, topts,
                                  clip_level=clip_level_of(scene), photo_invalid=scene.photo_invalid, layout=lay,
                                  estimate_only=estimate_only)
    return (None if ind is None else with_indirect(direct, ind)), est
