"""Docs/formats.md lighting, mesh parts and a look-at camera as Mitsuba 3 scene-dict entries
(used by :mod:`relightjax.reference.mitsuba`, which re-exports these names; Mitsuba is imported
lazily).

Lighting -> Mitsuba (a white Lambertian surface under irradiance E shows E / pi):
- ``ambient`` -> ``constant`` emitter of radiance ``ambient / pi`` (irradiance ``ambient`` on an
  unoccluded surface);
- ``sun`` with ``angular_diameter_deg`` > 0 -> an emissive sphere at distance ``D`` (1000 times
  the scene's size) subtending that angle: radius ``D sin(a)``, radiance
  ``E / (pi sin^2 a)`` (``a`` the half angle), so a surface facing it receives ``E``;
  ``angular_diameter_deg`` 0 -> ``directional`` emitter of irradiance ``E``;
- ``point`` -> ``point`` emitter of radiant intensity ``intensity``.
Materials are two-sided ``diffuse`` BSDFs (an opaque sheet, both sides Lambertian) with an RGB
reflectance or a ``bitmap`` of raw linear float data (no sRGB decoding).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import SceneError

if TYPE_CHECKING:
    from .mitsuba import LookAtCamera, Part, SceneDescription

__all__ = ["SUN_DISTANCE_FACTOR", "check_lighting", "emitters", "mitsuba_mesh", "sampler_name", "sensor"]

SUN_DISTANCE_FACTOR = 1000.0  # sun sphere distance / scene size: parallax 1e-3 rad over the scene

_LIGHT_KEYS = {"sun": {"type", "direction", "irradiance", "angular_diameter_deg"},
               "point": {"type", "position", "intensity"}}


def _rgb(value, key) -> list:
    a = np.asarray(value, np.float64).reshape(-1)
    if a.size != 3 or not np.all(np.isfinite(a)):
        raise SceneError(f"expected 3 finite numbers, got {value!r}", key=key)
    return [float(x) for x in a]


def check_lighting(lighting: dict, name: str = "lighting") -> dict:
    """Validate a docs/formats.md lighting dict; returns it with plain Python floats."""
    extra = set(lighting) - {"ambient", "lights"}
    if extra:
        raise SceneError(f"unknown keys {sorted(extra)} (expected ambient, lights)", key=name)
    out = {"ambient": _rgb(lighting.get("ambient", [0, 0, 0]), f"{name}.ambient"), "lights": []}
    for i, light in enumerate(lighting.get("lights", [])):
        key = f"{name}.lights[{i}]"
        kind = light.get("type")
        if kind not in _LIGHT_KEYS:
            raise SceneError(f"expected type sun or point, got {kind!r}", key=key)
        if set(light) - _LIGHT_KEYS[kind]:
            raise SceneError(f"unknown keys {sorted(set(light) - _LIGHT_KEYS[kind])}", key=key)
        if kind == "sun":
            d = np.asarray(_rgb(light["direction"], key + ".direction"))
            out["lights"].append({"type": "sun", "direction": [float(x) for x in d / np.linalg.norm(d)],
                                  "irradiance": _rgb(light["irradiance"], key + ".irradiance"),
                                  "angular_diameter_deg": float(light.get("angular_diameter_deg", 0.0))})
        else:
            out["lights"].append({"type": "point", "position": _rgb(light["position"], key + ".position"),
                                  "intensity": _rgb(light["intensity"], key + ".intensity")})
    return out


def _extent(desc: SceneDescription):
    V = np.concatenate([np.asarray(p.mesh.vertices) for p in desc.parts])
    lo, hi = V.min(0), V.max(0)
    return 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))


def emitters(lighting: dict, desc: SceneDescription, ambient: bool, lights: bool) -> dict:
    """Scene-dict entries (``sky``, ``light0`` ...) for a :func:`check_lighting` dict; ``ambient`` /
    ``lights`` switch the sky and the other lights on or off."""
    centre, size = _extent(desc)
    em = {}
    if ambient and any(lighting["ambient"]):
        em["sky"] = {"type": "constant",
                     "radiance": {"type": "rgb", "value": [a / np.pi for a in lighting["ambient"]]}}
    for i, light in enumerate(lighting["lights"] if lights else []):
        if light["type"] == "point":
            em[f"light{i}"] = {"type": "point", "position": light["position"],
                               "intensity": {"type": "rgb", "value": light["intensity"]}}
            continue
        d = np.asarray(light["direction"])
        half = np.radians(light["angular_diameter_deg"]) / 2
        if half <= 0:
            em[f"light{i}"] = {"type": "directional", "direction": (-d).tolist(),
                               "irradiance": {"type": "rgb", "value": light["irradiance"]}}
            continue
        dist = SUN_DISTANCE_FACTOR * size
        s2 = np.sin(half) ** 2
        em[f"light{i}"] = {
            "type": "sphere", "center": (centre + dist * d).tolist(), "radius": float(dist * np.sin(half)),
            "emitter": {"type": "area", "radiance": {"type": "rgb",
                                                     "value": [e / (np.pi * s2) for e in light["irradiance"]]}},
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
        }
    return em


def mitsuba_mesh(part: Part, white: bool):
    """``part`` as a ``mitsuba.Mesh`` with a two-sided diffuse BSDF (albedo 1 when ``white``)."""
    import mitsuba as mi

    albedo = part.albedo
    textured = not white and np.ndim(albedo) == 3
    if white:
        refl = {"type": "rgb", "value": [1.0, 1.0, 1.0]}
    elif textured:
        tex = np.ascontiguousarray(np.asarray(albedo, np.float32)[..., :3])
        refl = {"type": "bitmap", "bitmap": mi.Bitmap(tex), "raw": True, "filter_type": "bilinear"}
    else:
        refl = {"type": "rgb", "value": _rgb(albedo, f"parts.{part.name}.albedo")}
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "twosided", "material": {"type": "diffuse", "reflectance": refl}})
    V = np.asarray(part.mesh.vertices, np.float32)
    F = np.asarray(part.mesh.faces, np.uint32)
    uv = getattr(part.mesh.visual, "uv", None)
    if textured and uv is None:
        raise SceneError("a textured albedo needs UVs (mesh.visual.uv)", key=f"parts.{part.name}")
    m = mi.Mesh(part.name, len(V), len(F), has_vertex_normals=False,
                has_vertex_texcoords=uv is not None, props=props)
    params = mi.traverse(m)
    params["vertex_positions"] = V.ravel()
    params["faces"] = F.ravel()
    if uv is not None:
        uv = np.asarray(uv, np.float32).copy()
        uv[:, 1] = 1.0 - uv[:, 1]  # Mitsuba's bitmap has v = 0 on the first (top) row
        params["vertex_texcoords"] = uv.ravel()
    params.update()
    return m


def sampler_name(spp: int) -> str:
    """The sampler a render at ``spp`` samples per pixel uses."""
    # the low-discrepancy ``ldsampler`` needs a square power of two (4^k); other counts would be
    # rounded up silently (128 became 256), so they get the independent sampler
    return "ldsampler" if spp > 0 and spp & (spp - 1) == 0 and spp & 0x55555555 else "independent"


def sensor(cam: LookAtCamera, spp: int, sampler: str | None = None, seed: int = 0) -> dict:
    """The ``perspective`` sensor dict of ``cam`` (box pixel filter; ``sampler`` default:
    :func:`sampler_name`)."""
    import mitsuba as mi

    return {
        "type": "perspective", "fov": float(cam.fov_deg), "fov_axis": "x",
        "principal_point_offset_x": float(cam.principal_offset[0]),
        "principal_point_offset_y": float(cam.principal_offset[1]),
        "near_clip": 1e-3, "far_clip": 1e7,
        "to_world": mi.ScalarTransform4f().look_at(origin=list(cam.origin), target=list(cam.target),
                                                    up=list(cam.up)),
        # box filter: each pixel is the average over its own square, no blur across pixels
        "film": {"type": "hdrfilm", "width": int(cam.width), "height": int(cam.height),
                 "rfilter": {"type": "box"}, "pixel_format": "rgb"},
        "sampler": {"type": sampler or sampler_name(spp), "sample_count": int(spp), "seed": int(seed)},
    }
