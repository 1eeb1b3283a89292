# Interreflection experiment: relighting with interreflection off / on / auto against Mitsuba
# (python experiments/interreflection.py). Render settings as configs/accuracy.yaml, so the
# bundles under outputs/accuracy/ are shared with the accuracy report.
resolution: [640, 480]
spp: 256
white_spp: 64
aux_spp: 64
max_depth: -1
seed: 0
noise_seed: 1
variant: null
direct_world: true
out_dir: outputs/accuracy
json: outputs/accuracy/interreflection.json
markdown: docs/interreflection.md   # the tables between its <!-- tables --> markers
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
