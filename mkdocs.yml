# The documentation site: `mkdocs build --strict` (tests/test_docs.py builds it with warnings as errors).
site_name: relightjax
site_description: Differentiable JAX toolkit for model-based image relighting (after Madsen & Laursen)
docs_dir: docs
theme:
  name: readthedocs
  navigation_depth: 3
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
plugins:
  - search
  # the notebooks in docs/notebooks as rendered pages with their stored outputs (the test suite
  # executes them: tests/test_notebooks.py), not raw .ipynb downloads
  - mkdocs-jupyter:
      execute: false
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]
nav:
  - Home: index.md
  - Method and modules: method.md
  - Scene and lighting formats: formats.md
  - Command line: cli.md
  - Calibrate a photo: calibrate_photo.md
  - Experiments and presets: experiments.md
  - Light estimation: calibration.md
  - Validation against Mitsuba: validation.md
  - Accuracy: accuracy.md
  - Interreflection: interreflection.md
  - Crude vs fitted: crude_vs_fitted.md
  - Performance: performance.md
  - Interactive viewer: viewer.md
  - Stability: stability.md
  - API reference: api.md
  - Notebooks:
      - Relight walkthrough: notebooks/relight_walkthrough.ipynb
      - Calibrate a photo: notebooks/calibrate_photo.ipynb
      - Crude vs fitted: notebooks/crude_vs_fitted.ipynb
