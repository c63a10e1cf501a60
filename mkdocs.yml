site_name: camobs-jax
site_description: Differentiable JAX toolkit for online camera calibration by nonlinear observers (Fang et al. 2011)
docs_dir: docs
exclude_docs: |
  _hooks/
  README.proposed.md
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/_hooks/generate.py
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/_hooks/griffe_rst.py:RestToMarkdown
            docstring_style: google
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            heading_level: 3
            members_order: source
            show_signature_annotations: false
            separate_signature: true
            filters: ["!^_"]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - Regenerate the paper's figures: tutorials/paper-figures.md
      - Gain sweeps and Monte Carlo studies: tutorials/sweeps.md
      - Tune gains: tutorials/tune.md
      - Calibrate a camera from a video and its gyro log: tutorials/video.md
  - Explanations:
      - Why the differences lose the information: explanations/differences.md
      - The pixel EKF: explanations/ekf.md
      - Estimators against the bound: explanations/bound.md
      - Layout and the Python API: explanations/layout.md
  - Reference:
      - Python API: reference/api.md
      - Command line: reference/cli.md
      - Configuration: reference/config.md
      - File formats: reference/formats.md
  - Measured results: results.md
  - Development: development.md
