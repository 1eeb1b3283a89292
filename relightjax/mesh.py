"""Triangle meshes with named parts.

A :class:`Mesh` is one flat triangle soup in world coordinates: every scene-graph transform is
baked in, and every triangle knows which named part it came from (``face_part``). Parts are what
``calibration.parts`` in a scene file refers to (docs/formats.md):

- GLB/glTF: one part per glTF geometry, named as trimesh names it (the glTF mesh name; meshes
  with several primitives become ``name``, ``name_1``, ...). A geometry instanced by several
  nodes is one part holding all its instances. Node transforms are baked (trimesh #1440: reading
  ``scene.geometry`` alone loses them).
- OBJ: parsed here, because trimesh loses ``o``/``g`` names (its ``load_scene`` returns one
  geometry named after the first object). A face belongs to the most recent ``o`` or ``g``
  name; faces before any name go to part ``'default'``.
- OFF and STL are parsed here (trimesh silently drops the faces of a truncated file); PLY goes
  through trimesh with the element counts of its header checked. These have one part named
  after the file stem.

Nothing is dropped silently: degenerate triangles are kept (the renderer must cope), and a
truncated file, out-of-range index or non-finite vertex is a :class:`SceneError` naming the file.
Only parts that have at least one triangle are listed.
"""

from __future__ import annotations

import dataclasses
import os
import struct

import numpy as np

from .errors import SceneError

__all__ = ["Mesh", "load_mesh", "MESH_EXTENSIONS"]

MESH_EXTENSIONS = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off")


