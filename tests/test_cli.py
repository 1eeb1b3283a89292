"""The CLI: a relight end to end, and bad input -> one sentence, exit 2, no traceback, no file."""

import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

from relightjax.bake import BakeOptions, bake
from relightjax.cli import main
from relightjax.geometry import prepare_geometry
from relightjax.io import read_image, write_image
from relightjax.lights import Lighting
from relightjax.raster import rasterize
from scenes import box_on_plane, look_at_camera

LIGHT_O = {"ambient": [0.5, 0.6, 0.8],
           "lights": [{"type": "sun", "direction": [0.8, 0.4, 1.0], "irradiance": [3.0, 2.8, 2.5]}]}
LIGHT_N = {"ambient": [0.3, 0.3, 0.3],
           "lights": [{"type": "sun", "direction": [-0.7, 0.3, 0.6], "irradiance": [2.0, 2.0, 1.5]},
                      {"type": "point", "position": [0.0, -1.5, 1.0], "intensity": [3.0, 3.0, 3.0]}]}


def write_obj(path, V, F, P, names):
    with open(path, "w") as f:
        for v in V:
            f.write(f"v {v[0]} {v[1]} {v[2]}\n")
        for p, name in enumerate(names):
            f.write(f"o {name}\n")
            for tri in F[P == p]:
                f.write("f " + " ".join(str(i + 1) for i in tri) + "\n")


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    d = tmp_path_factory.mktemp("bundle")
    V, F, P = box_on_plane()
    write_obj(d / "scene.obj", V, F, P, ["ground", "box"])
    cam = look_at_camera([6, -5, 4], [0, 0, 0.3], 80, 60, 75.0)
    geom = prepare_geometry(V, F, P)
    gb = rasterize(geom, cam)
    lo = Lighting.create(ambient=LIGHT_O["ambient"], suns=[(LIGHT_O["lights"][0]["direction"],
                                                            LIGHT_O["lights"][0]["irradiance"])])
    I = np.asarray(bake(gb, geom, lo, BakeOptions(sun_samples=1)).irradiance)
    photo = np.where(np.asarray(gb.valid)[..., None], 0.6 / np.pi * I, 0.3).astype(np.float32)
    write_image(str(d / "photo.exr"), photo)
    scene = {"mesh": "scene.obj", "image": "photo.exr",
             "camera": {"width": 80, "height": 60, "K": cam.K.tolist(), "world_to_camera": cam.world_to_camera.tolist()},
             "lighting": LIGHT_O}
    (d / "scene.yaml").write_text(yaml.safe_dump(scene))
    nolight = dict(scene)
    del nolight["lighting"]
    (d / "nolight.yaml").write_text(yaml.safe_dump(nolight))
    (d / "target.yaml").write_text(yaml.safe_dump(LIGHT_N))
    (d / "typo.yaml").write_text(yaml.safe_dump({"ambeint": [1, 1, 1], "lights": []}))
    (d / "badvec.yaml").write_text(yaml.safe_dump({"ambient": [1, 1], "lights": []}))
    return d


