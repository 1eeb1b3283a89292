"""Scene and lighting files: loading, strict validation messages, round trips, fuzzing."""

from __future__ import annotations

import dataclasses
import math
import os

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from relightjax.errors import SceneError
from relightjax.io import srgb_to_linear, write_image
from relightjax.lights import Lighting
from relightjax.scene import (lighting_to_yaml_dict, load_lighting, load_scene, parse_lighting,
                              resized_scene, save_lighting)

W, H = 8, 6
OBJ = """\
v -1 -1 0
v 1 -1 0
v 1 1 0
v -1 1 0
v 0 0 0.1
v 0.2 0 0.1
v 0 0.2 0.1
o ground
f 1 2 3 4
o card
f 5 6 7
"""
R0 = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]  # camera above, looking down -z


def valid_dict():
    return {
        "mesh": "scene.obj",
        "image": "photo.png",
        "camera": {
            "width": W,
            "height": H,
            "K": [[10.0, 0.0, 3.5], [0.0, 10.0, 2.5], [0.0, 0.0, 1.0]],
            "world_to_camera": [R0[0] + [0.0], R0[1] + [0.0], R0[2] + [5.0], [0.0, 0.0, 0.0, 1.0]],
            "dist": [0.01, 0.0, 0.0, 0.0, 0.0],
        },
        "lighting": {
            "ambient": [0.1, 0.2, 0.3],
            "lights": [
                {"type": "sun", "direction": [0.0, 0.0, 2.0], "irradiance": [3.0, 3.0, 3.0],
                 "angular_diameter_deg": 0.53},
                {"type": "point", "position": [1.0, 2.0, 3.0], "intensity": [5.0, 4.0, 3.0]},
            ],
        },
        "calibration": {"parts": ["card"], "mask": "card_mask.png", "albedo": [0.8, 0.8, 0.8]},
    }


PHOTO_CODES = (np.arange(H * W * 3).reshape(H, W, 3) * 7 % 256).astype(np.uint8)


def make_bundle(folder):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scene.obj").write_text(OBJ)
    cv2.imwrite(str(folder / "photo.png"), PHOTO_CODES[..., ::-1])
    mask = np.zeros((H, W), np.uint8)
    mask[2:4, 3:5] = 255
    cv2.imwrite(str(folder / "card_mask.png"), mask)
    cv2.imwrite(str(folder / "small_mask.png"), mask[:-1])
    return folder


def write_yaml(folder, d, name="scene.yaml"):
    p = folder / name
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


@pytest.fixture
def bundle(tmp_path):
    return make_bundle(tmp_path / "bundle")


