site_name: fejgraph
site_description: Consistent sliding-window (fixed-lag) estimation on GTSAM with First-Estimates Jacobians
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  gen_pages.py
  figures/*_summary.md

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - First-Estimates Jacobians: concepts/fej.md
      - The marginal prior: concepts/marginal-prior.md
      - Marginalization policies: concepts/policies.md
      - Estimator variants: concepts/variants.md
      - NEES and its conventions: concepts/nees.md
      - Charts and nullspaces: concepts/charts.md
      - Observability monitor: concepts/observability.md
  - Guides:
      - The studies and their outputs: guide/studies.md
      - FEJ for your own GTSAM factors: guide/drop-in.md
      - Python API walkthrough: guide/python.md
      - Viewer: guide/viewer.md
      - Packaged data: guide/data.md
  - Notebooks:
      - Overview: notebooks.md
      - VO consistency: notebooks/vo_consistency.ipynb
      - Nullspace: notebooks/nullspace.ipynb
      - VINS policies: notebooks/vins_policies.ipynb
      - Drop-in fixed-lag smoother: notebooks/fixed_lag_drop_in.ipynb
      - EuRoC real data: notebooks/euroc_real_data.ipynb
      - GNSS/INS on KITTI: notebooks/gnss_ins_kitti.ipynb
      - Rerun viewer: notebooks/rerun_viewer.ipynb
  - Reproduced results: results.md
  - Reference:
      - Command line: cli.md
      - API: api/index.md
      - "API: estimator": api/estimator.md
      - "API: factors": api/factors.md
      - "API: front ends": api/frontend.md
      - "API: estimator back ends": api/backends.md
      - "API: metrics and diagnostics": api/metrics.md
      - "API: data, I/O and figures": api/io.md
      - "API: studies and simulations": api/sims.md
      - "API: real data": api/realdata.md

plugins:
  - search
  - gen-files:
      scripts:
        - docs/gen_pages.py
  - mkdocs-jupyter:
      execute: false
      include_source: true
      ignore_h1_titles: true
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
            filters: ["!^_"]
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

validation:
  nav:
    omitted_files: info
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: warn
