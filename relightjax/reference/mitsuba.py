"""Reference scene bundles rendered with Mitsuba 3 (optional dependency, imported lazily).

A :class:`SceneDescription` (named parts with albedos, a look-at camera, the original lighting and
named target lightings, all in docs/formats.md units) is written as a scene bundle by
:func:`write_bundle`: ``scene.yaml``, ``scene.glb``, ``photo.exr``/``photo.png`` (path traced,
with interreflections), ``targets/NAME.yaml`` with ``gt/NAME.exr`` (the ground truth of a
relighting to that target) and, optionally, the oracle irradiances of an all-white copy of the
scene in ``white/`` (direct light only, stored as irradiance = pi * radiance):
``direct_original.exr``, ``direct_NAME.exr`` (lights without sky) and ``sky.exr`` (sky alone at
unit ambient: the sky-visibility factor, 1 on an unoccluded surface).

The lighting, meshes and camera become Mitsuba scene-dict entries in
:mod:`relightjax.reference.mitsuba_dict` (its docstring gives the light and material mapping);
this module re-exports them.

Camera: Mitsuba's ``look_at`` frame has x = left, y = up, z = forward; OpenCV's has x right, y down,
z forward, so ``world_to_camera = diag(-1, -1, 1, 1) @ inverse(to_world)``. With ``fov_axis x`` and
``principal_point_offset_x/y = (ox, oy)`` (fractions of the film size),
``fx = fy = (W/2) / tan(fov/2)``, ``cx = W/2 - 0.5 - ox W``, ``cy = H/2 - 0.5 - oy H``
(measured with :func:`verify_camera`).
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import re
import subprocess
import sys
import time

import numpy as np
import trimesh
import yaml

from .mitsuba_dict import (  # re-exported: the scene-dict pieces callers build their own scenes from
    SUN_DISTANCE_FACTOR,
    check_lighting,
    emitters,
    mitsuba_mesh,
    sampler_name,
    sensor,
)


@dataclasses.dataclass(frozen=True)
class Part:
    """A named mesh part. ``albedo``: an RGB triple, or an ``H W 3`` float linear texture looked up
    with the mesh's UVs (``mesh.visual.uv``, trimesh convention: ``v = 0`` is the bottom row)."""

    name: str
    mesh: trimesh.Trimesh
    albedo: tuple | np.ndarray


@dataclasses.dataclass(frozen=True)
class LookAtCamera:
    """Pinhole camera at ``origin`` looking at ``target``; ``fov_deg`` is horizontal.
    ``principal_offset`` moves the principal point by that fraction of the image size (Mitsuba's
    ``principal_point_offset_x/y``)."""

    origin: tuple
    target: tuple
    up: tuple
    fov_deg: float
    width: int
    height: int
    principal_offset: tuple = (0.0, 0.0)

    def K(self) -> np.ndarray:
        """OpenCV intrinsics ``(3, 3)`` float64."""
        f = (self.width / 2) / np.tan(np.radians(self.fov_deg) / 2)
        ox, oy = self.principal_offset
        cx = self.width / 2 - 0.5 - ox * self.width
        cy = self.height / 2 - 0.5 - oy * self.height
        return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]], np.float64)

    def world_to_camera(self) -> np.ndarray:
        """OpenCV ``(4, 4)`` float64 world-to-camera matrix (x right, y down, z forward)."""
        o = np.asarray(self.origin, np.float64)
        d = np.asarray(self.target, np.float64) - o
        d /= np.linalg.norm(d)
        left = np.cross(np.asarray(self.up, np.float64), d)  # Mitsuba's look_at construction
        left /= np.linalg.norm(left)
        up = np.cross(d, left)
        R = np.stack([-left, -up, d])
        M = np.eye(4)
        M[:3, :3] = R
        M[:3, 3] = -R @ o
        return M


@dataclasses.dataclass(frozen=True)
class SceneDescription:
    """Everything :func:`write_bundle` needs. Lightings are docs/formats.md lighting dicts."""

    parts: list
    camera: LookAtCamera
    original: dict
    targets: dict = dataclasses.field(default_factory=dict)
    calibration: dict | None = None


def sun(direction, irradiance, angular_diameter_deg: float = 0.53) -> dict:
    """A docs/formats.md sun light dict (``direction`` from the scene toward the sun)."""
    return {"type": "sun", "direction": list(direction), "irradiance": list(irradiance),
            "angular_diameter_deg": float(angular_diameter_deg)}


def point(position, intensity) -> dict:
    """A docs/formats.md point light dict (radiant ``intensity``)."""
    return {"type": "point", "position": list(position), "intensity": list(intensity)}


# ----------------------------------------------------------------------------------------------
# Variant selection
# ----------------------------------------------------------------------------------------------

