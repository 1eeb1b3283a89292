# Run time against error: relightjax run configs/runtime_vs_error.yaml (paths relative to this file)
# Relighting error against Mitsuba ground truth versus bake time and per-frame time, one knob at
# a time around a baseline (per pixel, full resolution, hard sun in the frame, constant ambient).
# `relightjax run configs/runtime_vs_error.yaml --small` runs the `small` block below (CI, < 1 min;
# tests/test_runtime_vs_error.py), writing into its run folder only.
kind: runtime_vs_error

# Mitsuba bundles: these are configs/accuracy.yaml's render settings, so the bundles
# the accuracy experiment left in outputs/accuracy/ are reused in place (checked by fingerprint,
# never modified); otherwise they are rendered once into out_dir/bundles and reused from then on
render: {resolution: [640, 480], spp: 256, white_spp: 64, aux_spp: 64, max_depth: -1, seed: 0,
         noise_seed: 1, variant: null, direct_world: true}
reuse_dirs: [../outputs/accuracy]
out_dir: ../outputs/runtime_vs_error   # bundles rendered here (null: inside the run folder)
json: ../docs/performance_runtime_vs_error.json   # copies beside the run folder's (null: none)
figure: ../docs/performance_runtime_vs_error.png
markdown: ../docs/performance.md      # only the part between the runtime-vs-error markers
frames: 15                          # timed frames per target after the compile call (median)
frame_budget_s: 8.0                 # ... or fewer (at least 2) once they have taken this long
bake_repeat_max_s: 40.0             # bakes quicker than this cold are run again and timed warm
base: {sun_samples: 64, sky_samples: 0, seed: 0}
grid:
  bake_sun_samples: [1, 4, 16, 64, 256]
  per_vertex: [[2, 4], [3, 5], [4, 6]]   # (min_level, max_level) of vertex.build_vertex_relighter
  vertex_tol: 0.05
  vertex_sun_samples: null               # null: the baseline's
  resolution: [0.25, 0.5, 1.0]           # the image made at 1/k of 640x480 (photo box-averaged k x k)
  ratio_upsampled: [0.25, 0.5]           # the ratio made at 1/k, upsampled, times the full photo
  frame_soft_sun: [4, 16]                # sun-disc samples of a new sun in the frame (1 = hard)
  bake_sky_samples: [16, 64]             # sky occlusion in the bake (0 = the paper's constant ambient)
scenes:
  courtyard:
    # the ground is two 24 m triangles: it needs a few uniform levels before refining
    grid: {per_vertex: [[3, 5], [4, 6], [5, 7]], interreflection_patches: [512, 2048]}
  room:
    # two point lamps, no sun: the sun-sample and soft-sun families do not apply. A closed
    # room sees no sky: sky occlusion zeroes the ambient that stands for its interreflection
    grid: {per_vertex: [[2, 4], [3, 5], [4, 6]], bake_sky_samples: [16],
           # interreflection on (relightjax.transport) at these patch counts: the accuracy the
           # patch count buys against its precompute and frame time
           interreflection_patches: [256, 512, 1024, 2048, 4096]}
  clutter:
    # 24,148 triangles: the shadow test goes through relightjax.accel's index (pixels only; the
    # per-vertex samples get none), so bakes and frames cost seconds, not minutes. The per-vertex
    # builds cost 30-60 s each: 3 frames per target, 16 bake sun samples as in configs/accuracy.yaml
    base: {sun_samples: 16}
    frames: 3
    bake_repeat_max_s: 20.0
    grid:
      per_vertex: [[1, 3], [2, 4], [2, 5]]
      vertex_sun_samples: 4
      frame_soft_sun: [4, 16]
      bake_sky_samples: [16, 64]

small:   # --small: 80x60, 16 spp, Mitsuba scalar_rgb (no LLVM), the courtyard only
  render: {resolution: [80, 60], spp: 16, white_spp: 16, aux_spp: 16, max_depth: -1, seed: 0,
           noise_seed: 1, variant: scalar_rgb, direct_world: false}
  reuse_dirs: []
  out_dir: null                 # bundles, JSON, figure and the Markdown section in the run folder
  json: null
  figure: null
  markdown: null
  frames: 3
  base: {sun_samples: 4, sky_samples: 0, seed: 0}
  grid:
    bake_sun_samples: [1, 4]
    per_vertex: [[2, 3]]
    vertex_tol: 0.05
    vertex_sun_samples: null
    resolution: [0.5, 1.0]
    ratio_upsampled: [0.5]
    frame_soft_sun: [4]
    bake_sky_samples: [8]
    interreflection_patches: [64]
  scenes:
    courtyard: {}
