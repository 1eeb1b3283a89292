# Paper Fig. 3: the original irradiance I_o, the new irradiance I_r and the ratio map I_r / I_o.
name: paper_fig3
scene: bundled:demo
original: given
bake: {sun_samples: 64}
targets:
- bundle:sun_moved
figures: [fig3]           # fig3_sun_moved.png panel plus irradiance_o/_r and ratio EXRs
metrics: true
small: {resolution_scale: 0.1, bake: {sun_samples: 2}, interreflection: "off"}   # relightjax run --small (tests/test_runner.py)
