"""The pipeline as a few composable calls: scene -> geometry -> G-buffer -> bake -> Relighter.

Each call is one stage of the data flow in docs/method.md; :func:`prepare` chains them for a loaded
:class:`~relightjax.scene.Scene` (what the CLI and the demo use).
"""

from __future__ import annotations

import dataclasses
import os

import time

import numpy as np

from . import hostmem, transport
from .bake import Bake, BakeOptions, bake, surface_from_gbuffer, with_indirect, with_sky
from .errors import NumericalError, SceneError
from .footprint import FrameFootprint
from .geometry import Geometry, prepare_geometry
from .lights import Lighting
from .raster import GBuffer, rasterize
from .relight import Relighter
from .scene import Scene
from .transport import TransportOptions

# 8/16-bit photos clip at their white point; 254.5/255 in sRGB is 0.9911 in linear
LDR_CLIP_LEVEL = 0.991
_HDR_EXTS = (".exr", ".hdr", ".pfm")  # when the file itself cannot be read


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
    """The photo's clipping level: None for HDR files (EXR, HDR, PFM, float/half TIFF: what the
    file stores, :func:`relightjax.io.stored_linear`), :data:`LDR_CLIP_LEVEL` for 8/16-bit ones."""
    from .io import stored_linear

    linear = stored_linear(scene.image_path) if scene.image_path and os.path.isfile(scene.image_path) else None
    if linear is None:
        linear = os.path.splitext(scene.image_path or "")[1].lower() in _HDR_EXTS
    return None if linear else LDR_CLIP_LEVEL


def estimate_lighting(scene: Scene, method: str = "fit", gb: GBuffer | None = None, geom: Geometry | None = None,
                      shadow_base=None, shadow_tip=None, object_height=None, up=(0.0, 0.0, 1.0),
                      indirect: str = "scene", source: str = "auto", capture: dict | None = None):
    """Estimate the original lighting from the scene's calibration card or from its own shadows.

    ``source``: ``'card'`` (the ``calibration`` block), ``'scene'`` (cardless: the shadows the
    modelled geometry casts, :mod:`relightjax.estimate.cardless`) or ``'auto'`` (the card when
    there is a ``calibration`` block, else the scene). ``method``: ``'crude'`` (the paper's
    section 5, :func:`~relightjax.calibrate.crude_estimate`; card only) or ``'fit'`` (the
    optimistix fit started from the crude estimate, with faces no lighting explains excluded:
    :func:`~relightjax.estimate.fit_card`). ``indirect``: the light the card receives besides the
    sun (:func:`~relightjax.calibrate.card_pixels`): ``'scene'`` (bounce light gathered from the
    photo, the default), ``'sky'`` (sky occlusion only), ``'ground'`` or ``'none'`` (the paper's
    model). ``capture``: entries overriding the scene's ``capture`` block (``time``,
    ``latitude``, ``longitude``, ``north``, ``up``, ``altitude``, ``sun_std_deg``); with a
    capture, the sun's direction comes from time and place (pvlib's NREL SPA; missing time or
    place from the photo's EXIF) and is fixed (``sun_std_deg`` 0) or a prior. Returns
    ``(lighting, info)`` with ``info`` a dict of diagnostics (method, source, uncertainties,
    identifiability, excluded faces, whether the absolute scale is known).
    """
    from .calibrate import card_pixels, crude_estimate
    from .estimate import fit_card, fit_scene_lighting, usable_pixels
    from .estimate import sunpos

    if method not in ("fit", "crude"):
        raise SceneError(f"expected 'fit' or 'crude', got {method!r}", key="--method")
    if indirect not in ("scene", "sky", "ground", "none"):
        raise SceneError(f"expected 'scene', 'sky', 'ground' or 'none', got {indirect!r}", key="--indirect")
    if source not in ("auto", "card", "scene"):
        raise SceneError(f"expected 'auto', 'card' or 'scene', got {source!r}", key="--source")
    cal = scene.calibration
    if source == "auto":
        source = "card" if cal is not None else "scene"
    if source == "card" and cal is None:
        raise SceneError("the scene has no 'calibration' block, which light estimation from a card needs "
                         "(use --source scene to estimate it from the scene's own shadows)",
                         path=scene.path, key="calibration")
    sun, sun_std, sun_info = None, 0.0, {}
    cap = dict(scene.capture or {})
    cap.update({k: v for k, v in (capture or {}).items() if v is not None})
    if cap:
        c = sunpos.Capture(**{k: cap[k] for k in ("time", "latitude", "longitude", "north", "up", "altitude",
                                                  "sun_std_deg") if cap.get(k) is not None})
        c, ex = sunpos.complete_from_exif(c, scene.image_path)
        sun, sun_info = sunpos.sun_direction_of(c, path=scene.path)
        sun_info.update(ex)
        sun_std = float(c.sun_std_deg)
        up = tuple(np.asarray(c.up, float))
        if method == "crude":
            raise SceneError("the crude method does not use a sun from time and place; use --method fit",
                             key="--method")
    geom = geom if geom is not None else geometry_of(scene)
    gb = gb if gb is not None else rasterize(geom, scene.camera)
    if source == "scene":
        if method == "crude":
            raise SceneError("the crude method needs a calibration card; cardless estimation (--source scene) "
                             "is a fit", key="--method")
        known = {}
        if scene.reflectance:
            known.update({scene.mesh.part_index(n): v for n, v in scene.reflectance.items()})
        if cal is not None and cal.albedo is not None:
            known.update({scene.mesh.part_index(n): cal.albedo for n in cal.parts})
        usable = usable_pixels(scene.photo, gb, clip_level_of(scene), scene.photo_invalid)
        fit = fit_scene_lighting(scene.photo, gb, geom, camera=scene.camera, up=up, usable=usable,
                                 known_albedo=known, sun=sun, sun_std_deg=sun_std)
        info = {"method": "fit", **fit.diagnostics, "sun_position": sun_info or None}
        return fit.lighting, info
    ids = [scene.mesh.part_index(p) for p in cal.parts]
    data = card_pixels(scene.photo, gb, ids, cal.mask, cal.albedo, clip_level_of(scene), scene.photo_invalid,
                       camera=scene.camera, geom=geom, indirect=indirect)
    crude = crude_estimate(data, geom, gb, shadow_base, shadow_tip, object_height, up)
    info = {"method": method, "source": "card", "indirect": indirect, "crude_sun_from": crude.method,
            "card_pixels": data.size, "albedo_known": cal.albedo is not None, "scale_known": cal.albedo is not None}
    if method == "crude":
        return crude.lighting, info
    fit = fit_card(data, geom, init=crude.lighting if sun is None else None, up=up,
                   part_names=scene.mesh.part_names, sun=sun, sun_std_deg=sun_std)
    info.update(fit.diagnostics)
    info["sun_position"] = sun_info or None
    if cal.albedo is None:
        info["scale_from"] = ("assumed card albedo 0.8 (no calibration.albedo): the absolute scale is unknown; "
                              "relighting with a target given relative to this lighting does not need it")
    return fit.lighting, info


