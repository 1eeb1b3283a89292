"""The pipeline as a few composable calls: scene -> geometry -> G-buffer -> bake -> Relighter.

Each call is one stage of DESIGN.md's data flow; :func:`prepare` chains them for a loaded
:class:`~relightjax.scene.Scene` (what the CLI and the demo use).
"""

from __future__ import annotations

import dataclasses
import os

from .bake import Bake, BakeOptions, bake, surface_from_gbuffer
from .errors import SceneError
from .geometry import Geometry, prepare_geometry
from .lights import Lighting
from .raster import GBuffer, rasterize
from .relight import Relighter
from .scene import Scene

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


def prepare(scene: Scene, original: Lighting | None = None, options: BakeOptions = BakeOptions()) -> Prepared:
    """Rasterise the scene's camera, bake ``I_o`` under ``original`` (default: the scene's own
    ``lighting``) and build the :class:`Relighter`."""
    lo = original if original is not None else scene.lighting
    if lo is None:
        raise SceneError("the scene has no original 'lighting' block, which relighting needs",
                         path=scene.path, key="lighting")
    geom = geometry_of(scene)
    gb = rasterize(geom, scene.camera)
    surf = surface_from_gbuffer(gb, geom)  # once: with its shadow index on large meshes
    baked = bake(gb, geom, lo, options, surf=surf)
    r = Relighter.build(scene.photo, gb, geom, baked, clip_level=clip_level_of(scene),
                        photo_invalid=scene.photo_invalid, surf=surf)
    return Prepared(scene=scene, geometry=geom, gbuffer=gb, bake=baked, relighter=r)
