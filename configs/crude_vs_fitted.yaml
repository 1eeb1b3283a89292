# Crude (the paper's section 5) vs fitted (optimistix) light estimation.
#   python experiments/crude_vs_fitted.py configs/crude_vs_fitted.yaml
bundles:
  - relightjax/data/demo          # the bundled Mitsuba scene
  - outputs/validation            # python experiments/make_validation_scene.py (skipped if absent)
conditions:                       # photo degradations applied before estimation
  - {name: clean}
  - {name: noise_1pct, noise: 0.01}
  - {name: noise_3pct, noise: 0.03}
  - {name: jpeg_90, jpeg: 90}
  - {name: jpeg_70, jpeg: 70}
seed: 0
sun_samples: 64                   # bake of I_o for the relighting comparison
output: outputs/crude_vs_fitted   # JSON; the Markdown table goes to docs/crude_vs_fitted.md
markdown: docs/crude_vs_fitted.md
