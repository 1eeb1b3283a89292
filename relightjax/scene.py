"""Scene bundles and lighting files (docs/formats.md), validated strictly.

:func:`load_scene` reads a ``scene.yaml`` (or a bundle folder holding one) into a :class:`Scene`;
:func:`load_lighting` / :func:`save_lighting` read and write a lighting file (the ``lighting``
block alone). Every problem with a file is a :class:`SceneError` naming the file, the full dotted
key (``camera.world_to_camera``, ``lighting.lights[1].irradiance``) and what was expected.
Unknown keys are errors (with a "did you mean" hint), nothing is repaired silently (a rotation
that is not orthonormal is an error, not re-orthonormalised), and booleans are not numbers.

YAML notes: files are read with a ``yaml.SafeLoader`` subclass that (a) rejects duplicate keys,
which plain ``safe_load`` resolves silently by keeping the last one, and (b) reads ``1e-3`` as a
number as YAML 1.2 does (PyYAML's YAML 1.1 rules make it the string ``'1e-3'``). An optional key
whose value is ``null`` is treated as absent.
"""

from __future__ import annotations

import dataclasses
import difflib
import os

import numpy as np
import yaml

from .camera import Camera
# the strict YAML loader and the validation context (public in relightjax.config); the private
# names are the ones this module and its callers use
from .config import Context as _Ctx
from .config import describe as _desc
from .config import join_key as _join
from .config import load_yaml as _load_yaml
from .config import StrictLoader as _StrictLoader  # noqa: F401 - used by callers
from .errors import SceneError
from .io import atomic_path, image_orientation, read_image, read_mask
from .lights import Lighting
from .mesh import Mesh, load_mesh

__all__ = ["Calibration", "Scene", "load_scene", "load_lighting", "parse_lighting", "parse_camera",
           "parse_distortion", "resize_area", "resized_scene", "save_lighting", "lighting_to_yaml_dict"]

_TOP_KEYS = ("mesh", "image", "image_colorspace", "camera", "lighting", "calibration", "reflectance", "capture")
_CAMERA_KEYS = ("width", "height", "K", "world_to_camera", "dist")
_LIGHTING_KEYS = ("ambient", "lights")
_LIGHT_KEYS = {"sun": ("type", "direction", "irradiance", "angular_diameter_deg"),
               "point": ("type", "position", "intensity", "radius")}
_CALIBRATION_KEYS = ("parts", "mask", "albedo")
_CAPTURE_KEYS = ("time", "latitude", "longitude", "altitude", "north", "up", "sun_std_deg")
_DIST_SIZES = (0, 4, 5, 8, 12)  # what Camera supports (no tilt terms)
_ROT_TOL = 1e-4


@dataclasses.dataclass(eq=False)
class Calibration:
    """The calibration object: mesh ``parts`` (names), ``mask (H, W) bool`` or None, ``albedo (3,)
    float64`` in [0, 1] or None."""

    parts: tuple = ()
    mask: np.ndarray | None = None
    albedo: np.ndarray | None = None


@dataclasses.dataclass(eq=False)
class Scene:
    """A loaded scene bundle.

    ``photo (H, W, 3) float32`` linear RGB (non-finite pixels set to 0), ``photo_invalid (H, W)
    bool`` (pixels that were NaN/Inf in the file), ``lighting`` the original lighting or None,
    ``calibration`` or None. ``path`` is the scene YAML file. ``reflectance``: the optional
    ``{part name: (3,) float64}`` diffuse reflectances the indirect light uses for surfaces the
    camera does not see (:mod:`relightjax.transport`), or None. ``capture``: the optional
    when-and-where of the photo for the sun's position (:func:`_parse_capture`), or None.
    """

    path: str
    mesh: Mesh
    camera: Camera
    photo: np.ndarray
    photo_invalid: np.ndarray
    lighting: Lighting | None = None
    calibration: Calibration | None = None
    mesh_path: str | None = None
    image_path: str | None = None
    reflectance: dict | None = None
    capture: dict | None = None


