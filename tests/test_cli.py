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
                 "--sun-samples", "1", "--sky-samples", "0", "--ratio", str(tmp_path / "ratio.exr")]) == 0
    img = read_image(str(out))
    assert img.shape == (60, 80, 3) and np.all(np.isfinite(img))
    # the relit ground is the albedo 0.6 under the new lighting: albedo/pi * I_r for lit pixels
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
