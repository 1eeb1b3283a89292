# Relight with an ESTIMATED original lighting (the optimistix fit from the calibration card)
# instead of the scene's given one; compare the PSNRs with paper_fig1 / paper_fig4 (given),
# and rerun with --set original=crude for the paper's crude estimate.
name: crude_vs_fitted_run
scene: bundled:demo
original: fit
bake: {sun_samples: 64}
targets:
- bundle:sun_moved
- bundle:point_light
- bundle:sunset
metrics: true
# --small: the crude estimate (a fit costs minutes on a loaded machine; tests/test_presets.py runs it)
small: {original: crude, resolution_scale: 0.25, bake: {sun_samples: 2}, interreflection: "off",
        targets: [bundle:sun_moved]}
