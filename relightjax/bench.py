"""``relightjax bench``: bake time and per-frame relight times of a scene (measurement).

``run_bench(scene_path)`` loads a scene bundle, times :func:`relightjax.pipeline.prepare`
(geometry, G-buffer, bake of ``I_o``, Relighter build) and then three kinds of frame, each the
median over ``frames`` calls after one compile call, every call ended by
``jax.block_until_ready``:

- ``sun_moved``: every sun of the base lighting turned by ``SUN_MOVE_DEG`` (20 degrees) in
  azimuth about the camera's up axis: new shadow rays for every pixel;
- ``intensity_only``: the same lights, ambient and light colours/intensities changed (the
  Relighter reuses each light's baked unit term through ``lax.cond``: no shadow rays);
- ``point_added``: the base lighting plus a point light above the scene centre (the original
  lights are reused, the new one gets shadow rays).

The returned dict (and the ``--json`` file) has the contract keys of :data:`CONTRACT_KEYS`
(documented in ``docs/performance.md``) plus details. Helpers used by ``benchmarks/``:
:func:`scaled_scene` (the same scene at another resolution), :func:`synthetic_scene` (a ground
plus icospheres, for triangle-count sweeps) and the lighting variants.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .bake import BakeOptions
from .errors import SceneError
from .geometry import bounding_sphere
from .lights import Lighting
from .sampling import tangent_frame
from .scene import Scene
from .timing import time_calls  # noqa: F401 - re-exported: benchmarks/ import it from here

SUN_MOVE_DEG = 20.0
# keys every ``relightjax bench`` JSON has (a contract: keep the names)
CONTRACT_KEYS = ("bake_s", "frame_ms_sun_moved", "frame_ms_intensity_only", "frame_ms_point_added",
                 "width", "height", "triangles", "pixels", "jax_version", "device")


# ----------------------------------------------------------------------------------------------
# Timing and machine description
# ----------------------------------------------------------------------------------------------

def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info() -> dict:
    """``jax_version``, ``device`` (one line), ``cpu``, ``cpu_count`` and ``load_avg`` (1, 5, 15 min)."""
    d = jax.devices()[0]
    kind = getattr(d, "device_kind", "") or ""
    device = f"{d.platform} ({kind})" if kind and kind != d.platform else d.platform
    if d.platform == "cpu":
        device += f", {os.cpu_count()} cores"
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {"jax_version": jax.__version__, "device": device, "cpu": _cpu_model(),
            "cpu_count": os.cpu_count(), "load_avg": load}


# ----------------------------------------------------------------------------------------------
# Lighting variants
# ----------------------------------------------------------------------------------------------

def camera_up(scene: Scene) -> np.ndarray:
    """The camera's up axis in world coordinates (OpenCV y points down: up = -R[1])."""
    up = -np.asarray(scene.camera.R, np.float64)[1]
    return up / np.linalg.norm(up)


