# Paper Fig. 1: the photo relit with the sun moved to the other side of the scene.
name: paper_fig1
scene: bundled:demo
original: given
bake: {sun_samples: 64, sky_samples: 0, seed: 0}
targets:
- bundle:sun_moved        # the bundle's targets/sun_moved.yaml; PSNR against gt/sun_moved.exr
metrics: true
small: {resolution_scale: 0.1, bake: {sun_samples: 2}, interreflection: "off"}   # relightjax run --small (tests/test_runner.py)
