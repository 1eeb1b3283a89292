# Interreflection experiment: relighting with interreflection off / on / auto against Mitsuba:
# relightjax run configs/interreflection.yaml (paths relative to this file). Render settings as
# configs/accuracy.yaml, so the bundles under outputs/accuracy/ are shared with the accuracy report.
kind: interreflection
resolution: [640, 480]
spp: 256
white_spp: 64
aux_spp: 64
max_depth: -1
seed: 0
noise_seed: 1
variant: null
direct_world: true
out_dir: ../outputs/accuracy                     # the bundle cache (null: inside the run folder)
json: ../outputs/accuracy/interreflection.json   # a copy beside the run folder's (null: none)
markdown: ../docs/interreflection.md   # the tables between its <!-- tables --> markers
bake:
  sun_samples: 64
  sky_samples: 0
  seed: 0
transport: {}          # relightjax.transport.TransportOptions overrides (patches, gather_rays, ...)
scenes:
  room: {}
  colour_room: {}
  window_room: {}
  courtyard: {}
  bright_yard: {}

small:   # relightjax run --small: 40x30, 4 spp, scalar_rgb, the courtyard only (tests/test_runner.py)
  resolution: [40, 30]
  spp: 4
  white_spp: 4
  aux_spp: 4
  variant: scalar_rgb
  direct_world: false
  out_dir: null
  json: null
  markdown: null
  bake: {sun_samples: 4, sky_samples: 0, seed: 0}
  scenes:
    courtyard: {}
