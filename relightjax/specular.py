"""Glossy relighting (paper section 6, Fig. 5): an additive specular pass after the ratio map.

The ratio modulation ``L_r = L_o * I_r / I_o`` carries the photo's (diffuse) albedo over to
the new lighting; a part the user marks as glossy then gets a specular term on top::

    L_s(p) = sum_i E_i V_i(p) max(0, n.s_i) f_s(n, s_i, v)
           + sum_j I_j V_j(p) max(0, n.l_j) / r_j^2 f_s(n, l_j, v)

with the normalised Blinn-Phong lobe ``f_s = k_s (m + 8) / (8 pi) max(0, n.h)^m`` (``h`` the
half vector of the light and view directions ``v``, ``k_s`` the RGB specular colour, ``m``
the shininess). The ``1/pi`` normalisation matches docs/formats.md's units (a white
Lambertian surface under irradiance ``E`` shows ``E / pi``), so ``k_s`` is a reflectance: a
lobe never reflects more than about ``k_s`` of the incoming energy. A ``roughness`` ``r`` in
(0, 1] is converted with the usual Beckmann/Blinn-Phong match ``m = 2 / r^4 - 2``.

Shadows are the same shadow rays as the diffuse terms (:func:`~relightjax.irradiance.sun_term`,
:func:`~relightjax.irradiance.point_term`): a highlight never appears where the light is
occluded. Suns use the centre of their disc (hard shadow edges). The ambient term adds no
highlight. Everything is pure JAX and differentiable in the lighting and the parameters
(the visibility itself is a step function, with zero gradient).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .bake import point_light_internal
from .geometry import Geometry
from .irradiance import Surface, point_term, sun_term
from .lights import Lighting
from .xla import jit

__all__ = ["SpecularParams", "specular_pass", "specular_pass_jit", "blinn_phong_lobe", "view_directions", "glossy_relight",
           "shininess_from_roughness"]


def shininess_from_roughness(roughness: float) -> float:
    """Blinn-Phong exponent matching a GGX/Beckmann roughness ``r`` (``alpha = r^2``)."""
    a2 = float(roughness) ** 4
    return 2.0 / a2 - 2.0


class SpecularParams(eqx.Module):
    """Per-part specular parameters: ``color (NP, 3)`` float32 ``k_s`` (zero = matte),
    ``shininess (NP,)`` float32 Blinn-Phong exponents, for the mesh's ``NP`` parts."""

    color: Float[Array, "NP 3"]
    shininess: Float[Array, " NP"]

    @staticmethod
    def create(part_names, parts: dict) -> "SpecularParams":
        """From ``{part name: {'color': [r, g, b], 'shininess': m}}`` (or ``'roughness': r``)
        and the mesh's part names (tuple); parts not named are matte."""
        names = list(part_names)
        color = np.zeros((len(names), 3), np.float32)
        shin = np.ones(len(names), np.float32)
        for name, p in parts.items():
            k = names.index(name)
            color[k] = np.asarray(p["color"], np.float32)
            m = p.get("shininess")
            shin[k] = shininess_from_roughness(p["roughness"]) if m is None else float(m)
        return SpecularParams(color=jnp.asarray(color), shininess=jnp.asarray(shin))

    @property
    def glossy_parts(self) -> np.ndarray:
        """Indices of the parts with a non-zero specular colour (host side)."""
        return np.nonzero(np.any(np.asarray(self.color) > 0, axis=-1))[0]


def _normalize3(v):
    # (3, N) columns; double-where keeps the gradient finite at the zero vector
    sq = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    ok = sq > 1e-30
    return v * jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, sq, 1.0)), 0.0)


def blinn_phong_lobe(normal, light_dir, view_dir, shininess):
    """The normalised Blinn-Phong lobe ``(m + 8) / (8 pi) max(0, n.h)^m`` per column; light/view ``(3, N)`` (or (3, 1)) unit."""
    h = _normalize3(light_dir + view_dir)
    c = jnp.sum(normal * h, axis=0)
    pos = c > 0
    # exp(m log c) with a guarded log: c^m and its gradients in c and m are finite at c = 0
    powc = jnp.where(pos, jnp.exp(shininess * jnp.log(jnp.where(pos, c, 1.0))), 0.0)
    return (shininess + 8.0) / (8.0 * math.pi) * powc


