"""relightjax: differentiable model-based image relighting in JAX (Madsen & Laursen).

The pipeline as composable calls (see ``docs/method.md``)::

    scene = load_scene("scene.yaml")
    prep = prepare(scene)                 # geometry -> rasterize -> bake -> Relighter
    relit = prep.relighter(load_lighting("new.yaml"))

This module only re-exports, lazily (PEP 562): ``import relightjax.cli`` must not import JAX or
colour-science, so ``relightjax --help`` and an input error answer in well under a second; the
first access to a name below imports its module.
"""

import importlib
import sys
import types

__version__ = "0.1.0"

_EXPORTS = {
    "Bake": "bake", "BakeOptions": "bake", "bake": "bake",
    "Camera": "camera", "calibrate_camera": "camera",
    "NumericalError": "errors", "SceneError": "errors",
    "Geometry": "geometry", "prepare_geometry": "geometry",
    "Lighting": "lights",
    "Prepared": "pipeline", "prepare": "pipeline",
    "GBuffer": "raster", "rasterize": "raster",
    "Relighter": "relight",
    "Scene": "scene", "load_lighting": "scene", "load_scene": "scene", "save_lighting": "scene",
    "VertexRelighter": "vertex", "build_vertex_relighter": "vertex",
}

__all__ = list(_EXPORTS)


def __getattr__(name):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'relightjax' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


class _Facade(types.ModuleType):
    def __setattr__(self, name, value):
        # the import system sets ``relightjax.bake = <module>`` once the submodule has loaded;
        # the facade's ``bake`` is the function ``bake.bake``, as with an eager re-export
        if isinstance(value, types.ModuleType) and _EXPORTS.get(name) == name:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Facade


def __dir__():
    return sorted(set(globals()) | set(__all__))