# ----------------------------------------------------------------------------- lighting
def parse_lighting(data, path, key_prefix: str = "lighting") -> Lighting:
    """Validate a lighting block (``{ambient: [r,g,b], lights: [...]}``) and build a :class:`Lighting`.

    ``path`` is the file the block came from (for messages); ``key_prefix`` the dotted key of the
    block (``'lighting'`` in a scene file, ``''`` in a lighting file). Both keys are optional:
    ``ambient`` defaults to black, ``lights`` to none.
    """
    ctx = _Ctx(os.fspath(path))
    d = ctx.mapping(data, key_prefix)
    ctx.keys(d, _LIGHTING_KEYS, (), key_prefix)
    ambient = np.zeros(3)
    if d.get("ambient") is not None:
        ambient = ctx.vector(d["ambient"], 3, _join(key_prefix, "ambient"), "[r, g, b]", nonneg=True)
    lights = d.get("lights")
    lights = [] if lights is None else lights
    lkey = _join(key_prefix, "lights")
    if not isinstance(lights, (list, tuple)):
        ctx.fail(lkey, f"expected a list of lights, got {_desc(lights)}")
    suns, points = [], []
    for i, item in enumerate(lights):
        k = f"{lkey}[{i}]"
        item = ctx.mapping(item, k)
        if item.get("type") is None:
            ctx.fail(_join(k, "type"), "missing required key (expected 'sun' or 'point')")
        kind = ctx.choice(item["type"], _join(k, "type"), tuple(_LIGHT_KEYS))
        required = ("direction", "irradiance") if kind == "sun" else ("position", "intensity")
        ctx.keys(item, _LIGHT_KEYS[kind], required, k)
        if kind == "sun":
            direction = ctx.vector(item["direction"], 3, _join(k, "direction"), "[x, y, z]")
            scale = np.max(np.abs(direction))
            if scale == 0:
                ctx.fail(_join(k, "direction"), "expected a non-zero direction vector, got [0, 0, 0]")
            direction = direction / scale  # pre-scale so tiny vectors normalise without underflow
            direction /= np.linalg.norm(direction)
            irradiance = ctx.vector(item["irradiance"], 3, _join(k, "irradiance"), "[r, g, b]", nonneg=True)
            ang = 0.0
            if item.get("angular_diameter_deg") is not None:
                akey = _join(k, "angular_diameter_deg")
                ang = ctx.number(item["angular_diameter_deg"], akey, "a number of degrees in [0, 20)")
                if not 0.0 <= ang < 20.0:
                    ctx.fail(akey, "expected a number of degrees in [0, 20), got "
                             f"{_desc(item['angular_diameter_deg'])}")
            suns.append((direction, irradiance, ang))
        else:
            position = ctx.vector(item["position"], 3, _join(k, "position"), "[x, y, z]")
            intensity = ctx.vector(item["intensity"], 3, _join(k, "intensity"), "[r, g, b]", nonneg=True)
            radius = 0.0
            if item.get("radius") is not None:
                rkey = _join(k, "radius")
                what = "a lamp radius in world units (a finite number >= 0)"
                radius = ctx.number(item["radius"], rkey, what)
                if not 0.0 <= radius < 3e38:  # float32 keeps it finite
                    ctx.fail(rkey, f"expected {what}, got {_desc(item['radius'])}")
            points.append((position, intensity, radius))
    return Lighting.create(ambient=ambient, suns=suns, points=points)


def _f32(x) -> float:
    # the shortest decimal that round-trips the float32 value: 0.3, not 0.30000001192092896
    return float(str(np.float32(x)))


def lighting_to_yaml_dict(lighting: Lighting) -> dict:
    """The lighting-file mapping (plain Python lists/floats, suns then points) of ``lighting``."""
    d = lighting.to_dict()
    out = {"ambient": [_f32(x) for x in d["ambient"]], "lights": []}
    for item in d["lights"]:
        out["lights"].append({k: (v if isinstance(v, str) else
                                  [_f32(x) for x in v] if isinstance(v, list) else _f32(v))
                              for k, v in item.items()})
    return out


def parse_camera(data, path) -> Camera:
    """A scene file's ``camera`` block (a dict) as :class:`~relightjax.camera.Camera`, checked as
    :func:`load_scene` checks it (:class:`~relightjax.errors.SceneError` naming ``path`` and the key)."""
    return _parse_camera(_Ctx(os.fspath(path)), data)


def load_lighting(path) -> Lighting:
    """Read a lighting file (the ``lighting`` block alone, at the top level)."""
    path = os.fspath(path)
    return parse_lighting(_load_yaml(path), path, key_prefix="")