def _rotate(v, axis, angle_rad) -> np.ndarray:
    v, k = np.asarray(v, np.float64), np.asarray(axis, np.float64)
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return v * c + np.cross(k, v) * s + k * np.dot(k, v) * (1 - c)


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def sun_moved(base: Lighting, up, degrees: float = SUN_MOVE_DEG) -> tuple[Lighting, float]:
    """``base`` with every sun moved by ``degrees`` (great-circle angle) in azimuth about ``up``,
    its elevation kept: the azimuth turn is ``2 asin(sin(degrees / 2) / sin(zenith angle))``.

    A sun too close to ``up`` for that (zenith angle < ``degrees / 2``) is tilted by ``degrees``
    toward the horizon instead. A lighting without suns gets one at 45 degrees elevation (the
    frame still needs shadow rays). Returns the lighting and the smallest angle (degrees) any
    sun actually moved (90 for an added sun)."""
    up = np.asarray(up, np.float64)
    up = up / np.linalg.norm(up)
    half = math.radians(degrees) / 2
    side = tangent_frame(up)[0]
    if base.num_suns == 0:
        d = (up + side) / math.sqrt(2.0)
        return Lighting(ambient=base.ambient, sun_direction=jnp.asarray(d[None], jnp.float32),
                        sun_irradiance=jnp.ones((1, 3), jnp.float32),
                        sun_angular_diameter_deg=jnp.zeros((1,), jnp.float32),
                        point_position=base.point_position, point_intensity=base.point_intensity), 90.0
    new, moved = [], []
    for d in np.asarray(base.sun_direction, np.float64):
        d = d / np.linalg.norm(d)
        sin_zen = math.sin(math.radians(_angle_deg(d, up)))
        if sin_zen > math.sin(half) + 1e-9:
            n = _rotate(d, up, 2 * math.asin(math.sin(half) / sin_zen))
        else:
            axis = np.cross(up, d)
            axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-9 else side
            n = _rotate(d, axis, 2 * half)
        n = n / np.linalg.norm(n)
        new.append(n)
        moved.append(_angle_deg(d, n))
    lit = eqx.tree_at(lambda l: l.sun_direction, base, jnp.asarray(np.array(new), jnp.float32))
    return lit, float(min(moved))


def intensity_only(base: Lighting) -> Lighting:
    """``base`` with the same light positions/directions (bit for bit) but other colours and
    intensities: ambient x (0.7, 0.8, 1.1), suns x (1.3, 1.1, 0.8), points x 0.6."""
    amb = base.ambient * jnp.asarray([0.7, 0.8, 1.1], jnp.float32)
    sun = base.sun_irradiance * jnp.asarray([1.3, 1.1, 0.8], jnp.float32)
    pts = base.point_intensity * jnp.float32(0.6)
    return eqx.tree_at(lambda l: (l.ambient, l.sun_irradiance, l.point_intensity), base, (amb, sun, pts))


def point_added(base: Lighting, scene: Scene) -> Lighting:
    """``base`` plus a point light above the centre of the mesh's bounding box, at 0.6 of the
    bounding radius along the camera's up axis, bright enough to matter (``E r^2`` with ``E`` the
    mean sun irradiance, or 1, at ``r`` = that height)."""
    centre, radius = bounding_sphere(scene.mesh.vertices)
    h = 0.6 * radius
    pos = centre + h * camera_up(scene)
    E = float(np.mean(np.asarray(base.sun_irradiance))) if base.num_suns else 1.0
    inten = np.full(3, E * h * h, np.float32)
    return Lighting(ambient=base.ambient, sun_direction=base.sun_direction, sun_irradiance=base.sun_irradiance,
                    sun_angular_diameter_deg=base.sun_angular_diameter_deg,
                    point_position=jnp.concatenate([base.point_position, jnp.asarray(pos[None], jnp.float32)]),
                    point_intensity=jnp.concatenate([base.point_intensity, jnp.asarray(inten[None])]))


# ----------------------------------------------------------------------------------------------
# Scenes for the benchmarks
# ----------------------------------------------------------------------------------------------

def scaled_scene(scene: Scene, megapixels: float, even: bool = True) -> Scene:
    """The same scene seen by the same camera at about ``megapixels`` MP (aspect ratio kept):
    :func:`relightjax.scene.resized_scene`. ``even``: round width and height to even numbers, as
    camera sensors do (an odd pixel count makes XLA:CPU's shadow test 5-10x slower:
    ``docs/performance.md``)."""
    from .scene import resized_scene

    if not (megapixels > 0 and math.isfinite(megapixels)):
        raise SceneError(f"expected a positive size in megapixels, got {megapixels!r}", key="--scale-mp")
    cam = scene.camera
    s = math.sqrt(megapixels * 1e6 / (cam.width * cam.height))
    q = 2 if even else 1
    W, H = max(q, q * round(cam.width * s / q)), max(q, q * round(cam.height * s / q))
    return resized_scene(scene, W, H)