def test_resized_scene_at_half_is_the_two_by_two_block_mean(bundle):
    # area averaging at an integer factor: each coarse pixel is its block's mean; a coarse pixel
    # is invalid if any fine one is, in the calibration mask if most of it is; pixel edges map
    # onto pixel edges, c' = (c + 0.5) / 2 - 0.5
    s = load_scene(write_yaml(bundle, valid_dict()))
    inv = np.zeros((H, W), bool)
    inv[1, 2] = True
    s = dataclasses.replace(s, photo_invalid=inv)
    r = resized_scene(s, W // 2, H // 2)

    def blocks(x):
        return np.asarray(x, np.float64).reshape(H // 2, 2, W // 2, 2, *np.shape(x)[2:]).mean((1, 3))

    np.testing.assert_allclose(r.photo, blocks(s.photo), rtol=1e-6)
    np.testing.assert_array_equal(r.photo_invalid, blocks(inv) > 0)
    assert r.photo_invalid.sum() == 1
    np.testing.assert_array_equal(r.calibration.mask, blocks(s.calibration.mask) > 0.5)
    np.testing.assert_allclose(r.camera.K[:2, 2], (s.camera.K[:2, 2] + 0.5) / 2 - 0.5, rtol=1e-12)


# ----------------------------------------------------------------------------- loading
def test_load_valid_scene(bundle):
    s = load_scene(write_yaml(bundle, valid_dict()))
    assert s.mesh.part_names == ("ground", "card") and s.mesh.num_triangles == 3
    assert (s.camera.width, s.camera.height) == (W, H)
    np.testing.assert_array_equal(s.camera.K, valid_dict()["camera"]["K"])
    np.testing.assert_array_equal(s.camera.R, R0)
    np.testing.assert_array_equal(s.camera.t, [0, 0, 5])
    np.testing.assert_array_equal(s.camera.dist, [0.01, 0, 0, 0, 0])
    assert s.photo.shape == (H, W, 3) and s.photo.dtype == np.float32
    np.testing.assert_allclose(s.photo, srgb_to_linear(PHOTO_CODES / 255.0), atol=1e-6)
    assert s.photo_invalid.shape == (H, W) and not s.photo_invalid.any()
    L = s.lighting
    assert L.num_suns == 1 and L.num_points == 1
    np.testing.assert_allclose(L.ambient, [0.1, 0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(L.sun_direction, [[0, 0, 1]])  # normalised
    np.testing.assert_allclose(L.sun_angular_diameter_deg, [0.53], rtol=1e-6)
    np.testing.assert_allclose(L.point_intensity, [[5, 4, 3]])
    c = s.calibration
    assert c.parts == ("card",) and c.mask.shape == (H, W) and c.mask.sum() == 4
    np.testing.assert_allclose(c.albedo, [0.8, 0.8, 0.8])
    assert os.path.samefile(s.mesh_path, bundle / "scene.obj")


def test_optional_blocks_and_folder_path(bundle):
    d = valid_dict()
    for k in ("lighting", "calibration"):
        del d[k]
    del d["camera"]["dist"]
    write_yaml(bundle, d)
    s = load_scene(bundle)  # a bundle folder means its scene.yaml
    assert s.lighting is None and s.calibration is None and s.camera.dist.size == 0


def test_relative_paths_resolve_against_yaml_folder(bundle, tmp_path, monkeypatch):
    d = valid_dict()
    d["mesh"] = "../bundle/scene.obj"
    p = write_yaml(bundle, d)
    monkeypatch.chdir(tmp_path)  # the working directory does not matter
    assert load_scene(p).mesh.num_triangles == 3


def test_image_colorspace_override(bundle):
    d = valid_dict()
    d["image_colorspace"] = "linear"
    s = load_scene(write_yaml(bundle, d))
    np.testing.assert_allclose(s.photo, PHOTO_CODES / 255.0, atol=1e-6)


def test_exr_photo_with_nan_pixels(bundle):
    img = np.full((H, W, 3), 0.5, np.float32)
    img[1, 2] = np.nan
    write_image(bundle / "photo.exr", img)
    d = valid_dict()
    d["image"] = "photo.exr"
    s = load_scene(write_yaml(bundle, d))
    assert s.photo_invalid.sum() == 1 and s.photo_invalid[1, 2]
    assert np.all(np.isfinite(s.photo)) and s.photo[0, 0, 0] == 0.5  # EXR is not decoded


def test_yaml_12_exponents_are_numbers(bundle):
    p = bundle / "scene.yaml"
    text = yaml.safe_dump(valid_dict(), sort_keys=False).replace("- 0.1\n", "- 1e-1\n", 1)
    assert "1e-1" in text
    p.write_text(text)
    np.testing.assert_allclose(load_scene(p).lighting.ambient[0], 0.1, rtol=1e-6)


def test_near_orthonormal_rotation_accepted_unchanged(bundle):
    d = valid_dict()
    d["camera"]["world_to_camera"][0][0] = 1.0 + 2e-5
    s = load_scene(write_yaml(bundle, d))
    assert s.camera.R[0, 0] == 1.0 + 2e-5  # not orthonormalised


# ----------------------------------------------------------------------------- validation errors
def _set(path, value):
    def f(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    return f


def _del(path):
    def f(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]
    return f


def _rename(path, new):
    def f(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        node[new] = node.pop(path[-1])
    return f


W2C = ("camera", "world_to_camera")
LIGHT0, LIGHT1 = ("lighting", "lights", 0), ("lighting", "lights", 1)
CASES = [
    # (id, mutation, dotted key in the message, other text in the message)
    ("unknown-top", _set(("mesh_file",), "x.obj"), "mesh_file", "unknown key 'mesh_file'"),
    ("typo-ambient", _rename(("lighting", "ambient"), "ambeint"), "lighting.ambeint",
     "unknown key 'ambeint' (did you mean 'ambient'?)"),
    ("typo-camera", _rename(("camera", "height"), "hieght"), "camera.hieght", "did you mean 'height'"),
    ("typo-light", _rename(LIGHT1 + ("position",), "positon"), "lighting.lights[1].positon",
     "did you mean 'position'"),
    ("sun-with-position", _set(LIGHT0 + ("position",), [0, 0, 0]), "lighting.lights[0].position", "unknown key"),
    ("no-mesh", _del(("mesh",)), "mesh", "missing required key"),
    ("no-image", _del(("image",)), "image", "missing required key"),
    ("no-camera", _del(("camera",)), "camera", "missing required key"),
    ("no-width", _del(("camera", "width")), "camera.width", "missing required key"),
    ("no-height", _del(("camera", "height")), "camera.height", "missing required key"),
    ("no-K", _del(("camera", "K")), "camera.K", "missing required key"),
    ("no-w2c", _del(W2C), "camera.world_to_camera", "missing required key"),
    ("null-mesh", _set(("mesh",), None), "mesh", "null"),
    ("camera-list", _set(("camera",), [1, 2]), "camera", "expected a mapping"),
    ("width-bool", _set(("camera", "width"), True), "camera.width", "boolean"),
    ("width-float", _set(("camera", "width"), 8.0), "camera.width", "positive integer"),
    ("width-zero", _set(("camera", "height"), 0), "camera.height", "positive integer"),
    ("K-2x3", _set(("camera", "K"), [[1, 0, 0], [0, 1, 0]]), "camera.K", "3x3"),
    ("K-string", _set(("camera", "K", 1, 1), "ten"), "camera.K", "row 1, column 1"),
    ("K-bool", _set(("camera", "K", 0, 0), True), "camera.K", "boolean"),
    ("K-nan", _set(("camera", "K", 0, 2), math.nan), "camera.K", "finite"),
    ("K-last-row", _set(("camera", "K", 2), [0, 0, 2]), "camera.K", "[0, 0, 1]"),
    ("K-negative-f", _set(("camera", "K", 0, 0), -10.0), "camera.K", "positive focal"),
    ("w2c-3x4", _set(W2C, [R0[0] + [0.0], R0[1] + [0.0], R0[2] + [5.0]]), "camera.world_to_camera", "4x4"),
    ("w2c-inf", _set(W2C + (2, 3), math.inf), "camera.world_to_camera", "finite"),
    ("w2c-last-row", _set(W2C + (3,), [0, 0, 1, 1]), "camera.world_to_camera", "last row"),
    ("w2c-scaled", _set(W2C + (0, 0), 1.01), "camera.world_to_camera", "orthonormal"),
    ("w2c-reflection", _set(W2C + (0, 0), -1.0), "camera.world_to_camera", "reflection"),
    ("dist-3", _set(("camera", "dist"), [0.1, 0.0, 0.0]), "camera.dist", "4, 5, 8 or 12"),
    ("dist-str", _set(("camera", "dist"), ["a", 0, 0, 0]), "camera.dist", "item 0"),
    ("lighting-list", _set(("lighting",), [1]), "lighting", "expected a mapping"),
    ("lights-map", _set(("lighting", "lights"), {"a": 1}), "lighting.lights", "list of lights"),
    ("ambient-bool", _set(("lighting", "ambient"), [True, 0, 0]), "lighting.ambient", "boolean"),
    ("ambient-neg", _set(("lighting", "ambient"), [-0.1, 0, 0]), "lighting.ambient", "non-negative"),
    ("irr-neg", _set(LIGHT0 + ("irradiance",), [1, -1, 1]), "lighting.lights[0].irradiance", "non-negative"),
    ("int-2", _set(LIGHT1 + ("intensity",), [1, 1]), "lighting.lights[1].intensity", "3 finite"),
    ("int-str", _set(LIGHT1 + ("intensity",), "bright"), "lighting.lights[1].intensity", "string"),
    ("int-nan", _set(LIGHT1 + ("intensity",), [1, math.nan, 1]), "lighting.lights[1].intensity", "nan"),
    ("no-irr", _del(LIGHT0 + ("irradiance",)), "lighting.lights[0].irradiance", "missing"),
    ("dir-zero", _set(LIGHT0 + ("direction",), [0, 0, 0]), "lighting.lights[0].direction", "non-zero"),
    ("dir-inf", _set(LIGHT0 + ("direction",), [0, math.inf, 1]), "lighting.lights[0].direction", "finite"),
    ("ang-20", _set(LIGHT0 + ("angular_diameter_deg",), 20), "lighting.lights[0].angular_diameter_deg", "[0, 20)"),
    ("ang-neg", _set(LIGHT0 + ("angular_diameter_deg",), -0.5), "lighting.lights[0].angular_diameter_deg", "[0, 20)"),
    ("ang-bool", _set(LIGHT0 + ("angular_diameter_deg",), True), "lighting.lights[0].angular_diameter_deg", "boolean"),
    ("type-spot", _set(LIGHT1 + ("type",), "spot"), "lighting.lights[1].type", "'sun' or 'point'"),
    ("type-missing", _del(LIGHT1 + ("type",)), "lighting.lights[1].type", "missing"),
    ("light-not-map", _set(LIGHT1, "sun"), "lighting.lights[1]", "expected a mapping"),
    ("colorspace", _set(("image_colorspace",), "rgb"), "image_colorspace", "'linear' or 'srgb'"),
    ("mesh-int", _set(("mesh",), 5), "mesh", "file path"),
    ("mesh-missing", _set(("mesh",), "nothere.obj"), "mesh", "nothere.obj"),
    ("mesh-bad", _set(("mesh",), "photo.png"), "mesh", "unsupported mesh format"),
    ("image-missing", _set(("image",), "nothere.png"), "image", "nothere.png"),
    ("image-is-mesh", _set(("image",), "scene.obj"), "image", "scene.obj"),
    ("image-size", _set(("camera", "width"), W + 1), "image", f"is {W}x{H} (width x height) but "
     f"camera.width x camera.height is {W + 1}x{H}"),
    ("calib-part", _set(("calibration", "parts"), ["card", "crad"]), "calibration.parts[1]",
     "no part 'crad' (did you mean 'card'?); available parts: ground, card"),
    ("calib-part-type", _set(("calibration", "parts"), "card"), "calibration.parts", "list of mesh part names"),
    ("calib-part-int", _set(("calibration", "parts"), [3]), "calibration.parts[0]", "part name"),
    ("calib-mask-size", _set(("calibration", "mask"), "small_mask.png"), "calibration.mask",
     f"is {W}x{H - 1} (width x height) but the camera is {W}x{H}"),
    ("calib-mask-missing", _set(("calibration", "mask"), "none.png"), "calibration.mask", "none.png"),
    ("calib-albedo", _set(("calibration", "albedo"), [0.5, 1.5, 0.5]), "calibration.albedo", "[0, 1]"),
    ("calib-empty", _set(("calibration",), {"albedo": [0.5, 0.5, 0.5]}), "calibration", "parts"),
    ("calib-typo", _rename(("calibration", "albedo"), "albdeo"), "calibration.albdeo", "did you mean 'albedo'"),
]


@pytest.mark.parametrize("mutate,key,text", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_validation_errors(bundle, mutate, key, text):
    d = valid_dict()
    mutate(d)
    p = write_yaml(bundle, d)
    with pytest.raises(SceneError) as ei:
        load_scene(p)
    msg = str(ei.value)
    assert str(p) in msg, msg
    assert f"key '{key}'" in msg, msg
    assert text in msg, msg
    assert msg.count("\n") == 0 and msg.endswith(".")


@pytest.mark.parametrize("text,match", [
    ("mesh: a.obj\nimage: [1, 2\n", "line 3"),
    ("mesh: a.obj\n  image: b\n", "line 2"),
    ("- a\n- b\n", "expected a YAML mapping"),
    ("just a string\n", "expected a YAML mapping"),
    ("", "empty"),
    ("mesh: a.obj\nmesh: b.obj\n", "duplicate key 'mesh'"),
    ("camera:\n  K: 1\n  K: 2\n", "duplicate key 'K'"),
    ("1: 2\n", "unknown key 1"),
    ("x: !!python/object:os.system ls\n", "line 1"),
])
def test_yaml_level_errors(bundle, text, match):
    p = bundle / "scene.yaml"
    p.write_text(text)
    with pytest.raises(SceneError, match=match) as ei:
        load_scene(p)
    assert str(p) in str(ei.value)


def test_missing_scene_file(tmp_path):
    with pytest.raises(SceneError, match="nope.yaml.*not found"):
        load_scene(tmp_path / "nope.yaml")


# ----------------------------------------------------------------------------- lighting files
def test_lighting_save_load_round_trip(tmp_path):
    L = Lighting.create(ambient=(0.1, 0.2, 0.3),
                        suns=[((1.0, 2.0, 3.0), (4.0, 5.0, 6.0), 0.53), ((0, 0, 1), (1, 1, 1))],
                        points=[((1.0, -2.0, 3.5), (10.0, 20.0, 30.0))])
    p = tmp_path / "LIGHTING.yaml"
    save_lighting(L, p)
    assert sorted(os.listdir(tmp_path)) == ["LIGHTING.yaml"]
    raw = yaml.safe_load(p.read_text())
    assert set(raw) == {"ambient", "lights"} and raw["ambient"] == [0.1, 0.2, 0.3]
    assert raw == lighting_to_yaml_dict(L)
    L2 = load_lighting(p)
    for f in ("ambient", "sun_direction", "sun_irradiance", "sun_angular_diameter_deg",
              "point_position", "point_intensity"):
        np.testing.assert_allclose(getattr(L2, f), getattr(L, f), rtol=1e-6, atol=1e-7, err_msg=f)
    # and a scene file's lighting block accepts the same mapping
    assert parse_lighting(raw, "x.yaml").num_suns == 2


def test_empty_lighting_round_trip(tmp_path):
    save_lighting(Lighting.create(), tmp_path / "l.yaml")
    L = load_lighting(tmp_path / "l.yaml")
    assert L.num_suns == 0 and L.num_points == 0 and float(np.sum(L.ambient)) == 0.0


def test_save_invalid_lighting_writes_nothing(tmp_path):
    L = Lighting.create(ambient=(0.1, float("nan"), 0.1))
    with pytest.raises(SceneError, match="ambient"):
        save_lighting(L, tmp_path / "l.yaml")
    assert os.listdir(tmp_path) == []


def test_lighting_file_keys_have_no_prefix(tmp_path):
    p = tmp_path / "LIGHTING.yaml"
    p.write_text("ambient: [0, 0, 0]\nlights:\n  - {type: sun, direction: [0, 0, 1], irradiance: [1, 1]}\n")
    with pytest.raises(SceneError, match=r"LIGHTING.yaml, key 'lights\[0\].irradiance'"):
        load_lighting(p)
    p.write_text("ambeint: [0, 0, 0]\n")
    with pytest.raises(SceneError, match="did you mean 'ambient'"):
        load_lighting(p)


# ----------------------------------------------------------------------------- fuzzing
_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
_values = st.recursive(_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=6), inner, max_size=3)), max_leaves=12)
# values that look like real entries, so mutations reach the deeper checks too
_plausible = st.one_of(
    st.lists(st.floats(-2, 2), min_size=3, max_size=3),
    st.lists(st.lists(st.floats(-2, 12), min_size=3, max_size=4), min_size=3, max_size=4),
    st.sampled_from(["card", "ground", "sun", "point", "scene.obj", "photo.png", "card_mask.png",
                     "linear", "srgb", W, H, 0.53, 25.0]),
)


def _paths(node, prefix=()):
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, prefix + (i,))
    return out


@pytest.fixture(scope="module")
def fuzz_bundle(tmp_path_factory):
    return make_bundle(tmp_path_factory.mktemp("fuzz"))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_scene_raises_only_scene_error(fuzz_bundle, data):
    d = valid_dict()
    for _ in range(data.draw(st.integers(1, 3), label="n_mutations")):
        paths = _paths(d)
        path = data.draw(st.sampled_from(paths), label="path")
        parent = d
        for k in path[:-1]:
            parent = parent[k]
        op = data.draw(st.sampled_from(["delete", "rename", "replace", "plausible"]), label="op")
        last = path[-1]
        if op == "delete":
            del parent[last]
        elif op == "rename" and isinstance(parent, dict):
            parent[data.draw(st.text(max_size=12), label="new_key")] = parent.pop(last)
        elif op == "plausible":
            parent[last] = data.draw(_plausible, label="value")
        else:
            parent[last] = data.draw(_values, label="value")
    p = write_yaml(fuzz_bundle, d)
    try:
        load_scene(p)
    except SceneError as exc:
        assert str(p) in str(exc) and "\n" not in str(exc)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(0, 10**6), junk=st.text(max_size=6))
def test_damaged_yaml_text_raises_only_scene_error(fuzz_bundle, cut, junk):
    text = yaml.safe_dump(valid_dict(), sort_keys=False)
    cut %= len(text) + 1
    p = fuzz_bundle / "damaged.yaml"
    p.write_text(text[:cut] + junk + text[cut:], encoding="utf-8")
    try:
        load_scene(p)
    except SceneError:
        pass


# ----------------------------------------------------------------------------- issue 6 additions
MORE_CASES = [
    ("w2c-3x3", _set(W2C, [list(r) for r in R0]), "camera.world_to_camera", "4x4"),
    ("w2c-huge", _set(W2C + (0,), [1e200, -1e200, 0.0, 0.0]), "camera.world_to_camera", "orthonormal"),
    ("K-inf", _set(("camera", "K", 1, 2), math.inf), "camera.K", "finite"),
    ("int-neg", _set(LIGHT1 + ("intensity",), [1, -0.5, 1]), "lighting.lights[1].intensity", "non-negative"),
    ("ambient-2", _set(("lighting", "ambient"), [0.1, 0.2]), "lighting.ambient", "list of 3"),
    ("irr-4", _set(LIGHT0 + ("irradiance",), [1, 1, 1, 1]), "lighting.lights[0].irradiance", "list of 3"),
    ("pos-inf", _set(LIGHT1 + ("position",), [0, 0, math.inf]), "lighting.lights[1].position", "finite"),
    ("calib-part-missing", _set(("calibration", "parts"), ["lid"]), "calibration.parts[0]",
     "has no part 'lid'"),
]


@pytest.mark.parametrize("mutate,key,text", [c[1:] for c in MORE_CASES], ids=[c[0] for c in MORE_CASES])
def test_more_validation_errors(bundle, mutate, key, text):
    test_validation_errors(bundle, mutate, key, text)


def _tiff_with_orientation(path, rgb, orientation):
    import OpenImageIO as oiio

    h, w, _ = rgb.shape
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(w, h, 3, oiio.UINT8)
    spec.attribute("Orientation", orientation)
    assert out.open(str(path), spec) and out.write_image(np.ascontiguousarray(rgb)) and out.close()


def test_exif_orientation_is_applied_before_the_size_check(bundle):
    # stored W x H but tagged "rotate 90 degrees": displayed H x W, which is not the camera's size
    p = bundle / "rotated.tif"
    _tiff_with_orientation(p, PHOTO_CODES, 6)
    d = valid_dict()
    d["image"] = "rotated.tif"
    with pytest.raises(SceneError) as ei:
        load_scene(write_yaml(bundle, d))
    msg = str(ei.value)
    assert str(p) in msg and "key 'image'" in msg and "EXIF orientation tag 6" in msg, msg
    assert f"is {H}x{W} (width x height)" in msg and f"stored {W}x{H}" in msg and msg.count("\n") == 0
    # stored H x W and tagged the same way: displayed W x H, the camera's size; rows as displayed
    _tiff_with_orientation(p, np.ascontiguousarray(np.rot90(PHOTO_CODES, 1)), 6)
    s = load_scene(write_yaml(bundle, d))
    np.testing.assert_allclose(s.photo, srgb_to_linear(PHOTO_CODES / 255.0), atol=1e-6)


# --- fuzzing the files a scene names (meshes and images), not only its YAML
def _mesh_variants(folder):
    import trimesh

    V = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    ground = trimesh.Trimesh(V, [[0, 1, 2], [0, 2, 3]], process=False)
    card = trimesh.Trimesh([[0, 0, 0.1], [0.2, 0, 0.1], [0, 0.2, 0.1]], [[0, 1, 2]], process=False)
    sc = trimesh.Scene()
    sc.add_geometry(ground, geom_name="ground")
    sc.add_geometry(card, geom_name="card")
    sc.export(str(folder / "scene.glb"))
    both = trimesh.util.concatenate([ground, card])
    for ext in ("ply", "stl", "off"):
        both.export(str(folder / f"scene.{ext}"))
    both.export(str(folder / "ascii.ply"), encoding="ascii")
    return ["scene.obj", "scene.glb", "scene.ply", "scene.stl", "scene.off", "ascii.ply"]


def _image_variants(folder):
    photo = srgb_to_linear(PHOTO_CODES / 255.0)
    names = ["photo.png"]
    for name, bd in (("photo.exr", None), ("half.exr", 16), ("photo.jpg", None), ("photo.tif", None),
                     ("p16.png", 16)):
        write_image(folder / name, photo, bit_depth=bd)
        names.append(name)
    return names


@pytest.fixture(scope="module")
def file_fuzz_bundle(tmp_path_factory):
    folder = make_bundle(tmp_path_factory.mktemp("filefuzz"))
    return folder, _mesh_variants(folder), _image_variants(folder)


_byte_edits = st.lists(st.tuples(st.sampled_from(["flip", "cut", "insert", "copy"]), st.integers(0, 10**6),
                                 st.integers(0, 255), st.integers(1, 16)), min_size=1, max_size=4)


def _mutate(data: bytes, edits) -> bytes:
    b = bytearray(data)
    for op, pos, byte, n in edits:
        if not b:
            break
        i = pos % len(b)
        if op == "flip":
            b[i] = byte
        elif op == "cut":
            del b[i:]
        elif op == "insert":
            b[i:i] = bytes([byte]) * n
        else:
            j = (pos // 7 + byte) % len(b)
            b[i:i + n] = b[j:j + n]
    return bytes(b)


def _load_mutated(folder, key, name, edits):
    src = folder / name
    dst = folder / ("mut_" + name)
    dst.write_bytes(_mutate(src.read_bytes(), edits))
    d = valid_dict()
    d[key] = dst.name
    p = write_yaml(folder, d, name="fuzz_files.yaml")
    try:
        load_scene(p)
    except SceneError as exc:
        msg = str(exc)
        assert str(p) in msg and "\n" not in msg, msg
        if exc.key == key:  # an error about the file names the file itself too
            assert str(dst) in msg, msg


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_mesh_files_raise_only_scene_error(file_fuzz_bundle, data):
    folder, meshes, _ = file_fuzz_bundle
    _load_mutated(folder, "mesh", data.draw(st.sampled_from(meshes), label="mesh"), data.draw(_byte_edits, label="edits"))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_image_files_raise_only_scene_error(file_fuzz_bundle, data):
    folder, _, images = file_fuzz_bundle
    _load_mutated(folder, "image", data.draw(st.sampled_from(images), label="image"), data.draw(_byte_edits, label="edits"))
