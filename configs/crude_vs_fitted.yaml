# Crude (the paper's section 5) vs fitted (optimistix) light estimation.
#   relightjax run configs/crude_vs_fitted.yaml       (paths relative to this file)
kind: crude_vs_fitted
bundles:
  - bundled:demo                  # the bundled Mitsuba scene
  - ../outputs/validation         # python experiments/make_validation_scene.py (skipped if absent)
conditions:                       # photo degradations applied before estimation
  - {name: clean}
  - {name: noise_1pct, noise: 0.01}
  - {name: noise_3pct, noise: 0.03}
  - {name: jpeg_90, jpeg: 90}
  - {name: jpeg_70, jpeg: 70}
fits:                             # fitted variants (calibrate.card_pixels / fit_lighting options)
  - {name: fit, indirect: scene}  # the default: the card's bounce light gathered from the photo
  - {name: fit_paper, indirect: none, conditions: [clean]}   # the paper's model: bounce taken for sky
  - {name: fit_ground, indirect: ground, conditions: [clean]}  # view factors (1 +- n.u)/2, observed ground
  - {name: fit_creases, indirect: scene, margin: 1, face_margin: 1, conditions: [clean]}  # edge pixels dropped
margin: 0                         # card pixels dropped within this many px of the card's outline
face_margin: 0                    # ... and of the creases between its faces
variants:                         # re-rendered with Mitsuba (outputs/crude_vs_fitted/variants), clean photo
  - {name: demo_card_0.15, builder: demo, card_size: 0.15}   # the bundled card is 0.3 m
  - {name: demo_card_0.6, builder: demo, card_size: 0.6}
  - name: demo_direct_only        # path depth 2: no bounce light at all - separates model from fit error
    builder: demo
    max_depth: 2
    targets: false
    fits:
      - {name: fit_sky, indirect: sky}       # the model of this photo: the sky's occlusion, no bounce
      - {name: fit, indirect: scene}
      - {name: fit_paper, indirect: none}
seed: 0
sun_samples: 64                   # bake of I_o for the relighting comparison
output: ../outputs/crude_vs_fitted   # the variants' bundle cache (null: inside the run folder)
markdown: ../docs/crude_vs_fitted.md  # the report, between its markers (null: the run folder's copy only)

small:   # relightjax run --small: the bundled demo, the clean photo, the crude estimate (tests/test_runner.py)
  bundles: [bundled:demo]
  conditions: [{name: clean}]
  fits: []                      # the crude estimate only (a fit of the 640x480 card takes ~30 s)
  variants: []
  sun_samples: 2
  output: null
  markdown: null