def test_relight_end_to_end_exr_and_png(bundle, tmp_path):
    out = tmp_path / "relit.exr"
    assert main(["relight", str(bundle / "scene.yaml"), str(bundle / "target.yaml"), "-o", str(out),
                 "--sun-samples", "1", "--sky-samples", "0", "--interreflection", "off",
                 "--ratio", str(tmp_path / "ratio.exr")]) == 0
    img = read_image(str(out))
    assert img.shape == (60, 80, 3) and np.all(np.isfinite(img))
    # the relit scene is the albedo 0.6 under the new lighting: albedo/pi * I_r, with I_r baked
    # here independently of the CLI (pixel centres, hard shadows)
    V, F, P = box_on_plane()
    cam = look_at_camera([6, -5, 4], [0, 0, 0.3], 80, 60, 75.0)
    geom = prepare_geometry(V, F, P)
    gb = rasterize(geom, cam)
    ln = Lighting.create(ambient=LIGHT_N["ambient"],
                         suns=[(LIGHT_N["lights"][0]["direction"], LIGHT_N["lights"][0]["irradiance"])],
                         points=[(LIGHT_N["lights"][1]["position"], LIGHT_N["lights"][1]["intensity"])])
    Ir = np.asarray(bake(gb, geom, ln, BakeOptions(sun_samples=1)).irradiance)
    valid = np.asarray(gb.valid)
    want = 0.6 / np.pi * Ir[valid]
    close = np.all(np.abs(img[valid] - want) <= 1e-4 * np.maximum(want, 1e-3), -1)
    # the CLI's bake averages the original sun's shadow-edge pixels over 2x2 sub-pixels
    # (BakeOptions.footprint), the photo here was made at pixel centres: those few pixels differ
    assert close.mean() >= 0.95, close.mean()
    ratio = read_image(str(tmp_path / "ratio.exr"))
    assert ratio.max() > 1.0  # floats, not clamped
    assert main(["relight", str(bundle / "scene.yaml"), str(bundle / "target.yaml"), "-o",
                 str(tmp_path / "relit.png"), "--sky-samples", "0"]) == 0
    assert os.path.getsize(tmp_path / "relit.png") > 0


