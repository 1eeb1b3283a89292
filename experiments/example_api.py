"""The pipeline as composable calls on the bundled scene (docs/experiments.md). Shapes in comments."""
import jax
import jax.numpy as jnp
import numpy as np

from relightjax import (BakeOptions, Lighting, Prepared, Relighter, bake, load_lighting, load_scene,
                        prepare_geometry, rasterize)
from relightjax.demo import demo_scene_path
from relightjax.experiment import scale_scene
from relightjax.pipeline import clip_level_of, estimate_lighting
from relightjax.specular import SpecularParams, glossy_relight

scene = scale_scene(load_scene(demo_scene_path()), 0.5)   # photo (240, 320, 3) float32 linear RGB
m = scene.mesh
geom = prepare_geometry(m.vertices, m.faces, m.face_part)  # T triangles: v0, v1, v2 (T, 3) internal frame
gb = rasterize(geom, scene.camera)                         # tri_id (240, 320) int32, -1 = background;
                                                           # normal, position (240, 320, 3); part (240, 320)
baked = bake(gb, geom, scene.lighting, BakeOptions(sun_samples=16))  # I_o: irradiance (240, 320, 3)
relighter = Relighter.build(scene.photo, gb, geom, baked, clip_level=clip_level_of(scene))  # once per photo

target = load_lighting(demo_scene_path().replace("scene.yaml", "targets/sun_moved.yaml"))
relit, aux = relighter(target, return_aux=True)            # relit (240, 320, 3); aux: irradiance, ratio
print("relit", relit.shape, "ratio range", float(jnp.min(aux["ratio"])), float(jnp.max(aux["ratio"])))

# a lighting is a pytree: differentiate the relit image w.r.t. the sun's RGB irradiance (S=1, 3)
g = jax.grad(lambda e: jnp.mean(relighter(Lighting(target.ambient, target.sun_direction, e,
                                                     target.sun_angular_diameter_deg, target.point_position,
                                                     target.point_intensity))))(target.sun_irradiance)
print("d mean / d sun irradiance", np.asarray(g))          # (1, 3)

# estimate the original lighting from the calibration card instead of trusting the scene file
fitted, info = estimate_lighting(scene, "fit", gb=gb, geom=geom)  # Lighting: ambient (3,), sun_direction (1, 3)
print("fitted sun", np.asarray(fitted.sun_direction[0]), "+-", round(info["sun_std_deg"], 2), "deg")

# section 6: a glossy speaker on top of the ratio map (pipeline.prepare(scene) builds the same Prepared)
prep = Prepared(scene=scene, geometry=geom, gbuffer=gb, bake=baked, relighter=relighter)
spec = SpecularParams.create(m.part_names, {"speaker": {"color": [0.3, 0.3, 0.3], "shininess": 30}})
img, aux = glossy_relight(relighter, prep, target, spec)   # img = aux["diffuse"] + aux["specular"], (240, 320, 3)
print("specular max", float(jnp.max(aux["specular"])))   # the sun alone: no highlight reaches this camera