_PROBE = """
import mitsuba as mi, numpy as np
mi.set_variant("llvm_ad_rgb")
s = mi.load_dict({"type": "scene", "integrator": {"type": "path"}, "sphere": {"type": "sphere"},
    "light": {"type": "constant"}, "sensor": {"type": "perspective", "to_world":
    mi.ScalarTransform4f().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
    "film": {"type": "hdrfilm", "width": 8, "height": 8}}})
assert np.isfinite(np.array(mi.render(s, spp=4))).all()
"""
_probed: dict = {}


def _llvm_candidates() -> list:
    found = glob.glob("/usr/lib/*/libLLVM.so.*") + glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*")
    version = lambda p: [int(x) for x in re.findall(r"\d+", os.path.basename(p))] or [0]
    return sorted(set(found), key=version, reverse=True)


def _llvm_works() -> bool:
    """True if ``llvm_ad_rgb`` renders. Probed in a subprocess: an unusable libLLVM aborts the
    process ("LLVM ERROR: Cannot select ... fminimum" with LLVM 15), it cannot be caught. When
    ``DRJIT_LIBLLVM_PATH`` is unset, the installed libLLVMs are tried newest first."""
    if "llvm" in _probed:
        return _probed["llvm"]
    paths = [os.environ["DRJIT_LIBLLVM_PATH"]] if "DRJIT_LIBLLVM_PATH" in os.environ else _llvm_candidates()
    ok = False
    for path in paths:
        env = dict(os.environ, DRJIT_LIBLLVM_PATH=path)
        r = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=300)
        if r.returncode == 0:
            os.environ["DRJIT_LIBLLVM_PATH"] = path
            ok = True
            break
    _probed["llvm"] = ok
    return ok


def pick_variant(variant: str | None = None) -> str:
    """Set and return the Mitsuba variant: ``variant`` if given, else ``llvm_ad_rgb`` when it
    works here, else ``scalar_rgb``."""
    if variant is None:
        variant = "llvm_ad_rgb" if _llvm_works() else "scalar_rgb"
    elif variant.startswith("llvm") and "DRJIT_LIBLLVM_PATH" not in os.environ:
        _llvm_works()  # sets DRJIT_LIBLLVM_PATH to a working libLLVM when there is one
    import mitsuba as mi

    mi.set_variant(variant)
    return variant


def render(desc: SceneDescription, lighting: dict, *, spp: int = 64, integrator: str = "path",
           max_depth: int = 6, seed: int = 0, white: bool = False, ambient: bool = True,
           lights: bool = True, variant: str | None = None) -> np.ndarray:
    """Render ``desc`` under ``lighting``; returns the ``H W 3`` float32 linear image (pixel values).

    ``integrator``: ``path`` (``max_depth``, interreflections) or ``direct``; ``white`` replaces
    every albedo by 1; ``ambient`` / ``lights`` switch the sky and the other lights on or off.
    """
    import mitsuba as mi

    pick_variant(variant)
    lighting = check_lighting(lighting)
    integ = {"type": "path", "max_depth": int(max_depth)} if integrator == "path" else {"type": integrator}
    scene = {"type": "scene", "integrator": integ, "sensor": sensor(desc.camera, spp, seed=seed)}
    for i, part in enumerate(desc.parts):
        scene[f"part{i}"] = mitsuba_mesh(part, white)
    scene.update(emitters(lighting, desc, ambient, lights))
    img = mi.render(mi.load_dict(scene), spp=int(spp), seed=int(seed))
    return np.array(img, np.float32)[..., :3]


def render_positions(desc: SceneDescription, *, spp: int = 1, seed: int = 0, variant: str | None = None):
    """World position of the surface seen at each pixel (Mitsuba's ``aov`` integrator).

    Returns ``(position (H, W, 3) float32, hit (H, W) bool)``; at 1 spp each pixel's position is
    one random point of its square (box filter), another one for each ``seed``."""
    import mitsuba as mi

    pick_variant(variant)
    scene = {"type": "scene", "integrator": {"type": "aov", "aovs": "dd.y:depth,pos:position"},
             "sensor": sensor(desc.camera, spp, sampler="independent")}
    for i, part in enumerate(desc.parts):
        scene[f"part{i}"] = mitsuba_mesh(part, white=True)
    img = np.array(mi.render(mi.load_dict(scene), spp=int(spp), seed=int(seed)), np.float32)
    return img[..., 1:4], img[..., 0] > 0