def synthetic_scene(n_spheres: int, subdivisions: int, width: int = 640, height: int = 480) -> Scene:
    """A ground quad (2 triangles) with ``n_spheres`` flat-faceted icospheres of
    ``20 * 4**subdivisions`` triangles each resting on it in a row, seen from above at an angle
    (z up); a grey photo (timings do not depend on its values) and a sun at 50 degrees elevation
    with ambient. ``2 + n_spheres * 20 * 4**subdivisions`` triangles."""
    import trimesh

    from .camera import Camera
    from .mesh import Mesh

    V = [np.array([[-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0]], np.float64)]
    F = [np.array([[0, 1, 2], [0, 2, 3]])]
    P = [np.zeros(2, np.int32)]
    off = 4
    n = max(int(n_spheres), 0)
    for i in range(n):
        x = 0.0 if n == 1 else -2.4 + 4.8 * i / (n - 1)
        y = 0.8 * ((i % 2) - 0.5) if n > 1 else 0.0
        r = min(0.9, 2.4 / max(n, 1))
        m = trimesh.creation.icosphere(subdivisions=int(subdivisions), radius=r)
        V.append(np.asarray(m.vertices) + [x, y, r])
        F.append(np.asarray(m.faces) + off)
        P.append(np.ones(len(m.faces), np.int32))
        off += len(m.vertices)
    mesh = Mesh(np.concatenate(V), np.concatenate(F), np.concatenate(P), ("ground", "spheres"))
    eye, target, upv = np.array([0.0, -7.5, 5.0]), np.array([0.0, 0.0, 0.4]), np.array([0, 0, 1.0])
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, upv)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    f = (width / 2) / math.tan(math.radians(60) / 2)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    cam = Camera(K=K, R=R, t=-R @ eye, width=width, height=height)
    el, az = math.radians(50), math.radians(-60)
    sun_d = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
    lighting = Lighting.create(ambient=(0.5, 0.6, 0.8), suns=[(sun_d, (3.0, 2.9, 2.7), 0.53)])
    photo = np.full((height, width, 3), 0.4, np.float32)
    return Scene(path=f"<synthetic: ground + {n} icospheres, subdivision {subdivisions}>", mesh=mesh,
                 camera=cam, photo=photo, photo_invalid=np.zeros((height, width), bool), lighting=lighting)


# ----------------------------------------------------------------------------------------------
# The benchmark
# ----------------------------------------------------------------------------------------------

def bench_lightings(scene: Scene, base: Lighting) -> dict:
    """The three frame lightings: ``{"sun_moved", "intensity_only", "point_added"}`` plus
    ``sun_moved_deg``."""
    moved, deg = sun_moved(base, camera_up(scene))
    return {"sun_moved": moved, "intensity_only": intensity_only(base), "point_added": point_added(base, scene),
            "sun_moved_deg": deg}


def timed_prepare(scene: Scene, base: Lighting, options: BakeOptions = BakeOptions(), interreflection: str = "off",
                  release_programs: bool = False):
    """:func:`~relightjax.pipeline.prepare` timed (wall, ``block_until_ready`` on the whole
    Relighter). Returns ``(prepared, seconds)``."""
    from .pipeline import prepare

    t0 = time.perf_counter()
    prep = prepare(scene, original=base, options=options, interreflection=interreflection,
                   release_programs=release_programs)
    jax.block_until_ready(prep.relighter)
    return prep, time.perf_counter() - t0