def save_lighting(lighting: Lighting, path) -> None:
    """Write ``lighting`` as a lighting file, atomically; raises SceneError (writing nothing) if
    the lighting could not be read back (e.g. NaN or negative irradiance)."""
    path = os.fspath(path)
    d = lighting_to_yaml_dict(lighting)
    parse_lighting(d, path, key_prefix="")  # never write a file that load_lighting rejects
    text = yaml.safe_dump(d, sort_keys=False, default_flow_style=None)
    with atomic_path(path) as tmp:
        with open(tmp, "x", encoding="utf-8") as fh:
            fh.write(text)


# ----------------------------------------------------------------------------- scene
def _parse_camera(ctx: _Ctx, value) -> Camera:
    d = ctx.mapping(value, "camera")
    ctx.keys(d, _CAMERA_KEYS, ("width", "height", "K", "world_to_camera"), "camera")
    width = ctx.integer(d["width"], "camera.width")
    height = ctx.integer(d["height"], "camera.height")
    K = ctx.matrix(d["K"], 3, 3, "camera.K")
    # Camera.project reads only fx, skew, cx, fy, cy: anything else would be silently ignored
    if K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        ctx.fail("camera.K", "expected an OpenCV intrinsics matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        ctx.fail("camera.K", f"expected positive focal lengths fx, fy, got {K[0, 0]:g}, {K[1, 1]:g}")
    M = ctx.matrix(d["world_to_camera"], 4, 4, "camera.world_to_camera")
    if not np.allclose(M[3], [0, 0, 0, 1], rtol=0, atol=1e-12):
        ctx.fail("camera.world_to_camera", f"expected the last row [0, 0, 0, 1], got {M[3].tolist()}")
    R = M[:3, :3]
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries: err = inf, reported below
        err = float(np.max(np.abs(R @ R.T - np.eye(3))))
    if not err <= _ROT_TOL:  # NaN-safe (inf - inf in the product of huge entries)
        ctx.fail("camera.world_to_camera", f"expected an orthonormal rotation in the upper-left 3x3 "
                 f"(|R R^T - I| = {err:.2g} > {_ROT_TOL:g}); it is not orthonormalised for you")
    if np.linalg.det(R) < 0:
        ctx.fail("camera.world_to_camera", "expected a rotation, got a reflection (det R = -1)")
    dist = parse_distortion(ctx, d.get("dist"), "camera.dist")
    try:
        return Camera.from_world_to_camera(K, M, width, height, dist)
    except SceneError as exc:
        ctx.fail(exc.key or "camera", exc.detail)


def parse_distortion(ctx: _Ctx, value, key: str) -> np.ndarray:
    """OpenCV distortion coefficients ``[k1, k2, p1, p2, k3, ...]`` (4, 5, 8 or 12 of them, what
    :class:`~relightjax.camera.Camera` supports) as ``(n,) float64``; ``None`` or ``[]``: none."""
    if value is None:
        return np.zeros(0)
    n = len(value) if isinstance(value, (list, tuple)) else -1
    if n not in _DIST_SIZES:
        ctx.fail(key, f"expected a list of 4, 5, 8 or 12 OpenCV distortion coefficients "
                 f"[k1, k2, p1, p2, k3, ...], got {_desc(value)}")
    return ctx.vector(value, n, key, "(OpenCV distortion coefficients)") if n else np.zeros(0)


def _parse_capture(ctx: _Ctx, value) -> dict:
    """The optional ``capture`` block: ``time`` (ISO 8601 with a zone, e.g. ``2024-06-21T12:00:00Z``),
    ``latitude``/``longitude`` (degrees, north/east positive), ``altitude`` (metres), the world's
    ``north`` and ``up`` vectors, ``sun_std_deg`` (0: the sun is fixed at the computed direction;
    > 0: a prior of that width). Missing time/latitude/longitude are read from the photo's EXIF
    by the fit. Returns a dict of those keys (absent ones None; ``north`` [0, 1, 0] and ``up``
    [0, 0, 1] by default, ``altitude`` and ``sun_std_deg`` 0)."""
    import datetime as _dt

    c = ctx.mapping(value, "capture")
    ctx.keys(c, _CAPTURE_KEYS, (), "capture")
    out = {"time": None, "latitude": None, "longitude": None, "altitude": 0.0,
           "north": np.array([0.0, 1.0, 0.0]), "up": np.array([0.0, 0.0, 1.0]), "sun_std_deg": 0.0}
    t = c.get("time")
    if t is not None:
        if isinstance(t, _dt.datetime):  # YAML's own timestamp type
            ok = t.tzinfo is not None
        elif isinstance(t, str):
            txt = t.strip()
            try:
                t = _dt.datetime.fromisoformat(txt[:-1] + "+00:00" if txt.endswith(("Z", "z")) else txt)
            except ValueError:
                ctx.fail("capture.time", f"expected an ISO 8601 time such as 2024-06-21T12:00:00Z, got {_desc(txt)}")
            ok = t.tzinfo is not None
        else:
            ctx.fail("capture.time", f"expected an ISO 8601 time such as 2024-06-21T12:00:00Z, got {_desc(t)}")
        if not ok:
            ctx.fail("capture.time", "expected a time with a zone (UTC with a trailing Z, e.g. 2024-06-21T12:00:00Z, "
                     "or an offset such as +02:00), got one without")
        out["time"] = t
    for k, lim in (("latitude", 90.0), ("longitude", 180.0)):
        if c.get(k) is not None:
            x = ctx.number(c[k], f"capture.{k}", f"{k} in degrees")
            if abs(x) > lim:
                ctx.fail(f"capture.{k}", f"expected {k} in [-{lim:g}, {lim:g}] degrees, got {x}")
            out[k] = x
    if c.get("altitude") is not None:
        out["altitude"] = ctx.number(c["altitude"], "capture.altitude", "an altitude in metres")
    for k in ("north", "up"):
        if c.get(k) is not None:
            v = ctx.vector(c[k], 3, f"capture.{k}", "[x, y, z] (a world direction)")
            if np.linalg.norm(v) < 1e-12:
                ctx.fail(f"capture.{k}", "expected a non-zero world direction, got [0, 0, 0]")
            out[k] = v / np.linalg.norm(v)
    if abs(float(out["north"] @ out["up"])) > 0.999:
        ctx.fail("capture.north", "expected a north direction that is not parallel to up")
    if c.get("sun_std_deg") is not None:
        x = ctx.number(c["sun_std_deg"], "capture.sun_std_deg", "a width in degrees (>= 0)")
        if x < 0:
            ctx.fail("capture.sun_std_deg", f"expected a width in degrees (>= 0), got {x}")
        out["sun_std_deg"] = x
    return out


def _wrap(ctx: _Ctx, key: str, fn, *args, **kwargs):
    """Run a file loader; re-raise its SceneError under the scene file and key (naming both)."""
    try:
        return fn(*args, **kwargs)
    except SceneError as exc:
        ctx.fail(key, str(exc).rstrip("."))


def resized_scene(scene: Scene, width: int, height: int) -> Scene:
    """``scene`` seen at ``width x height``: the camera :meth:`~relightjax.camera.Camera.resized`
    (pixel edges onto pixel edges), the photo area-averaged (``cv2.INTER_AREA``: at a factor
    1/k each coarse pixel is the mean of its k x k fine pixels; bilinear when enlarging), a
    pixel invalid where any part of it was, the calibration mask where more than half of it was."""
    cal = scene.calibration
    if cal is not None and cal.mask is not None:
        cal = dataclasses.replace(cal, mask=resize_area(cal.mask, width, height) > 0.5)
    return dataclasses.replace(scene, camera=scene.camera.resized(width, height),
                               photo=resize_area(scene.photo, width, height),
                               photo_invalid=resize_area(scene.photo_invalid, width, height) > 0, calibration=cal)


def resize_area(img, width: int, height: int) -> np.ndarray:
    """``img (H, W[, C])`` resampled to ``(height, width[, C]) float32`` by area averaging
    (``cv2.INTER_AREA``; bilinear when enlarging), the photo's resampling wherever a scene
    changes resolution (its ground truths included)."""
    import cv2

    out = cv2.resize(np.ascontiguousarray(img, np.float32), (int(width), int(height)), interpolation=cv2.INTER_AREA)
    return out.reshape(int(height), int(width), *np.shape(img)[2:])


def load_scene(path) -> Scene:
    """Load and validate a scene bundle: ``path`` is a ``scene.yaml`` or a folder holding one.

    The YAML structure is validated completely before any mesh or image is read.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, "scene.yaml")
    ctx = _Ctx(path)
    d = _load_yaml(path)
    ctx.keys(d, _TOP_KEYS, ("mesh", "image", "camera"), "")
    base = os.path.dirname(os.path.abspath(path))  # paths are relative to the YAML file
    mesh_path = os.path.join(base, ctx.string(d["mesh"], "mesh", "a mesh file path"))
    image_path = os.path.join(base, ctx.string(d["image"], "image", "an image file path"))
    colorspace = None
    if d.get("image_colorspace") is not None:
        colorspace = ctx.choice(d["image_colorspace"], "image_colorspace", ("linear", "srgb"))
    camera = _parse_camera(ctx, d["camera"])
    lighting = None if d.get("lighting") is None else parse_lighting(d["lighting"], path, "lighting")
    capture = None if d.get("capture") is None else _parse_capture(ctx, d["capture"])

    calib = None
    if d.get("calibration") is not None:
        c = ctx.mapping(d["calibration"], "calibration")
        ctx.keys(c, _CALIBRATION_KEYS, (), "calibration")
        parts = c.get("parts")
        parts = [] if parts is None else parts
        if not isinstance(parts, (list, tuple)):
            ctx.fail("calibration.parts", f"expected a list of mesh part names, got {_desc(parts)}")
        parts = tuple(ctx.string(p, f"calibration.parts[{i}]", "a mesh part name")
                      for i, p in enumerate(parts))
        mask_path = None
        if c.get("mask") is not None:
            mask_path = os.path.join(base, ctx.string(c["mask"], "calibration.mask", "a mask image path"))
        if not parts and mask_path is None:
            ctx.fail("calibration", "expected 'parts' (mesh part names) and/or 'mask' (an image)")
        albedo = None
        if c.get("albedo") is not None:
            albedo = ctx.vector(c["albedo"], 3, "calibration.albedo", "[r, g, b] in [0, 1]", nonneg=True)
            if np.any(albedo > 1):
                ctx.fail("calibration.albedo",
                         f"expected a reflectance [r, g, b] in [0, 1], got {albedo.tolist()}")
        calib = (parts, mask_path, albedo)

    mesh = _wrap(ctx, "mesh", load_mesh, mesh_path)
    photo, invalid = _wrap(ctx, "image", read_image, image_path, colorspace, return_invalid=True)
    h, w = photo.shape[:2]
    if (w, h) != (camera.width, camera.height):
        orient = image_orientation(image_path)
        # the loader shows the image as displayed; say so when the file stores it rotated
        why = (f" after applying its EXIF orientation tag {orient} (stored {h}x{w})" if orient in (5, 6, 7, 8)
               else f" after applying its EXIF orientation tag {orient}" if orient != 1 else "")
        ctx.fail("image", f"the image {image_path} is {w}x{h} (width x height){why} but camera.width x "
                 f"camera.height is {camera.width}x{camera.height}")

    calibration = None
    if calib is not None:
        parts, mask_path, albedo = calib
        for i, name in enumerate(parts):
            if name not in mesh.part_names:
                close = difflib.get_close_matches(name, mesh.part_names, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                ctx.fail(f"calibration.parts[{i}]", f"the mesh {mesh_path} has no part {name!r}{hint}; "
                         f"available parts: {', '.join(mesh.part_names)}")
        mask = None
        if mask_path is not None:
            mask = _wrap(ctx, "calibration.mask", read_mask, mask_path)
            mh, mw = mask.shape
            if (mw, mh) != (camera.width, camera.height):
                ctx.fail("calibration.mask", f"the mask {mask_path} is {mw}x{mh} (width x height) but "
                         f"the camera is {camera.width}x{camera.height}")
        calibration = Calibration(parts=parts, mask=mask, albedo=albedo)

    reflectance = None
    if d.get("reflectance") is not None:
        r = ctx.mapping(d["reflectance"], "reflectance")
        reflectance = {}
        for name, v in r.items():
            key = f"reflectance.{name}"
            if not isinstance(name, str) or name not in mesh.part_names:
                close = difflib.get_close_matches(str(name), mesh.part_names, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                ctx.fail(key, f"the mesh {mesh_path} has no part {name!r}{hint}; "
                         f"available parts: {', '.join(mesh.part_names)}")
            rho = ctx.vector(v, 3, key, "[r, g, b] in [0, 1)", nonneg=True)
            if np.any(rho >= 1):
                ctx.fail(key, f"expected a reflectance [r, g, b] in [0, 1) (a surface reflecting all the light it "
                         f"receives never lets the bounces converge), got {rho.tolist()}")
            reflectance[name] = rho

    return Scene(path=path, mesh=mesh, camera=camera, photo=photo, photo_invalid=invalid,
                 lighting=lighting, calibration=calibration, mesh_path=mesh_path, image_path=image_path,
                 reflectance=reflectance, capture=capture)
