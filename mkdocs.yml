site_name: snocp
site_description: Optimal control with learned, structured neural dynamics (CasADi + PyTorch)
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 2
            members_order: source
            docstring_style: sphinx

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - The pipeline and the problem file: pipeline.md
  - Your own system: own-system.md
  - Running on a cluster or a GPU: cluster.md
  - Tuning and troubleshooting: troubleshooting.md
  - Architecture: architecture.md
  - Bad input messages: errors.md
  - Shipped problems:
      - Two-link arm: arm_reach.md
      - Cart-pole swing-up: cartpole_swingup.md
      - Mountain car: mountain_car.md
      - Double inverted pendulum on a cart: double_pendulum_balance.md
      - High-dimensional systems (N-link chains): high-dimensional.md
  - Results: results.md
  - Performance: performance.md
  - Seed sweeps: seed-sweeps.md
  - Do A, B approximate the Jacobians?: jacobians.md
  - Studies:
      - studies/index.md
      - Why the structured mode is an SQP: studies/structured-sqp.md
      - The 10-link chain's road to its settings: studies/chain-n10.md
      - Solver backends: studies/solvers.md
      - MPPI, tuned as its users would: studies/mppi.md
      - Which model the aggregation rounds hand on: studies/aggregation-selection.md
  - API reference: api.md
  - Changelog: changelog.md