def bench_scene(scene: Scene, base: Lighting | None = None, frames: int = 20,
                options: BakeOptions = BakeOptions(), cases=("sun_moved", "intensity_only", "point_added"),
                interreflection: str = "off", release_programs: bool = False) -> dict:
    """:func:`run_bench` on a loaded (or synthetic, or rescaled) :class:`Scene`; returns the
    result dict and keeps the prepared pipeline under the key ``"_prepared"``.
    ``interreflection``: the mode of :func:`~relightjax.pipeline.prepare` (``off``: the paper's
    direct model, what the peer benchmarks compare); ``release_programs``: its option of that
    name (the command line's ``bench`` sets it, as ``relight`` does)."""
    base = base if base is not None else scene.lighting
    if base is None:
        raise SceneError("the scene has no 'lighting' block and no --lighting was given: the benchmark needs "
                         "a base lighting to bake", path=scene.path, key="lighting")
    if int(frames) < 1:
        raise SceneError(f"expected at least 1 frame, got {frames}", key="--frames")
    prep, bake_s = timed_prepare(scene, base, options, interreflection, release_programs)
    H, W = prep.gbuffer.shape
    out = {"bake_s": bake_s, "width": int(W), "height": int(H), "triangles": int(scene.mesh.num_triangles),
           "pixels": int(W * H), "valid_pixels": int(np.asarray(prep.gbuffer.valid).sum()),
           **machine_info(), "frames": int(frames), "scene": scene.path,
           "base_suns": base.num_suns, "base_points": base.num_points,
           "bake_sun_samples": options.sun_samples, "bake_sky_samples": options.sky_samples,
           "interreflection_mode": interreflection, "interreflection_on": bool(prep.interreflection.get("on", False))}
    if prep.interreflection.get("on"):
        ir = prep.interreflection
        out["transport"] = {k: ir[k] for k in ("patches", "samples", "gather_points", "gather_rays", "rays",
                                               "indirect_share", "timings") if k in ir}
    lights = bench_lightings(scene, base)
    out["sun_moved_deg"] = lights["sun_moved_deg"]
    r = prep.relighter
    details = {}
    for case in cases:
        lit = lights[case]
        details[case] = time_calls(lambda: r(lit), frames)
        out[f"frame_ms_{case}"] = details[case]["median_ms"]
    out["details"] = details
    out["_prepared"] = prep
    out["_lightings"] = lights
    return out


def public(result: dict) -> dict:
    """The JSON-serialisable part of a result (keys not starting with ``_``)."""
    return {k: v for k, v in result.items() if not k.startswith("_")}


def run_bench(scene_path, lighting_path=None, frames: int = 20, *, options: BakeOptions = BakeOptions(),
              scale_mp: float | None = None, json_path=None, interreflection: str = "off",
              release_programs: bool = False) -> dict:
    """Benchmark the scene bundle at ``scene_path`` (see the module docstring).

    ``lighting_path``: the base lighting (default: the scene's own ``lighting``); ``scale_mp``:
    rerun at about that many megapixels (:func:`scaled_scene`); ``json_path``: also write the
    result there (atomically); ``interreflection``: ``off``/``on``/``auto``, or ``both``: the
    top level is ``off`` and ``result["interreflection"]`` the same benchmark with ``on``, in
    the same run; ``release_programs``: :func:`~relightjax.pipeline.prepare`'s option (the
    command line sets it). Returns a JSON-serialisable dict with :data:`CONTRACT_KEYS`.
    """
    from .scene import load_lighting, load_scene

    if int(frames) < 1:
        raise SceneError(f"expected at least 1 frame, got {frames}", key="--frames")
    if json_path is not None:
        _check_json_path(json_path)
    t0 = time.perf_counter()
    scene = load_scene(scene_path)
    base = load_lighting(lighting_path) if lighting_path is not None else None
    load_s = time.perf_counter() - t0
    if scale_mp is not None:
        scene = scaled_scene(scene, scale_mp)
    if interreflection not in ("off", "on", "auto", "both"):
        raise SceneError(f"expected off, on, auto or both, got {interreflection!r}", key="--interreflection")
    res = public(bench_scene(scene, base, frames, options, interreflection="off" if interreflection == "both"
                             else interreflection, release_programs=release_programs))
    if interreflection == "both":
        on = public(bench_scene(scene, base, frames, options, interreflection="on", release_programs=release_programs))
        res["interreflection"] = {k: on[k] for k in on if k.startswith(("frame_ms_", "bake_s", "transport",
                                                                         "details"))}
    res["load_s"] = load_s
    res["lighting"] = os.fspath(lighting_path) if lighting_path is not None else "scene"
    if json_path is not None:
        write_json(json_path, res)
    return res