def verify_camera(desc: SceneDescription, *, spp: int = 1, variant: str | None = None,
                  details: bool = False, check: bool = False):
    """Median distance (pixels) from each pixel centre to the OpenCV projection
    (``cv2.projectPoints`` with :meth:`LookAtCamera.K` and ``world_to_camera``) of the world point
    Mitsuba sees there (:func:`render_positions`).

    At 1 spp that point is uniform within the pixel, so a right camera gives a median of
    ``sqrt(1 / (2 pi)) = 0.40`` px and a mean signed offset of 0 (+- 0.29 / sqrt(pixels)). The
    median alone is a weak test (a 0.3 px slip still gives 0.45 px); the offset is the sharp one.
    ``details=True`` returns a dict (median, 99th percentile, mean offset ``[dx, dy]``, pixels);
    ``check=True`` raises ``AssertionError`` unless the median is < 0.5 px and both offsets < 0.05 px.
    """
    import cv2

    pos, hit = render_positions(desc, spp=spp, variant=variant)
    M = desc.camera.world_to_camera()
    rvec = cv2.Rodrigues(M[:3, :3])[0]
    P = pos[hit].astype(np.float64)
    proj = cv2.projectPoints(P, rvec, M[:3, 3], desc.camera.K(), None)[0][:, 0]
    yy, xx = np.nonzero(hit)
    d = proj - np.stack([xx, yy], 1)
    err = np.linalg.norm(d, axis=1)
    out = {"median_px": float(np.median(err)), "p99_px": float(np.percentile(err, 99)),
           "mean_offset_px": [float(x) for x in d.mean(0)], "pixels": int(hit.sum()), "spp": spp}
    if check and not (out["median_px"] < 0.5 and max(map(abs, out["mean_offset_px"])) < 0.05):
        raise AssertionError(f"the OpenCV camera does not match Mitsuba's: {out}")
    return out if details else out["median_px"]


# ----------------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------------

def write_exr(path, img, half: bool = False) -> None:
    """Write ``H W 3`` linear RGB as EXR (float32, or half with ``half=True``; zip compression)."""
    import OpenImageIO as oiio

    img = np.ascontiguousarray(np.asarray(img, np.float32)[..., :3])
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], 3, "half" if half else "float")
    spec.channelnames = ("R", "G", "B")
    spec.attribute("compression", "zip")
    out = oiio.ImageOutput.create(os.fspath(path))
    if out is None or not out.open(os.fspath(path), spec) or not out.write_image(img) or not out.close():
        raise OSError(f"could not write {path}: {oiio.geterror()}")


def write_png_srgb(path, img) -> None:
    """Write ``H W 3`` linear RGB as an 8-bit sRGB PNG (values clipped to [0, 1])."""
    import colour
    import OpenImageIO as oiio

    enc = colour.cctf_encoding(np.clip(np.asarray(img, np.float64), 0.0, 1.0), function="sRGB")
    u8 = np.ascontiguousarray(np.round(enc * 255).astype(np.uint8))
    out = oiio.ImageOutput.create(os.fspath(path))
    spec = oiio.ImageSpec(u8.shape[1], u8.shape[0], 3, "uint8")
    spec.attribute("png:compressionLevel", 9)
    if out is None or not out.open(os.fspath(path), spec) or not out.write_image(u8) or not out.close():
        raise OSError(f"could not write {path}: {oiio.geterror()}")


def write_glb(parts, path) -> None:
    """All parts as separately named geometries (geometry and node named after the part; no
    materials, the albedo lives in the photo) and check that trimesh reads them back."""
    scene = trimesh.Scene()
    for p in parts:
        m = trimesh.Trimesh(np.asarray(p.mesh.vertices), np.asarray(p.mesh.faces), process=False)
        scene.add_geometry(m, geom_name=p.name, node_name=p.name)
    scene.export(os.fspath(path), file_type="glb")
    check_glb(path, parts)


def check_glb(path, parts, atol: float = 1e-5) -> None:
    """Raise unless ``trimesh.load_scene(path, process=False)`` gives every part by name with the
    same vertices (after baking its node transform) and faces."""
    scene = trimesh.load_scene(os.fspath(path), process=False)
    for p in parts:
        if p.name not in scene.geometry:
            raise AssertionError(f"{path}: part {p.name!r} missing (got {sorted(scene.geometry)})")
        nodes = scene.graph.geometry_nodes.get(p.name, [])
        if len(nodes) != 1:
            raise AssertionError(f"{path}: part {p.name!r} is instanced {len(nodes)} times")
        T = scene.graph[nodes[0]][0]
        g = scene.geometry[p.name]
        V = trimesh.transform_points(np.asarray(g.vertices), T)
        scale = max(1.0, float(np.abs(np.asarray(p.mesh.vertices)).max()))
        if V.shape != p.mesh.vertices.shape or not np.allclose(V, p.mesh.vertices, atol=atol * scale):
            raise AssertionError(f"{path}: part {p.name!r} vertices changed on the round trip")
        if not np.array_equal(np.asarray(g.faces), np.asarray(p.mesh.faces)):
            raise AssertionError(f"{path}: part {p.name!r} faces changed on the round trip")


