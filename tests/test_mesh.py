"""Mesh loading: named parts (OBJ o/g, glTF geometries), baked transforms, strict errors."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from relightjax.errors import SceneError
from relightjax.mesh import Mesh, load_mesh

OBJ_PARTS = """\
# a comment
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
vt 0 0
vn 0 0 1
f 1 2 3
o ground
f 1/1/1 2/1/1 3/1/1 4/1/1
g card
f -3//1 -2//1 -1//1
f 5/1 6/1 2/1
usemtl red
o box top
f 1 2 3 4 5 6
s off
g ground
f 4 5 6
"""


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


# ----------------------------------------------------------------------------- OBJ
def test_obj_parts_names_and_counts(tmp_path):
    m = load_mesh(_write(tmp_path, "scene.obj", OBJ_PARTS))
    assert m.part_names == ("default", "ground", "card", "box top")
    assert m.part_counts() == {"default": 1, "ground": 2 + 1, "card": 2, "box top": 4}
    assert m.num_triangles == 10 and m.num_vertices == 6
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int32 and m.face_part.dtype == np.int32
    faces = m.faces.tolist()
    # fan triangulation of the quad, in file order, within the 'ground' part
    g = np.nonzero(m.face_part == m.part_index("ground"))[0]
    assert [faces[i] for i in g] == [[0, 1, 2], [0, 2, 3], [3, 4, 5]]
    # negative indices relative to the vertices read so far (6 at that point)
    c = np.nonzero(m.part_mask("card"))[0]
    assert [faces[i] for i in c] == [[3, 4, 5], [4, 5, 1]]
    assert m.part_mask(["card", "default"]).sum() == 3
    np.testing.assert_array_equal(m.bounds, [[0, 0, 0], [1, 1, 1]])


def test_obj_without_names_is_default_part(tmp_path):
    m = load_mesh(_write(tmp_path, "a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"))
    assert m.part_names == ("default",) and m.num_triangles == 1


def test_obj_degenerate_triangles_kept(tmp_path):
    m = load_mesh(_write(tmp_path, "d.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 1\n"))
    assert m.num_triangles == 2


def test_obj_agrees_with_trimesh_geometry(tmp_path):
    sphere = trimesh.creation.icosphere(1)
    p = tmp_path / "s.obj"
    sphere.export(p)
    m = load_mesh(p)
    ref = trimesh.load_mesh(p, process=False)
    np.testing.assert_allclose(m.triangles, ref.triangles, atol=1e-7)


@pytest.mark.parametrize("text,match", [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "vertex 4"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "index 0"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -4 1 2\n", "before the first"),
    ("v 0 0 0\nv 1 0 0\nf 1 2\n", "at least 3"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 x 2\n", "bad vertex index"),
    ("v 0 0\n", "3 numbers"),
    ("v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "non-finite"),
    ("v 0 0 0\nv 1 0 0\n", "no faces"),
    ("", "no faces"),
])
def test_obj_errors(tmp_path, text, match):
    p = _write(tmp_path, "bad.obj", text)
    with pytest.raises(SceneError, match=match) as ei:
        load_mesh(p)
    assert "bad.obj" in str(ei.value)


# ----------------------------------------------------------------------------- GLB
def _three_part_scene():
    card = trimesh.creation.box(extents=(0.2, 0.3, 0.01))
    ground = trimesh.Trimesh([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], [[0, 1, 2], [0, 2, 3]],
                             process=False)
    ball = trimesh.creation.icosphere(1, radius=0.5)
    T = trimesh.transformations.rotation_matrix(0.7, [0.3, 0.2, 1.0])
    T[:3, 3] = [1.0, -2.0, 0.5]
    scene = trimesh.Scene()
    scene.add_geometry(ground, geom_name="ground")
    scene.add_geometry(card, geom_name="card", node_name="card", transform=T)
    scene.add_geometry(ball, geom_name="ball", node_name="ball_node",
                       transform=trimesh.transformations.translation_matrix([0, 0, 3]))
    return scene, {"ground": (ground, np.eye(4)), "card": (card, T),
                   "ball": (ball, trimesh.transformations.translation_matrix([0, 0, 3]))}


def test_glb_parts_and_baked_transforms(tmp_path):
    scene, parts = _three_part_scene()
    p = tmp_path / "scene.glb"
    scene.export(p)
    m = load_mesh(p)
    assert set(m.part_names) == {"ground", "card", "ball"}
    for name, (geom, T) in parts.items():
        sel = m.part_mask(name)
        assert sel.sum() == len(geom.faces)
        expect = trimesh.transform_points(geom.vertices, T)[geom.faces]
        # GLB stores float32 vertices
        np.testing.assert_allclose(m.triangles[sel], expect, atol=1e-5)
    assert m.bounds[1, 2] == pytest.approx(3.5, abs=1e-5)
    # same file twice: same order (the scene graph's node order is not stable)
    m2 = load_mesh(p)
    assert m2.part_names == m.part_names
    np.testing.assert_array_equal(m2.faces, m.faces)


def test_glb_instanced_geometry_and_mirror(tmp_path):
    tri = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    scene = trimesh.Scene()
    scene.add_geometry(tri, geom_name="leaf", node_name="a")
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    scene.graph.update(frame_to="b", geometry="leaf", matrix=mirror)
    p = tmp_path / "inst.glb"
    scene.export(p)
    m = load_mesh(p)
    assert m.part_names == ("leaf",) and m.num_triangles == 2
    n = np.cross(m.triangles[:, 1] - m.triangles[:, 0], m.triangles[:, 2] - m.triangles[:, 0])
    # the mirrored copy keeps its front face pointing the same way (+z)
    np.testing.assert_allclose(n[:, 2], [1.0, 1.0])


def test_glb_without_faces(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.PointCloud(np.random.default_rng(0).random((5, 3))), geom_name="pts")
    p = tmp_path / "pts.glb"
    scene.export(p)
    with pytest.raises(SceneError, match="pts.glb.*no faces"):
        load_mesh(p)


def test_truncated_glb(tmp_path):
    scene, _ = _three_part_scene()
    p = tmp_path / "t.glb"
    scene.export(p)
    data = p.read_bytes()
    for cut in (len(data) // 2, 40):
        p.write_bytes(data[:cut])
        with pytest.raises(SceneError, match="t.glb"):
            load_mesh(p)


# ----------------------------------------------------------------------------- PLY / STL / OFF
@pytest.mark.parametrize("ext", ["ply", "stl", "off", "ascii.ply", "ascii.stl"])
def test_single_part_formats(tmp_path, ext):
    sphere = trimesh.creation.icosphere(1)
    p = tmp_path / f"ball.{ext}"
    if ext == "ascii.ply":
        p = tmp_path / "ball.ply"
        p.write_bytes(trimesh.exchange.ply.export_ply(sphere, encoding="ascii"))
    elif ext == "ascii.stl":
        p = tmp_path / "ball.stl"
        p.write_text(trimesh.exchange.stl.export_stl_ascii(sphere))
    else:
        sphere.export(p)
    m = load_mesh(p)
    assert m.part_names == ("ball",)
    assert m.num_triangles == len(sphere.faces)
    np.testing.assert_allclose(m.triangles, sphere.triangles, atol=1e-6)


@pytest.mark.parametrize("ext", ["ply", "stl", "off", "ascii.ply", "ascii.stl"])
def test_truncated_single_part_formats(tmp_path, ext):
    sphere = trimesh.creation.icosphere(1)
    p = tmp_path / f"cut.{ext.split('.')[-1]}"
    if ext == "ascii.ply":
        data = trimesh.exchange.ply.export_ply(sphere, encoding="ascii")
    elif ext == "ascii.stl":
        data = trimesh.exchange.stl.export_stl_ascii(sphere).encode()
    else:
        sphere.export(p)
        data = p.read_bytes()
    for cut in (len(data) // 2, len(data) - 5):
        p.write_bytes(data[:cut])
        with pytest.raises(SceneError, match=p.name):
            load_mesh(p)


def test_off_errors(tmp_path):
    with pytest.raises(SceneError, match="beyond"):
        load_mesh(_write(tmp_path, "x.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n"))
    with pytest.raises(SceneError, match="not an OFF"):
        load_mesh(_write(tmp_path, "y.off", "hello\n"))
    m = load_mesh(_write(tmp_path, "q.off", "OFF 4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3 255 0 0\n"))
    assert m.num_triangles == 2


@pytest.mark.parametrize("name", ["nothere.obj", "nothere.glb", "nothere.ply"])
def test_missing_file(tmp_path, name):
    with pytest.raises(SceneError, match=f"{name}.*not found"):
        load_mesh(tmp_path / name)


def test_unsupported_and_garbage(tmp_path):
    with pytest.raises(SceneError, match="unsupported"):
        load_mesh(_write(tmp_path, "a.fbx", "x"))
    for name in ("g.glb", "g.ply", "g.stl"):
        (tmp_path / name).write_bytes(b"\x00garbage\x01" * 3)
        with pytest.raises(SceneError, match=name):
            load_mesh(tmp_path / name)


def test_mesh_dataclass_validates():
    m = Mesh(np.zeros((3, 3)), [[0, 1, 2]], [0], ("a",))
    assert m.num_triangles == 1 and m.part_index("a") == 0
    with pytest.raises(KeyError, match="parts: a"):
        m.part_index("b")
    with pytest.raises(ValueError):
        Mesh(np.zeros((3, 3)), [[0, 1, 3]], [0], ("a",))
    with pytest.raises(ValueError):
        Mesh(np.zeros((3, 3)), [[0, 1, 2]], [1], ("a",))
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 1.0  # frozen arrays
