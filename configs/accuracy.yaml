# Accuracy experiment: relightjax vs Mitsuba 3 ground truth (python experiments/accuracy.py).
# Bundles under out_dir are reused when these render settings and the scene description are
# unchanged (a fingerprint in each bundle's reference.json); anything else re-renders them.
resolution: [640, 480]
spp: 256              # photo and ground truths; Mitsuba's ldsampler wants a square power of two
white_spp: 256        # the all-white direct renders of the oracle
max_depth: -1         # unbounded paths (Russian roulette): no missing bounces in the room
seed: 0
noise_seed: 1         # second render of the original lighting: the Monte Carlo noise floor
variant: null         # null: llvm_ad_rgb if it works here, else scalar_rgb
direct_world: true    # direct-integrator renders (no interreflection) for the error budget
out_dir: outputs/accuracy
json: outputs/accuracy/accuracy.json
markdown: docs/accuracy.md
figure: docs/accuracy_errors.png
bake:                 # relightjax.bake.BakeOptions of the per-pixel bake
  sun_samples: 64
  sky_samples: 0      # the paper's constant ambient
  seed: 0
vertex:               # the paper's per-vertex variant (vertex.build_vertex_relighter)
  enabled: true
  min_level: 2
  max_level: 6
  tol: 0.05
  sun_samples: null   # null: the bake's
scenes:
  courtyard: {}
  room: {}
  clutter:
    # 22,350 triangles: our shadow test is linear in triangles (no acceleration structure yet,
    # issue 5), ~2.7 s per sun sample at 640x480 on 2 cores. The 0.53 deg penumbra is under a
    # pixel wide at this scale, so 16 samples lose nothing visible.
    bake: {sun_samples: 16}
    vertex: {sun_samples: 4}