def prepare(scene: Scene, original: Lighting | None = None, options: BakeOptions = BakeOptions(),
            interreflection: str = "off", transport_options: TransportOptions | None = None,
            frame_footprint: FrameFootprint | None = None, release_programs: bool = False) -> Prepared:
    """Rasterise the scene's camera, bake ``I_o`` under ``original`` (default: the scene's own
    ``lighting``) and build the :class:`Relighter`.

    ``interreflection``: ``'off'`` (the paper's direct model; the default of this function, so a
    library caller gets the cheap, predictable path unless asking), ``'on'`` (multi-bounce
    indirect light in both ``I_o`` and ``I_r``, :mod:`relightjax.transport`) or ``'auto'`` (a
    probe of the transport decides, :func:`relightjax.transport.decide`; the default of the
    CLI's ``relight``, ``demo``, ``view`` and of configs). ``transport_options``: its
    settings (default: :class:`~relightjax.transport.TransportOptions` with the scene's
    ``reflectance`` values). What was decided and measured is in ``Prepared.interreflection``.
    ``frame_footprint``: the frames' footprint mode at a new light's shadow edges
    (:class:`~relightjax.footprint.FrameFootprint`; None, the default: centre samples).
    ``release_programs``: drop every compiled JAX program of the process between the steps
    (``jax.clear_caches()``; yours too), so the offline steps' executables do not stay resident
    under the next step and the frames; a later prepare in the same process compiles them again
    (the persistent compilation cache, where enabled, reads them back). The command line's
    ``relight``, ``demo``, ``view`` and ``bench`` prepare once per process and ask for it; the
    default keeps them. Either way the prepare runs in :func:`relightjax.hostmem.prepare_scope`
    (large host arrays unmapped when freed).
    """
    with hostmem.prepare_scope(programs=release_programs):
        return _prepare(scene, original, options, interreflection, transport_options, frame_footprint)


def _prepare(scene, original, options, interreflection, transport_options, frame_footprint) -> Prepared:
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
    hostmem.release()
    info: dict = {"mode": interreflection, "on": False}
    topts = transport_options if transport_options is not None else transport_options_of(scene)
    if interreflection == "off":
        baked = bake(gb, geom, lo, options, surf=surf, camera=scene.camera)
    else:
        t0 = time.perf_counter()
        on = interreflection == "on"
        direct = bake(gb, geom, lo, options, surf=surf, camera=scene.camera)  # once (the sky is replaced)
        hostmem.release()
        if not on:
            probe = dataclasses.replace(transport.PROBE, part_reflectance=topts.part_reflectance, seed=topts.seed)
            try:
                _, est = _bake_indirect(scene, gb, geom, direct, lo, options, probe, estimate_only=True)
            except NumericalError as e:  # auto falls back to the direct model and says why; 'on' raises
                info["probe"] = {"error": str(e), "seconds": time.perf_counter() - t0}
                est = None
            on = est is not None and transport.decide(est)
            if est is not None:
                info["probe"] = {"indirect_share": est.indirect_share, "bounce_slope": est.bounce_slope,
                                 "seconds": time.perf_counter() - t0}
        if on:
            hostmem.release()
            baked, est = _bake_indirect(scene, gb, geom, direct, lo, options, topts)
            info.update(baked.indirect.info)
        else:
            baked = direct
        info["on"] = bool(on)
        info["prepare_indirect_s"] = time.perf_counter() - t0
    hostmem.release()
    r = Relighter.build(scene.photo, gb, geom, baked, clip_level=clip_level_of(scene),
                        photo_invalid=scene.photo_invalid, surf=surf, camera=scene.camera,
                        footprint=frame_footprint)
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
