# Accuracy experiment: relightjax vs Mitsuba 3 ground truth: relightjax run configs/accuracy.yaml
# (paths are relative to this file; python experiments/accuracy.py is the same run).
kind: accuracy
# Bundles under out_dir are reused when these render settings and the scene description are
# unchanged (a fingerprint in each bundle's reference.json); anything else re-renders them.
# Mitsuba's ldsampler wants a square power of two for every sample count (16, 64, 256, 1024):
# others are silently rounded up.
resolution: [640, 480]
spp: 256              # photo, ground truths and the noise-floor render (path tracing)
white_spp: 64         # the all-white direct renders of the oracle
aux_spp: 64           # the direct-only-world renders (no interreflection)
max_depth: -1         # unbounded paths (Russian roulette): no missing bounces in the room
seed: 0
noise_seed: 1         # second render of the original lighting: the Monte Carlo noise floor
variant: null         # null: llvm_ad_rgb if it works here, else scalar_rgb
direct_world: true    # direct-integrator renders for the error budget
out_dir: ../outputs/accuracy              # the bundle cache (null: inside the run folder)
json: ../outputs/accuracy/accuracy.json   # copies beside the run folder's (null: none)
markdown: ../docs/accuracy.md             # its generated tables, between the markers
figure: ../docs/accuracy_errors.png
bake:                 # relightjax.bake.BakeOptions of the per-pixel bake
  sun_samples: 64
  sky_samples: 0      # the paper's constant ambient
  seed: 0
vertex:               # the paper's per-vertex variant (vertex.build_vertex_relighter)
  enabled: true
  min_level: 2        # uniform 1:4 refinement levels, then adaptive up to max_level
  max_level: 6
  tol: 0.05
  sun_samples: null   # null: the bake's
diagnostics:          # what the ours - oracle gap is made of (soft target shadows, 2x2 pixels)
  enabled: false
  supersample: 2
  soft_targets: true
  sun_samples: 16
scenes:
  courtyard:
    # the ground is two 24 m triangles: uniform level 5 gives 0.75 m elements before refining
    vertex: {min_level: 5, max_level: 7}
    diagnostics: {enabled: true}
  room:
    vertex: {min_level: 4, max_level: 6}
    diagnostics: {enabled: true, soft_targets: false}   # point lamps: no discs
  clutter:
    # 24,150 triangles: our shadow test is linear in triangles (no acceleration structure yet,
    # issue 5), ~2.7 s per sun sample at 640x480 on 2 cores. The 0.53 deg penumbra is at most
    # a pixel wide at this scale, so 16 samples lose nothing visible.
    bake: {sun_samples: 16}
    vertex: {sun_samples: 4}
    # off by default (3 more minutes: 2x2 bakes of 24k triangles); run them with
    # relightjax run configs/accuracy.yaml --set only=[clutter] --set override_diagnostics=true
    #   --set override_vertex=false --set markdown=null --set figure=null
    #   --set json=../outputs/accuracy/clutter_diagnostics.json
    diagnostics: {enabled: false, sun_samples: 4}

small:   # relightjax run --small: 40x30, 4 spp, scalar_rgb (no LLVM), the courtyard only (tests/test_runner.py)
  resolution: [40, 30]
  spp: 4
  white_spp: 4
  aux_spp: 4
  variant: scalar_rgb
  direct_world: false
  out_dir: null
  json: null
  markdown: null
  figure: null
  bake: {sun_samples: 4, sky_samples: 0, seed: 0}
  vertex: {enabled: false}   # the per-vertex build costs more than the rest here
  scenes:
    courtyard: {}