@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
    """Triangles in world coordinates with part labels.

    ``vertices (V, 3) float64``, ``faces (F, 3) int32`` (indices into vertices, counter-clockwise
    seen from the front), ``face_part (F,) int32`` (index into ``part_names``),
    ``part_names tuple[str, ...]`` (unique).
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_part: np.ndarray
    part_names: tuple

    def __post_init__(self):
        v = np.ascontiguousarray(self.vertices, np.float64)
        f = np.ascontiguousarray(self.faces, np.int32)
        fp = np.ascontiguousarray(self.face_part, np.int32).reshape(-1)
        names = tuple(str(n) for n in self.part_names)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"Mesh needs vertices (V, 3) and faces (F, 3), got {v.shape}, {f.shape}")
        if fp.shape != (f.shape[0],):
            raise ValueError(f"face_part must have shape ({f.shape[0]},), got {fp.shape}")
        if len(set(names)) != len(names):
            raise ValueError(f"part names must be unique, got {names}")
        if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
            raise ValueError("faces index beyond the vertices")
        if fp.size and (fp.min() < 0 or fp.max() >= len(names)):
            raise ValueError("face_part indexes beyond part_names")
        for k, val in (("vertices", v), ("faces", f), ("face_part", fp)):
            val.setflags(write=False)  # frozen means frozen: shared arrays must not change under us
            object.__setattr__(self, k, val)
        object.__setattr__(self, "part_names", names)

    @property
    def num_triangles(self) -> int:
        return int(self.faces.shape[0])

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def triangles(self) -> np.ndarray:
        """Corner positions, ``(F, 3, 3) float64``: ``triangles[f, corner, xyz]``."""
        return self.vertices[self.faces]

    @property
    def bounds(self) -> np.ndarray:
        """Axis-aligned bounds of the referenced vertices, ``(2, 3) float64``: ``[min, max]``."""
        used = self.vertices[np.unique(self.faces)] if self.faces.size else self.vertices
        if used.shape[0] == 0:
            return np.zeros((2, 3))
        return np.stack([used.min(0), used.max(0)])

    def part_index(self, name: str) -> int:
        """Index of part ``name`` in ``part_names``; ``KeyError`` listing the parts if absent."""
        try:
            return self.part_names.index(name)
        except ValueError:
            raise KeyError(f"no part {name!r} (parts: {', '.join(self.part_names)})") from None

    def part_mask(self, names) -> np.ndarray:
        """``(F,) bool``: True for triangles that belong to any of the parts ``names``."""
        if isinstance(names, str):
            names = [names]
        idx = [self.part_index(n) for n in names]
        return np.isin(self.face_part, np.asarray(idx, np.int32))

    def part_counts(self) -> dict:
        """``{part name: number of triangles}``."""
        counts = np.bincount(self.face_part, minlength=len(self.part_names))
        return {n: int(c) for n, c in zip(self.part_names, counts)}


def _assemble(chunks, path) -> Mesh:
    """chunks: list of (part name, vertices (n,3), faces (m,3) local). Merges, validates."""
    names: list[str] = []
    verts, faces, parts = [], [], []
    offset = 0
    for name, v, f in chunks:
        v = np.asarray(v, np.float64).reshape(-1, 3)
        f = np.asarray(f, np.int64).reshape(-1, 3)
        if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
            raise SceneError(f"part '{name}': faces index beyond its {v.shape[0]} vertices "
                             f"(index {int(f.max())})", path=path)
        if not np.all(np.isfinite(v)):
            raise SceneError("the mesh has non-finite (NaN or Inf) vertex coordinates", path=path)
        if f.shape[0] == 0:
            continue
        if name not in names:
            names.append(name)
        verts.append(v)
        faces.append(f + offset)
        parts.append(np.full(f.shape[0], names.index(name), np.int32))
        offset += v.shape[0]
    if not faces:
        raise SceneError("the mesh has no faces (triangles)", path=path)
    if offset >= 2**31:
        raise SceneError("the mesh has too many vertices for int32 indices", path=path)
    return Mesh(np.concatenate(verts), np.concatenate(faces).astype(np.int32),
                np.concatenate(parts), tuple(names))


def _fan(poly: list[int]) -> list[tuple[int, int, int]]:
    # Fan triangulation keeps convex polygons exact; concave ones are the author's problem, but
    # nothing is dropped.
    return [(poly[0], poly[i], poly[i + 1]) for i in range(1, len(poly) - 1)]


def _load_obj(path: str) -> Mesh:
    vertices: list[list[float]] = []
    order: list[str] = []
    faces_by_part: dict[str, list] = {}
    current = "default"
    with open(path, "rb") as fh:
        raw = fh.read()
    text = raw.decode("utf-8", errors="replace")
    lines = text.replace("\\\r\n", " ").replace("\\\n", " ").splitlines()  # '\' continues lines
    for lineno, line in enumerate(lines, 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        tok = line.split()
        kind = tok[0]
        if kind == "v":
            try:
                xyz = [float(t) for t in tok[1:4]]
            except ValueError:
                xyz = []
            if len(xyz) != 3:
                raise SceneError(f"line {lineno}: a 'v' line needs 3 numbers, got {line!r}", path=path)
            vertices.append(xyz)
        elif kind == "f":
            n = len(vertices)
            poly = []
            for t in tok[1:]:
                try:
                    i = int(t.split("/", 1)[0])
                except ValueError:
                    raise SceneError(f"line {lineno}: bad vertex index {t!r}", path=path) from None
                if i == 0:
                    raise SceneError(f"line {lineno}: vertex index 0 (OBJ indices start at 1)", path=path)
                # negative indices count back from the last vertex read so far
                poly.append(i - 1 if i > 0 else n + i)
            if len(poly) < 3:
                raise SceneError(f"line {lineno}: a face needs at least 3 vertices, got {line!r}", path=path)
            if min(poly) < 0:
                raise SceneError(f"line {lineno}: negative index refers before the first vertex", path=path)
            if current not in faces_by_part:
                faces_by_part[current] = []
                order.append(current)
            faces_by_part[current].extend(_fan(poly))
        elif kind in ("o", "g"):
            current = " ".join(tok[1:]) or "default"
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    if not order:
        raise SceneError("the mesh has no faces (triangles)", path=path)
    faces = np.concatenate([np.asarray(faces_by_part[n], np.int64).reshape(-1, 3) for n in order])
    if faces.max() >= v.shape[0]:
        raise SceneError(f"a face uses vertex {int(faces.max()) + 1} but the file has only "
                         f"{v.shape[0]} vertices", path=path)
    if not np.all(np.isfinite(v)):
        raise SceneError("the mesh has non-finite (NaN or Inf) vertex coordinates", path=path)
    # all parts share the file's one vertex array (no per-part copies)
    face_part = np.concatenate([np.full(len(faces_by_part[n]), i, np.int32) for i, n in enumerate(order)])
    return Mesh(v, faces.astype(np.int32), face_part, tuple(order))


def _load_off(path: str) -> Mesh:
    with open(path, "rb") as fh:
        text = fh.read().decode("utf-8", errors="replace")
    lines = [ln.split("#", 1)[0].split() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines or lines[0][0] != "OFF":
        head = lines[0][0] if lines else ""
        if head.endswith("OFF"):
            raise SceneError(f"OFF variant {head!r} is not supported (only plain 'OFF')", path=path)
        raise SceneError("not an OFF file (no 'OFF' header)", path=path)
    if len(lines[0]) > 1:  # counts may share the header line: "OFF nv nf ne"
        lines = [lines[0][:1], lines[0][1:]] + lines[1:]
    try:
        nv, nf = int(lines[1][0]), int(lines[1][1])
        vlines = lines[2 : 2 + nv]
        flines = lines[2 + nv : 2 + nv + nf]
        if len(vlines) != nv or len(flines) != nf or nv < 0 or nf < 0:
            raise IndexError
        v = np.asarray([[float(t) for t in ln[:3]] for ln in vlines], np.float64).reshape(-1, 3)
        tris = []
        for ln in flines:
            k = int(ln[0])
            poly = [int(t) for t in ln[1 : 1 + k]]  # anything after the indices is a colour
            if len(poly) != k:
                raise IndexError
            if k < 3:
                raise SceneError(f"a face has {k} vertices (needs at least 3)", path=path)
            tris.extend(_fan(poly))
    except (IndexError, ValueError):
        raise SceneError("the OFF file is truncated or malformed", path=path) from None
    return _assemble([(_stem(path), v, np.asarray(tris, np.int64).reshape(-1, 3))], path)


def _load_stl(path: str) -> Mesh:
    with open(path, "rb") as fh:
        data = fh.read()
    if len(data) >= 84:
        (n,) = struct.unpack("<I", data[80:84])
        if len(data) == 84 + 50 * n:  # binary: the size is exact, whatever the header says
            rec = np.frombuffer(data, np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]),
                                count=n, offset=84)
            v = rec["v"].astype(np.float64).reshape(-1, 3)
            return _assemble([(_stem(path), v, np.arange(3 * n).reshape(-1, 3))], path)
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid"):
        raise SceneError("the STL file is truncated or malformed (binary size does not match "
                         "its triangle count and it is not ASCII STL)", path=path)
    toks = text.split()
    if toks[-1].lower() != "endsolid" and (len(toks) < 2 or toks[-2].lower() != "endsolid"):
        raise SceneError("the ASCII STL file is truncated (no final 'endsolid')", path=path)
    try:
        verts = [[float(toks[i + 1]), float(toks[i + 2]), float(toks[i + 3])]
                 for i, t in enumerate(toks) if t.lower() == "vertex"]
    except (ValueError, IndexError):
        raise SceneError("the ASCII STL file has a malformed 'vertex' line", path=path) from None
    nfacet = sum(1 for t in toks if t.lower() == "endfacet")
    if len(verts) != 3 * nfacet:
        raise SceneError(f"the ASCII STL file has {len(verts)} vertices for {nfacet} facets "
                         "(expected 3 per facet)", path=path)
    v = np.asarray(verts, np.float64).reshape(-1, 3)
    return _assemble([(_stem(path), v, np.arange(v.shape[0]).reshape(-1, 3))], path)


def _ply_header_counts(path: str) -> dict:
    with open(path, "rb") as fh:
        head = fh.read(65536)
    if not head.startswith(b"ply"):
        raise SceneError("not a PLY file (no 'ply' header)", path=path)
    counts = {}
    for line in head.split(b"end_header", 1)[0].decode("ascii", errors="replace").splitlines():
        tok = line.split()
        if len(tok) == 3 and tok[0] == "element":
            counts[tok[1]] = int(tok[2]) if tok[2].isdigit() else -1
    return counts


def _load_trimesh_scene(path: str, single_part: str | None) -> Mesh:
    import trimesh  # imported lazily: it is slow to import and only needed here

    try:
        scene = trimesh.load_scene(path, process=False)
    except Exception as exc:  # noqa: BLE001 - trimesh raises anything on a bad file
        raise SceneError(f"cannot read the mesh ({type(exc).__name__}: {exc})", path=path) from None
    geom_order = list(scene.geometry.keys())
    nodes = []
    for node in scene.graph.nodes_geometry:
        transform, gname = scene.graph[node]
        geom = scene.geometry.get(gname)
        # points and lines have no surface to render or shadow: they are not parts
        if geom is None or not hasattr(geom, "faces"):
            continue
        nodes.append((geom_order.index(gname), str(node), gname, np.asarray(transform, np.float64), geom))
    nodes.sort(key=lambda n: (n[0], n[1]))  # deterministic: glTF mesh order, then node name
    chunks = []
    for _, _, gname, T, geom in nodes:
        v = np.asarray(geom.vertices, np.float64).reshape(-1, 3)
        f = np.asarray(geom.faces, np.int64).reshape(-1, 3)
        if not np.allclose(T, np.eye(4)):
            v = v @ T[:3, :3].T + T[:3, 3]
            if np.linalg.det(T[:3, :3]) < 0:
                f = f[:, ::-1]  # a mirroring transform flips winding; keep fronts facing out
        chunks.append((single_part or str(gname), v, f))
    return _assemble(chunks, path)


def _stem(path: str) -> str:
    return os.path.splitext(os.path.basename(path))[0]


def load_mesh(path) -> Mesh:
    """Load a GLB/glTF, OBJ, PLY, STL or OFF file as one world-space :class:`Mesh`.

    Raises :class:`SceneError` naming the file for a missing, unreadable, truncated or invalid
    mesh (no faces, indices beyond the vertices, non-finite vertices, unknown extension).
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise SceneError("mesh file not found", path=path)
    if not os.path.isfile(path):
        raise SceneError("mesh path is not a file", path=path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in MESH_EXTENSIONS:
        raise SceneError(f"unsupported mesh format {ext or '(no extension)'!r} "
                         f"(use one of {', '.join(MESH_EXTENSIONS)})", path=path)
    try:
        if ext == ".obj":
            return _load_obj(path)
        if ext == ".off":
            return _load_off(path)
        if ext == ".stl":
            return _load_stl(path)
        if ext == ".ply":
            counts = _ply_header_counts(path)
            mesh = _load_trimesh_scene(path, _stem(path))
            if counts.get("face", -1) >= 0 and counts["face"] > 0:
                # trimesh reads a truncated ASCII PLY without complaint; the header knows better
                if mesh.num_vertices != counts.get("vertex", mesh.num_vertices):
                    raise SceneError(f"the PLY header declares {counts['vertex']} vertices but "
                                     f"{mesh.num_vertices} were read (truncated file?)", path=path)
                if mesh.num_triangles < counts["face"]:
                    raise SceneError(f"the PLY header declares {counts['face']} faces but "
                                     f"{mesh.num_triangles} triangles were read (truncated file?)",
                                     path=path)
            return mesh
        return _load_trimesh_scene(path, None)
    except SceneError:
        raise
    except (OSError, MemoryError, ValueError, IndexError, struct.error) as exc:
        raise SceneError(f"cannot read the mesh ({type(exc).__name__}: {exc})", path=path) from None