BAD = [
    (["relight", "{b}/missing.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "missing.yaml"),
    (["relight", "{b}/nolight.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "lighting"),
    (["relight", "{b}/scene.yaml", "{b}/typo.yaml", "-o", "{t}/out.exr"], "ambeint"),
    (["relight", "{b}/scene.yaml", "{b}/badvec.yaml", "-o", "{t}/out.exr"], "ambient"),
    (["relight", "{b}/scene.yaml", "{b}/target.yaml", "-o", "{t}/out.bmpx"], "-o"),
    (["relight", "{b}/scene.yaml", "{b}/target.yaml", "-o", "{t}/nodir/out.exr"], "-o"),
    (["relight", "{b}/scene.yaml", "{b}/target.yaml", "-o", "{t}/out.exr", "--sun-samples", "0"], "--sun-samples"),
]


@pytest.mark.parametrize("argv,needle", BAD)
def test_bad_input_one_sentence_exit_2_no_output(bundle, tmp_path, argv, needle):
    argv = [a.format(b=bundle, t=tmp_path) for a in argv]
    p = subprocess.run([sys.executable, "-m", "relightjax.cli", *argv], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr and needle in lines[0]
    assert not any(f.name.startswith("out") or f.name.startswith(".out") for f in tmp_path.iterdir())


# ----------------------------------------------------------------------------- issue 6 additions
@pytest.fixture(scope="module")
def bad_bundle(bundle, tmp_path_factory):
    """The bundle plus broken files, each named by a scene or lighting file of its own."""
    import shutil

    import trimesh

    d = tmp_path_factory.mktemp("bad")
    for f in bundle.iterdir():
        shutil.copy(f, d / f.name)
    scene = yaml.safe_load((bundle / "scene.yaml").read_text())

    def variant(name, **changes):
        s = yaml.safe_load(yaml.safe_dump(scene))
        for k, v in changes.items():
            node, keys = s, k.split(".")
            for kk in keys[:-1]:
                node = node[kk]
            node[keys[-1]] = v
        (d / name).write_text(yaml.safe_dump(s))

    V, F, _ = box_on_plane()
    glb = d / "scene.glb"
    trimesh.Trimesh(V, F, process=False).export(str(glb))
    data = glb.read_bytes()
    (d / "cut.glb").write_bytes(data[: len(data) // 2])
    (d / "nofaces.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    write_image(str(d / "good.png"), np.full((60, 80, 3), 0.5, np.float32))
    for ext in ("png", "jpg"):
        write_image(str(d / f"photo.{ext}"), np.random.default_rng(0).random((60, 80, 3)))
        raw = (d / f"photo.{ext}").read_bytes()
        (d / f"cut.{ext}").write_bytes(raw[: len(raw) // 2])
    variant("no_mesh.yaml", mesh="missing.obj")
    variant("no_image.yaml", image="missing.exr")
    variant("cut_png.yaml", image="cut.png")
    variant("cut_jpg.yaml", image="cut.jpg")
    variant("cut_glb.yaml", mesh="cut.glb")
    variant("nofaces.yaml", mesh="nofaces.obj")
    variant("w2c3x3.yaml", **{"camera.world_to_camera": [r[:3] for r in scene["camera"]["world_to_camera"][:3]]})
    variant("amb2.yaml", **{"lighting.ambient": [0.5, 0.6]})
    variant("typo_key.yaml", **{"camera.widht": 80})
    variant("calib.yaml", calibration={"parts": ["lid"]})
    variant("size.yaml", image="good.png", **{"camera.width": 81})
    (d / "k_nan.yaml").write_text((d / "scene.yaml").read_text().replace(scene["camera"]["K"][0][0].__repr__(), ".nan", 1))
    assert ".nan" in (d / "k_nan.yaml").read_text()
    (d / "neg.yaml").write_text(yaml.safe_dump({"ambient": [0.1, 0.1, 0.1], "lights": [
        {"type": "point", "position": [0, 0, 1], "intensity": [1.0, -2.0, 1.0]}]}))
    (d / "tag.yaml").write_text("ambient: !!python/object/apply:os.system ['echo pwned']\n")
    return d


R = ["relight", "{b}/scene.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"]
BAD_MORE = [
    ("mesh-missing", ["relight", "{b}/no_mesh.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "missing.obj"),
    ("image-missing", ["relight", "{b}/no_image.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "missing.exr"),
    ("png-truncated", ["relight", "{b}/cut_png.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "cut.png"),
    ("jpg-truncated", ["relight", "{b}/cut_jpg.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "cut.jpg"),
    ("glb-truncated", ["relight", "{b}/cut_glb.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "cut.glb"),
    ("mesh-no-faces", ["relight", "{b}/nofaces.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "no faces"),
    ("image-size", ["relight", "{b}/size.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "good.png is 80x60"),
    ("typo-key", ["relight", "{b}/typo_key.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "did you mean 'width'"),
    ("w2c-3x3", ["relight", "{b}/w2c3x3.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "camera.world_to_camera"),
    ("colour-2", ["relight", "{b}/amb2.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "lighting.ambient"),
    ("K-nan", ["relight", "{b}/k_nan.yaml", "{b}/target.yaml", "-o", "{t}/out.exr"], "camera.K"),
    ("negative-intensity", ["relight", "{b}/scene.yaml", "{b}/neg.yaml", "-o", "{t}/out.exr"], "non-negative"),
    ("yaml-tag", ["relight", "{b}/scene.yaml", "{b}/tag.yaml", "-o", "{t}/out.exr"], "tag.yaml"),
    ("out-is-folder", ["relight", "{b}/scene.yaml", "{b}/target.yaml", "-o", "{t}/outdir.exr"], "is a folder"),
    ("ratio-is-folder", R + ["--ratio", "{t}/outdir.exr"], "--ratio"),
    ("ratio-8-bit", R + ["--ratio", "{t}/out_ratio.png"], "unbounded floats"),
    ("ratio-tiff", R + ["--ratio", "{t}/out_ratio.tif"], "--ratio"),
    ("save-original-given", R + ["--save-original", "{t}/out_l.yaml"], "--original fit|crude"),
    ("save-original-ext", R + ["--original", "crude", "--save-original", "{t}/out_l.txt"], "--save-original"),
    ("fit-no-calibration", ["fit", "{b}/scene.yaml", "-o", "{t}/out.yaml"], "calibration"),
    ("fit-part-missing", ["fit", "{b}/calib.yaml", "-o", "{t}/out.yaml"], "no part 'lid'"),
    ("fit-scene-missing", ["fit", "{b}/nothere.yaml", "-o", "{t}/out.yaml"], "nothere.yaml"),
    ("fit-bad-output", ["fit", "{b}/scene.yaml", "-o", "{t}/out.txt"], "-o"),
    ("fit-out-is-folder", ["fit", "{b}/scene.yaml", "-o", "{t}/outdir.yaml"], "is a folder"),
]


def _outputs(folder):
    return sorted(f.name for f in folder.iterdir() if f.name.startswith(("out", ".out")) and not f.is_dir())


@pytest.mark.parametrize("argv,needle", [c[1:] for c in BAD_MORE], ids=[c[0] for c in BAD_MORE])
def test_more_bad_input_one_sentence_exit_2_no_output(bad_bundle, tmp_path, capfd, argv, needle):
    # in-process (the subprocess test above shows the same holds for a fresh interpreter); capfd
    # also sees what C libraries print on file descriptor 2
    (tmp_path / "outdir.exr").mkdir()
    (tmp_path / "outdir.yaml").mkdir()
    argv = [a.format(b=bad_bundle, t=tmp_path) for a in argv]
    capfd.readouterr()
    rc = main(argv)
    _, err = capfd.readouterr()
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("relightjax: error: ") and lines[0].endswith(".")
    assert "Traceback" not in err and needle in lines[0], lines[0]
    assert _outputs(tmp_path) == []
    assert not os.path.exists(tmp_path / "pwned")


def test_failed_second_output_leaves_neither(bundle, tmp_path, monkeypatch, capfd):
    # the relit image is written, then the ratio map fails: neither file (nor a temporary) remains
    import relightjax.io as rio
    from relightjax.errors import SceneError

    real = rio.write_image

    def flaky(path, img, bit_depth=None):
        if "ratio" in os.path.basename(str(path)):
            raise SceneError("disk full (simulated)", path=path)
        return real(path, img, bit_depth)

    monkeypatch.setattr(rio, "write_image", flaky)
    rc = main(["relight", str(bundle / "scene.yaml"), str(bundle / "target.yaml"), "-o", str(tmp_path / "out.exr"),
               "--ratio", str(tmp_path / "out_ratio.exr"), "--sun-samples", "1"])
    err = capfd.readouterr().err
    assert rc == 2 and "disk full" in err and "out_ratio.exr" in err, err
    assert os.listdir(tmp_path) == []


def test_fit_indirect_flag_reaches_the_estimate(tmp_path, capsys):
    import json

    from relightjax.demo import demo_scene_path
    from relightjax.scene import load_lighting

    out = tmp_path / "crude.yaml"
    assert main(["fit", demo_scene_path(), "-o", str(out), "--method", "crude", "--indirect", "none"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["indirect"] == "none" and info["method"] == "crude"
    lo = load_lighting(str(out))
    assert lo.num_suns == 1 and np.all(np.asarray(lo.ambient) > 0)
    with pytest.raises(SystemExit) as e:  # argparse: a value outside the choices is exit 2
        main(["fit", demo_scene_path(), "-o", str(out), "--indirect", "bounce"])
    assert e.value.code == 2


# ----------------------------------------------------------------------------- issue 13 / 16 additions
def _imported_after(code: str) -> set:
    """Heavy modules a fresh interpreter has imported after running ``code``."""
    probe = (f"import sys\n{code}\n"
             "heavy = ('jax', 'jaxlib', 'equinox', 'colour', 'OpenImageIO', 'trimesh', 'matplotlib', 'scipy')\n"
             "print('HEAVY:', ' '.join(sorted(m for m in sys.modules if m.split('.')[0] in heavy)))")
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    return set(p.stdout.splitlines()[-1].removeprefix("HEAVY:").split())


@pytest.mark.parametrize("argv", [["--help"], ["relight", "--help"], ["fit", "--help"], ["demo", "--help"],
                                  ["relight", "missing.yaml", "t.yaml", "-o", "x.exr"],
                                  ["relight", "s.yaml", "t.yaml", "-o", "x.png", "--ratio", "r.png"],
                                  ["fit", "missing.yaml", "-o", "nodir/L.yaml"]])
def test_help_and_input_errors_import_no_jax(argv, tmp_path):
    # `relightjax --help` and an input error answer before JAX / colour-science load (they take
    # seconds); the seconds themselves are measured outside the tests (docs/cli.md)
    code = (f"import os; os.chdir({str(tmp_path)!r})\nfrom relightjax.cli import main\n"
            f"try:\n    rc = main({argv!r})\nexcept SystemExit as e:\n    rc = e.code\nassert rc in (0, 2), rc")
    assert _imported_after(code) == set()


def test_listed_help_lines_match_each_commands_own():
    # the top-level listing names the other modules' commands without importing them
    # (cli._EXTERNAL); each line must be the help the command registers for itself
    from relightjax.cli import build_parser

    def listing(ap):
        sub = next(a for a in ap._actions if a.dest == "command")
        return {a.dest: a.help for a in sub._choices_actions}

    lazy, full = listing(build_parser("")), listing(build_parser())
    assert lazy == full and set(full) >= {"demo", "relight", "fit", "run", "bench", "calibrate", "hdr", "view"}


NODIR = [
    ("relight", ["relight", "{b}/scene.yaml", "{b}/target.yaml", "-o", "{t}/nodir/out.exr"]),
    ("fit", ["fit", "{b}/scene.yaml", "-o", "{t}/nodir/out.yaml"]),
    ("demo", ["demo", "-o", "{t}/nodir/out"]),
    ("run", ["run", os.path.join(os.path.dirname(__file__), "..", "configs", "paper_fig1.yaml"), "-o",
             "{t}/nodir/out"]),
    ("calibrate", ["calibrate", "{b}/photo.exr", "--mesh", "{b}/scene.obj", "--markers", "{b}/m.yaml", "-o",
                   "{t}/nodir/scene.yaml"]),
    ("hdr", ["hdr", "{b}/photo.exr", "{b}/photo.exr", "-o", "{t}/nodir/photo.exr"]),
]


def test_one_output_folder_rule_and_message(bundle, tmp_path, capfd):
    # relight/fit/calibrate/hdr name a file, demo/run a folder they create: the folder that holds the output
    # must exist, and each command says so in the same words
    msgs = []
    for _, argv in NODIR:
        capfd.readouterr()
        assert main([a.format(b=bundle, t=tmp_path) for a in argv]) == 2
        err = capfd.readouterr().err.strip()
        assert len(err.splitlines()) == 1, err
        msgs.append(err.replace(str(tmp_path), "T"))
    assert len(set(msgs)) == 1 and "the output folder 'T/nodir' does not exist" in msgs[0], msgs
    assert os.listdir(tmp_path) == []


def test_relight_original_crude_prints_and_saves_the_estimate(tmp_path, capsys):
    from relightjax.cli import describe_lighting
    from relightjax.demo import demo_scene_path
    from relightjax.scene import load_lighting

    root = os.path.dirname(demo_scene_path())
    saved = tmp_path / "original.yaml"
    assert main(["relight", demo_scene_path(), os.path.join(root, "targets", "sun_moved.yaml"), "-o",
                 str(tmp_path / "relit.exr"), "--original", "crude", "--save-original", str(saved),
                 "--sun-samples", "1", "--interreflection", "off"]) == 0
    out = capsys.readouterr().out
    lo = load_lighting(str(saved))
    assert lo.num_suns == 1
    # what it printed is what it saved (rounded to 4 digits in both)
    assert f"original lighting (crude): {describe_lighting(lo)}" in out, out


def test_progress_only_on_a_terminal(capsys, monkeypatch):
    # a log or a pipe gets no progress (and so no carriage returns); a terminal, or
    # RELIGHTJAX_PROGRESS=1, gets the step's line
    from relightjax import progress

    monkeypatch.delenv("RELIGHTJAX_PROGRESS", raising=False)
    with progress.step("baking"):
        pass
    with progress.Progress("targets", 2) as bar:
        bar.update(1)
        bar.update(2)
    assert capsys.readouterr().err == ""
    monkeypatch.setenv("RELIGHTJAX_PROGRESS", "1")
    with progress.step("baking"):
        pass
    with progress.Progress("targets", 2) as bar:
        bar.update(2)
    err = capsys.readouterr().err
    assert "baking" in err and "2/2" in err


@pytest.mark.parametrize("command", ["demo", "relight", "fit", "run", "bench", "calibrate", "hdr", "view"])
def test_every_command_builds_its_own_parser(command, capsys):
    # main() builds only the command it runs (and its module's siblings: calibrate and hdr)
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0 and f"usage: relightjax {command}" in capsys.readouterr().out
