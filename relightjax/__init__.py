"""relightjax: differentiable model-based image relighting in JAX (Madsen & Laursen).

The pipeline as composable calls (see ``docs/method.md``)::

    scene = load_scene("scene.yaml")
    prep = prepare(scene)                 # geometry -> rasterize -> bake -> Relighter
    relit = prep.relighter(load_lighting("new.yaml"))

This module only re-exports.
"""

from .bake import Bake, BakeOptions, bake
from .camera import Camera, calibrate_camera
from .errors import NumericalError, SceneError
from .geometry import Geometry, prepare_geometry
from .lights import Lighting
from .pipeline import Prepared, prepare
from .raster import GBuffer, rasterize
from .relight import Relighter
from .scene import Scene, load_lighting, load_scene, save_lighting
from .vertex import VertexRelighter, build_vertex_relighter

__version__ = "0.1.0"

__all__ = [
    "Bake", "BakeOptions", "bake", "Camera", "calibrate_camera", "NumericalError", "SceneError",
    "Geometry", "prepare_geometry", "Lighting", "Prepared", "prepare", "GBuffer", "rasterize",
    "Relighter", "Scene", "load_lighting", "load_scene", "save_lighting", "VertexRelighter",
    "build_vertex_relighter",
]
