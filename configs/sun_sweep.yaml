# The sun circling the scene: azimuth 0..360 degrees (360 excluded) at 35 degrees elevation.
name: sun_sweep
scene: bundled:demo
original: given
bake: {sun_samples: 64}
sweep:
  type: sun_azimuth
  start_deg: 0
  stop_deg: 360
  steps: 36
  elevation_deg: 35
  irradiance: [3.0, 2.9, 2.7]
  ambient: [0.6, 0.7, 0.9]
  angular_diameter_deg: 0.53
  fps: 12
metrics: false
small:   # relightjax run --small (tests/test_runner.py): 3 frames at a tenth of the size
  resolution_scale: 0.1
  bake: {sun_samples: 2}
  interreflection: "off"    # the auto probe costs ~14 s of CPU even at this size (27 s -> 42 s)
  sweep: {type: sun_azimuth, steps: 3, elevation_deg: 35, irradiance: [3.0, 2.9, 2.7], ambient: [0.6, 0.7, 0.9]}
