"""The demo ghost's interior: our direct and indirect irradiance against Mitsuba's, on a crop.

    python experiments/demo_ghost_split.py [--cache outputs/demo_ghost_split]

Renders the ghost's bounding box (docs/interreflection.md, Limits) with Mitsuba: path depth 6
(the bundle's) and unbounded at 1,024 spp, ``direct`` at 256 spp and a white-albedo ``direct``
(albedo = direct / white direct), for ``sun_moved`` and the original lighting (~5 min a render
at load 12 on 2 cores; cached as .npy). Prints the means over the interior (the ghost eroded by
2 pixels) of D and E (Mitsuba: ``pi (path - direct) / albedo``) beside ours with the mode on.
Reads the Relighter's indirect term alone (``Relighter.indirect_irradiance``).
"""
import argparse
import json
import os
import sys
import time

import numpy as np
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import make_demo_scene as mds
from relightjax.demo import demo_scene_path
from relightjax.pipeline import prepare
from relightjax.reference import mitsuba as rm
from relightjax.reference import mitsuba_dict as md
from relightjax.reference.demo_ghost import ghost_mask
from relightjax.scene import load_lighting, load_scene
from scipy import ndimage
import jax

ap = argparse.ArgumentParser()
ap.add_argument("--cache", default="outputs/demo_ghost_split")
C = ap.parse_args().cache
os.makedirs(C, exist_ok=True)
sc = load_scene(demo_scene_path()); root = os.path.dirname(demo_scene_path())
lt = load_lighting(os.path.join(root, "targets", "sun_moved.yaml"))
p = prepare(sc, interreflection="on")
H, W = p.gbuffer.shape
ghost = ghost_mask(p, sc, lt)
inner = ndimage.binary_erosion(ghost, iterations=2)
ys, xs = np.nonzero(inner)
y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
print("crop", x0, y0, x1 - x0, y1 - y0, "inner px", inner.sum())
out, aux = p.relighter(lt, return_aux=True)
I_r = np.asarray(aux["irradiance"])
r = p.relighter
E = np.asarray(jax.jit(lambda r, l: r.indirect_irradiance(l))(r, lt))[:, :H * W].T.reshape(H, W, 3)
D = I_r - E
# original
I_o = np.asarray(p.relighter(sc.lighting, return_aux=True)[1]["irradiance"])
E_o = np.asarray(jax.jit(lambda r, l: r.indirect_irradiance(l))(r, sc.lighting))[:, :H * W].T.reshape(H, W, 3)

orig_sensor = md.sensor
def crop_sensor(cam, spp, sampler=None, seed=0):
    s = orig_sensor(cam, spp, sampler, seed)
    s["film"].update({"crop_offset_x": int(x0), "crop_offset_y": int(y0), "crop_width": int(x1 - x0), "crop_height": int(y1 - y0)})
    return s
rm.sensor = crop_sensor
desc = mds.demo_scene(640, 480)
def R(name, **kw):
    f = os.path.join(C, name + ".npy")
    if not os.path.isfile(f):
        t = time.perf_counter()
        np.save(f, rm.render(desc, **kw)); print(name, time.perf_counter() - t, flush=True)
    return np.load(f)
tgt = desc.targets["sun_moved"]
path6 = R("path6", lighting=tgt, spp=1024, max_depth=6)
pathinf = R("pathinf", lighting=tgt, spp=1024, max_depth=-1)
direct = R("direct", lighting=tgt, spp=256, integrator="direct")
wdirect = R("wdirect", lighting=tgt, spp=256, integrator="direct", white=True)
o_path6 = R("o_path6", lighting=desc.original, spp=1024, max_depth=6)
o_direct = R("o_direct", lighting=desc.original, spp=256, integrator="direct")
# albedo = direct / white-direct (both direct; same lighting)
rho = direct / np.maximum(wdirect, 1e-9)
m = inner[y0:y1, x0:x1]
def mean(a): return a[m].mean(0)
Dm = np.pi * wdirect
Em6 = np.pi * (path6 - direct) / rho
Eminf = np.pi * (pathinf - direct) / rho
Eo_m = np.pi * (o_path6 - o_direct) / rho
Do_m = np.pi * o_direct / rho
cr = lambda a: a[y0:y1, x0:x1]
res = dict(
    rho=mean(rho), D_mitsuba=mean(Dm), D_ours=mean(cr(D)), E_mitsuba_depth6=mean(Em6), E_mitsuba_inf=mean(Eminf),
    E_ours=mean(cr(E)), Eo_mitsuba=mean(Eo_m), Eo_ours=mean(cr(E_o)), Do_mitsuba=mean(Do_m), Do_ours=mean(cr(I_o - E_o)),
    relit_over_truth=mean(cr(np.asarray(out))) / mean(path6),
)
for k, v in res.items(): print(f"{k:18s}", np.round(v, 4))
json.dump({k: v.tolist() for k, v in res.items()}, open(os.path.join(C, "res.json"), "w"))
