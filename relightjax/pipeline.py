"""The pipeline as a few composable calls: scene -> geometry -> G-buffer -> bake -> Relighter.

Each call is one stage of DESIGN.md's data flow; :func:`prepare` chains them for a loaded
:class:`~relightjax.scene.Scene` (what the CLI and the demo use).
"""

from __future__ import annotations

import dataclasses
import os

from .bake import Bake, BakeOptions, bake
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


def prepare(scene: Scene, original: Lighting | None = None, options: BakeOptions = BakeOptions()) -> Prepared:
    """Rasterise the scene's camera, bake ``I_o`` under ``original`` (default: the scene's own
    ``lighting``) and build the :class:`Relighter`."""
    lo = original if original is not None else scene.lighting
    if lo is None:
        raise SceneError("the scene has no original 'lighting' block, which relighting needs",
                         path=scene.path, key="lighting")
    geom = geometry_of(scene)
    gb = rasterize(geom, scene.camera)
    baked = bake(gb, geom, lo, options)
    r = Relighter.build(scene.photo, gb, geom, baked, clip_level=clip_level_of(scene),
                        photo_invalid=scene.photo_invalid)
    return Prepared(scene=scene, geometry=geom, gbuffer=gb, bake=baked, relighter=r)
