# Paper Fig. 4: weak ambient light and a point light in the middle of the scene.
name: paper_fig4
scene: bundled:demo
original: given
bake: {sun_samples: 64}
targets:
- bundle:point_light      # ambient [0.05, 0.05, 0.06] + a point light above the middle
figures: [fig3]
metrics: true
small: {resolution_scale: 0.1, bake: {sun_samples: 2}, interreflection: "off"}   # relightjax run --small (tests/test_runner.py)