def _check_json_path(path) -> None:
    folder = os.path.dirname(os.path.abspath(os.fspath(path)))
    if not os.path.isdir(folder):
        raise SceneError(f"the output folder {folder!r} does not exist", key="--json")
    if os.path.isdir(path):
        raise SceneError(f"{os.fspath(path)!r} is a folder, expected a JSON file name", key="--json")


def write_json(path, data: dict) -> None:
    """Write ``data`` as indented JSON, atomically."""
    from .io import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(data, f, indent=2)
        f.write("\n")


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------

def run_bench_cli(args) -> int:
    if args.sun_samples < 1:
        raise SceneError(f"expected a count >= 1, got {args.sun_samples}", key="--sun-samples")
    if args.scale_mp is not None and not (args.scale_mp > 0 and math.isfinite(args.scale_mp)):
        raise SceneError(f"expected a positive size in megapixels, got {args.scale_mp}", key="--scale-mp")
    res = run_bench(args.scene, args.lighting, args.frames, options=BakeOptions(sun_samples=args.sun_samples),
                    scale_mp=args.scale_mp, json_path=args.json, interreflection=args.interreflection,
                    release_programs=True)
    print(f"{res['width']}x{res['height']} ({res['pixels'] / 1e6:.2f} MP), {res['triangles']} triangles, "
          f"{res['device']}, jax {res['jax_version']}, load {res['load_avg']}")
    print(f"  bake (geometry + G-buffer + bake + Relighter): {res['bake_s']:.2f} s")
    for case in ("sun_moved", "intensity_only", "point_added"):
        d = res["details"][case]
        print(f"  {case:15s} {d['median_ms']:9.2f} ms/frame (median of {d['n']}; min {d['min_ms']:.2f}, "
              f"compile {d['compile_s']:.2f} s)")
    if "interreflection" in res:
        on = res["interreflection"]
        print(f"  interreflection on: bake {on['bake_s']:.2f} s; "
              + ", ".join(f"{c} {on['frame_ms_' + c]:.2f} ms ({on['frame_ms_' + c] / res['frame_ms_' + c]:.2f}x off)"
                          for c in ("sun_moved", "intensity_only", "point_added")))
    if args.json:
        print(f"wrote {args.json}")
    return 0


def add_parser(subparsers) -> None:
    """Register ``relightjax bench`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser("bench", help="time the bake and per-frame relighting of a scene (a "
                              "summary; --json also writes a JSON report)")
    p.add_argument("scene", help="scene.yaml")
    p.add_argument("--lighting", default=None, help="LIGHTING.yaml: the base lighting (default: the scene's own)")
    p.add_argument("--frames", type=int, default=20, help="timed frames per case, median reported (default 20)")
    p.add_argument("--json", default=None, help="also write the results as JSON to this file")
    p.add_argument("--sun-samples", type=int, default=64, help="sun-disc samples of the bake (default 64)")
    p.add_argument("--scale-mp", type=float, default=None,
                   help="rerun at about this many megapixels (camera K scaled, photo resized)")
    p.add_argument("--interreflection", choices=("both", "off", "on", "auto"), default="both",
                   help="indirect light in the benchmarked pipeline; 'both' (default) times off and on in one run")
    p.set_defaults(func=run_bench_cli)


def main(argv=None) -> int:
    """``python -m relightjax.bench SCENE.yaml ...``: the same as ``relightjax bench``."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m relightjax.bench")
    sub = ap.add_subparsers(dest="command")
    add_parser(sub)
    args = ap.parse_args(["bench", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except SceneError as e:
        print(f"relightjax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
