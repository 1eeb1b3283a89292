"""The paper's section-5 estimate (:func:`crude_estimate`) and the direction searches the fit
starts from: hard-visibility sun terms ranked by the linear light fit over a hemisphere grid
(:func:`grid_search`) and a cap around a direction (:func:`refine_direction`)."""

from __future__ import annotations

import dataclasses
import math
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import SceneError
from ..geometry import Geometry
from ..irradiance import sun_term, sun_term_jit
from ..lights import Lighting
from ..raster import GBuffer
from ..sampling import hemisphere_grid, spiral_cap
from ..xla import jit
from ._model import linear_light_costs, linear_light_fit
from ._types import CardData, NotIdentifiable

__all__ = ["CrudeResult", "crude_estimate", "grid_search", "refine_direction", "terms_and_costs"]


_sun_terms_batch = jit(jax.vmap(lambda s, surf, geom: sun_term(surf, s, geom), in_axes=(0, None, None)))


def terms_and_costs(dirs, data: CardData, geom: Geometry):
    """Hard sun terms ``(K, M)`` of directions ``dirs (K, 3)`` and the residual of the linear light
    fit at each (batches of 128 directions, one compile)."""
    B = 128
    pad = (-len(dirs)) % B
    D = np.concatenate([dirs, np.repeat(dirs[:1], pad, 0)]).astype(np.float32)
    terms = np.concatenate([np.asarray(_sun_terms_batch(jnp.asarray(D[i:i + B]), data.surf, geom))
                            for i in range(0, len(D), B)])[: len(dirs)]
    return terms, linear_light_costs(terms, data)


def refine_direction(s, data: CardData, geom: Geometry, radius_deg=4.0, n=256):
    """The best direction (hard visibility, linear light fit) within ``radius_deg`` of ``s``
    (``s`` and ``n`` directions of a :func:`~relightjax.sampling.spiral_cap`), float32."""
    D = spiral_cap(s, radius_deg, n)
    _, costs = terms_and_costs(D, data, geom)
    return D[int(np.argmin(costs))].astype(np.float32)


# the last grid's costs and weak references to the very objects they were computed from: the
# crude estimate and the light fit after it search the same card's grid (a dead reference never
# matches, so a new card that reuses a freed object's id is not mistaken for the old one, and
# the cache keeps no scene alive)
_last_grid: dict = {}


def grid_search(data: CardData, geom: Geometry, up, n=1500, keep=4) -> np.ndarray:
    """The best ``keep`` of ~``n`` hemisphere directions (linear light fit), at least 15 degrees
    apart, ``(keep, 3)``."""
    key = (tuple(float(u) for u in up), int(n))
    old = _last_grid.get("key")
    if old is not None and old[0]() is data and old[1]() is geom and old[2] == key:
        dirs, costs = _last_grid["value"]
    else:
        dirs = hemisphere_grid(n, up)
        _, costs = terms_and_costs(dirs, data, geom)
        _last_grid.update(key=(weakref.ref(data), weakref.ref(geom), key), value=(dirs, costs))
    order = np.argsort(costs)
    picked = []
    for i in order:  # the best few directions at least 15 degrees apart
        if len(picked) >= keep:  # keep = 0: no grid starts (was: every direction kept)
            break
        if all(np.dot(dirs[i], dirs[j]) < math.cos(math.radians(15)) for j in picked):
            picked.append(i)
    return dirs[picked]


@dataclasses.dataclass
class CrudeResult:
    lighting: Lighting
    sun_direction: np.ndarray
    method: str  # 'shadow' (object of known height) or 'grid'
    n_sun: int
    n_shade: int


def crude_estimate(data: CardData, geom: Geometry, gb: GBuffer | None = None, shadow_base=None, shadow_tip=None,
                   object_height=None, up=(0.0, 0.0, 1.0), angular_diameter_deg=0.53) -> CrudeResult:
    """The paper's section-5 procedure.

    Sun direction: with ``shadow_base``/``shadow_tip`` pixels ``(u, v)`` (an object of height
    ``object_height`` world units standing on a surface, and the tip of its shadow) and the
    G-buffer, ``s = normalize(base + h * n_base - tip)``, with ``n_base`` the surface normal at the
    base; otherwise the best of ~1500 hemisphere directions around ``up`` (a crude automatic
    stand-in for the paper's measurement). Then, with card pixels classified in sun/shade by the
    shadow rays of that direction: ``I_a = median(pi L / rho)`` in shade and
    ``E = median((pi L / rho - I_a) / cos)`` in sun. The data's indirect light is not used (the
    paper's procedure has none: its ambient absorbs the bounce light).
    """
    data = dataclasses.replace(data, indirect=None)  # the paper's model: no bounce light
    if shadow_base is not None and shadow_tip is not None and object_height is not None:
        if gb is None:
            raise ValueError("the shadow construction needs the G-buffer")
        (ub, vb), (ut, vt) = (np.round(np.asarray(p, float)).astype(int) for p in (shadow_base, shadow_tip))
        H, W = gb.shape
        for name, (u, v) in (("shadow_base", (ub, vb)), ("shadow_tip", (ut, vt))):
            if not (0 <= u < W and 0 <= v < H) or not bool(gb.valid[v, u]):
                raise SceneError(f"pixel ({u}, {v}) does not see the scene's geometry", key=name)
        pb = geom.to_world(np.asarray(gb.position_internal[vb, ub]))
        pt = geom.to_world(np.asarray(gb.position_internal[vt, ut]))
        nb = np.asarray(gb.normal[vb, ub], float)
        top = pb + float(object_height) * nb
        s = top - pt
        s = s / np.linalg.norm(s)
        method = "shadow"
    else:
        dirs = grid_search(data, geom, up, keep=1)
        s = refine_direction(dirs[0], data, geom, radius_deg=3.0).astype(float)
        method = "grid"
    s32 = jnp.asarray(s, jnp.float32)
    term = np.asarray(sun_term_jit(data.surf, s32, geom))
    w = np.asarray(data.weight) > 0
    y = np.asarray(data.L).T * np.pi / np.asarray(data.albedo)[None]
    shade = w & (term <= 0)
    sun = w & (term > 0.2)
    if sun.sum() == 0:
        raise NotIdentifiable("no calibration-card pixel is in direct sun: the sun is not identifiable")
    if shade.sum() >= 10:
        amb = np.median(y[shade], 0)
        E = np.median((y[sun] - amb) / term[sun][:, None], 0)
    else:
        # every card face is lit: the paper's shade measurement is missing, so ambient is the
        # intercept of the cosine fall-off over the lit faces (needs faces of different slopes)
        amb, E, _ = linear_light_fit(term, data)
    amb, E = np.maximum(amb, 0.0), np.maximum(E, 0.0)
    lt = Lighting.create(ambient=np.maximum(amb, 0.0), suns=[(s, E, angular_diameter_deg)])
    return CrudeResult(lighting=lt, sun_direction=s, method=method, n_sun=int(sun.sum()), n_shade=int(shade.sum()))