def specular_pass(surf: Surface, view_dirs: Float[Array, "3 N"], part_ids: Int[Array, " N"],
                  params: SpecularParams, lighting: Lighting, geom: Geometry) -> Float[Array, "3 N"]:
    """Specular radiance ``L_s`` (3, N), channels first like the Relighter's arrays.

    ``surf``: the samples (internal frame, offset for shadow rays, unit normals facing the
    viewer); ``view_dirs (3, N)`` unit vectors from each sample toward the camera centre;
    ``part_ids (N,)`` int part index (-1: none, gets zero); ``params`` per-part colours and
    exponents. One image per call; batch lightings with ``jax.vmap``. Pixels of matte parts
    get exactly zero (call it on the glossy pixels only to skip their shadow rays).
    """
    n = surf.normal
    ok = surf.valid & (part_ids >= 0)
    pid = jnp.clip(part_ids, 0, params.color.shape[0] - 1)
    ks = jnp.where(ok[None, :], params.color[pid].T, 0.0)  # (3, N)
    m = params.shininess[pid]
    total = jnp.zeros_like(n)
    for i in range(lighting.num_suns):  # few lights: unrolled
        s = lighting.sun_direction[i]
        g = sun_term(surf, s, geom)  # max(0, n.s) V
        lobe = blinn_phong_lobe(n, s[:, None], view_dirs, m)
        total = total + lighting.sun_irradiance[i][:, None] * (g * lobe)[None, :]
    for j in range(lighting.num_points):
        p = point_light_internal(geom, lighting, j)
        g = point_term(surf, p, geom)  # max(0, n.l) V / r^2
        l = _normalize3(p[:, None] - surf.position)
        lobe = blinn_phong_lobe(n, l, view_dirs, m)
        total = total + lighting.point_intensity[j][:, None] * (g * lobe)[None, :]
    return ks * total


def view_directions(positions_world, camera_centre) -> np.ndarray:
    """Unit vectors ``(3, N)`` from world points ``(N, 3)`` toward the camera centre ``(3,)``."""
    d = np.asarray(camera_centre, np.float64)[None, :] - np.asarray(positions_world, np.float64)
    nrm = np.linalg.norm(d, axis=1, keepdims=True)
    return (d / np.where(nrm > 0, nrm, 1.0)).T.astype(np.float32)


specular_pass_jit = jit(specular_pass)  # compiled once per shape for glossy_relight's chunks


def glossy_relight(relighter, prepared, lighting: Lighting, specular_params: SpecularParams | None):
    """Diffuse relighting plus the specular pass: ``(image (H, W, 3), aux)``.

    ``aux`` is the Relighter's aux (``irradiance``, ``ratio``, ``reliable``) plus
    ``diffuse (H, W, 3)`` (the ratio-map result) and ``specular (H, W, 3)``. The specular
    pass runs on the pixels of glossy parts only (selected on the host); with no glossy part
    it is skipped and ``image`` is the diffuse result. ``prepared`` gives the G-buffer and
    the camera (a :class:`~relightjax.pipeline.Prepared`).
    """
    diffuse, aux = relighter(lighting, return_aux=True)
    H, W = relighter.shape
    spec = jnp.zeros((H, W, 3), jnp.float32)
    glossy = np.zeros(0, np.int64) if specular_params is None else specular_params.glossy_parts
    if glossy.size:
        gb = prepared.gbuffer
        part = np.asarray(gb.part).reshape(-1)
        idx = np.nonzero(np.isin(part, glossy) & np.asarray(gb.valid).reshape(-1))[0]
        if idx.size:
            s = relighter.surf
            sub = Surface(position=s.position[:, idx], normal=s.normal[:, idx], tri=s.tri[idx], valid=s.valid[idx])
            v = view_directions(np.asarray(gb.position).reshape(-1, 3)[idx], prepared.scene.camera.center)
            ls = specular_pass_jit(sub, jnp.asarray(v), jnp.asarray(part[idx]), specular_params, lighting,
                               relighter.geom)
            spec = spec.reshape(-1, 3).at[jnp.asarray(idx)].set(ls.T).reshape(H, W, 3)
    out = dict(aux)
    out.update(diffuse=diffuse, specular=spec)
    return diffuse + spec, out
