"""Small analytic scenes shared by the tests (no files needed)."""

from __future__ import annotations

import numpy as np
import trimesh

from relightjax.camera import Camera


def box(lo, hi):
    b = trimesh.creation.box(bounds=np.array([lo, hi], float))
    return np.asarray(b.vertices, float), np.asarray(b.faces, np.int64)


def quad(corners):
    """Two triangles for corners listed counter-clockwise seen from the normal side."""
    v = np.asarray(corners, float)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def concat(*parts):
    V, F, P, off = [], [], [], 0
    for i, (v, f) in enumerate(parts):
        V.append(v)
        F.append(f + off)
        P.append(np.full(len(f), i, np.int32))
        off += len(v)
    return np.concatenate(V), np.concatenate(F), np.concatenate(P)


def box_on_plane(size=4.0, box_lo=(-0.5, -0.5, 0.0), box_hi=(0.5, 0.5, 1.0)):
    """Ground quad z=0 of half-size ``size`` and an axis-aligned box on it. Parts: ground, box."""
    s = size
    ground = quad([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]])
    return concat(ground, box(box_lo, box_hi))


def look_at_camera(eye, target, width, height, fx, fy=None, cx=None, cy=None, up=(0, 0, 1), dist=()):
    eye, target, up = (np.asarray(a, float) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    t = -R @ eye
    fy = fx if fy is None else fy
    cx = (width - 1) / 2 if cx is None else cx
    cy = (height - 1) / 2 if cy is None else cy
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    return Camera(K=K, R=R, t=t, width=width, height=height, dist=dist)
