# Paper Fig. 5 (section 6): a specular component added during relighting. The speaker gets a
# Blinn-Phong highlight (shadowed with the same shadow rays as the diffuse terms) on top of the
# ratio map. From this camera only the speaker's top face can mirror a light into the lens (the
# wall shadows any sun in that direction), so the glossy target adds a point light there.
name: paper_fig5
scene: bundled:demo
original: given
bake: {sun_samples: 64}
targets:
- bundle:sun_moved        # the sun alone: no highlight reaches the camera, PSNR as in paper_fig1
- name: glossy_point
  ambient: [0.3, 0.3, 0.35]
  lights:
  - {type: sun, direction: [0.749402818601065, -0.16058631827165679, 0.6423452730866271],
     irradiance: [3.0, 2.9, 2.7], angular_diameter_deg: 0.53}
  - {type: point, position: [-1.06, 1.37, 1.37], intensity: [3.0, 3.0, 3.0]}
specular:
  speaker: {color: [0.35, 0.35, 0.35], shininess: 30}
metrics: true
small: {resolution_scale: 0.1, bake: {sun_samples: 2}, interreflection: "off"}   # relightjax run --small (tests/test_runner.py)