def _yaml(path, data) -> None:
    with open(path, "w") as f:
        yaml.safe_dump(data, f, sort_keys=False, default_flow_style=None)


def write_bundle(desc: SceneDescription, out_dir, *, spp: int = 64, max_depth: int = 6,
                 seed: int = 0, white_renders: bool = True, white_spp: int | None = None,
                 gt_half: bool = False, photo_half: bool = False, image: str = "photo.exr",
                 variant: str | None = None, extra: dict | None = None, log=print) -> dict:
    """Render and write the whole bundle into ``out_dir`` (layout in the module docstring).

    ``image``: which photo ``scene.yaml`` names (``photo.exr`` or ``photo.png``); ``gt_half`` /
    ``photo_half``: ground truths / photo as half-float EXR (relative precision 2^-11, to keep
    a bundle small); ``white_renders``: write ``white/``; ``extra``: more entries
    for ``reference.json``. Returns the ``reference.json`` content.
    """
    import mitsuba as mi

    variant = pick_variant(variant)
    white_spp = spp if white_spp is None else white_spp
    original = check_lighting(desc.original, "original")
    targets = {k: check_lighting(v, f"targets.{k}") for k, v in desc.targets.items()}
    os.makedirs(out_dir, exist_ok=True)
    times = {}

    def timed(name, **kw):
        t0 = time.perf_counter()
        img = render(desc, variant=variant, seed=seed, max_depth=max_depth, **kw)
        times[name] = round(time.perf_counter() - t0, 3)
        if log:
            log(f"  {name}: {times[name]:.1f} s")
        return img

    write_glb(desc.parts, os.path.join(out_dir, "scene.glb"))
    photo = timed("photo", lighting=original, spp=spp)
    write_exr(os.path.join(out_dir, "photo.exr"), photo, half=photo_half)
    write_png_srgb(os.path.join(out_dir, "photo.png"), photo)
    cam = desc.camera
    scene_yaml = {
        "mesh": "scene.glb", "image": image,
        "camera": {"width": int(cam.width), "height": int(cam.height),
                   "K": cam.K().tolist(), "world_to_camera": cam.world_to_camera().tolist()},
        "lighting": original,
    }
    if desc.calibration is not None:
        scene_yaml["calibration"] = desc.calibration
    _yaml(os.path.join(out_dir, "scene.yaml"), scene_yaml)

    os.makedirs(os.path.join(out_dir, "targets"), exist_ok=True)
    for name, lighting in targets.items():
        _yaml(os.path.join(out_dir, "targets", f"{name}.yaml"), lighting)
        write_exr(os.path.join(out_dir, "gt", f"{name}.exr"),
                  timed(f"gt/{name}", lighting=lighting, spp=spp), half=gt_half)

    if white_renders:
        wdir = os.path.join(out_dir, "white")
        for name, lighting in {"original": original, **targets}.items():
            img = timed(f"white/direct_{name}", lighting=lighting, spp=white_spp, integrator="direct",
                        white=True, ambient=False)
            write_exr(os.path.join(wdir, f"direct_{name}.exr"), np.pi * img)
        unit_sky = {"ambient": [1.0, 1.0, 1.0], "lights": []}
        sky = timed("white/sky", lighting=unit_sky, spp=white_spp, integrator="direct", white=True)
        write_exr(os.path.join(wdir, "sky.exr"), np.pi * sky)

    info = {
        "renderer": f"mitsuba {mi.__version__}", "variant": variant,
        "resolution": [int(cam.width), int(cam.height)], "spp": int(spp), "seed": int(seed),
        "integrator": {"photo_and_gt": f"path, max_depth {max_depth}",
                       "white": f"direct, {white_spp} spp" if white_renders else None},
        "pixel_filter": "box", "sampler": sampler_name(spp),
        "sun_model": (f"angular_diameter_deg > 0: emissive sphere at {SUN_DISTANCE_FACTOR:g} x scene size "
                      "with radiance E / (pi sin^2(half angle)); 0: directional emitter"),
        "ambient_model": "constant emitter, radiance ambient / pi",
        "photo": {"exr": "half" if photo_half else "float32",
                  "png": "8-bit sRGB (colour.cctf_encoding), clipped to [0, 1]"},
        "gt_format": "half" if gt_half else "float32",
        "white": ("irradiance = pi * radiance of an albedo-1 copy, direct light only; direct_*: the "
                  "lights without sky; sky: the sky alone at unit ambient") if white_renders else None,
        "targets": list(targets), "render_seconds": times,
    }
    info.update(extra or {})
    with open(os.path.join(out_dir, "reference.json"), "w") as f:
        json.dump(info, f, indent=2)
    return info
