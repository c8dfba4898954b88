site_name: dsact
site_description: DSAC-T (Distributional Soft Actor-Critic with Three Refinements) in JAX
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    primary: indigo
nav:
  - Home: index.md
  - Using dsact:
      - Command line: cli.md
      - Python API: api.md
      - Run directories and reliability: runs.md
      - "Scaling: Ray, EnvPool, GPU": scaling.md
      - "Images: CarRacing": images.md
      - The robot:
          - The robot application: robot.md
          - "Reward studies, v0-v3": robot-rewards.md
          - "Reward studies, v4-v7": robot-paths.md
          - Deploying a robot policy: robot-deployment.md
  - The algorithm:
      - DSAC-T, line by line: algorithm.md
      - What is implemented: implementation.md
  - Evidence:
      - The paper's experiments: experiments.md
      - Benchmarks:
          - benchmarks/README.md
          - "MuJoCo at 100k env steps": benchmarks/mujoco-100k.md
          - "fast against CrossQ-256": benchmarks/fast.md
          - "Against SBX and SB3": benchmarks/peers.md
          - "Discrete actions": benchmarks/discrete.md
          - "sample-efficient against SB3": benchmarks/sample-efficient.md
          - "The authors' code": benchmarks/authors.md
          - "The defaults grid": benchmarks/defaults.md
          - "Reward scale": benchmarks/reward-scale.md
          - "BipedalWalker-v3": benchmarks/bipedalwalker.md
      - Measured figures: measurements.md
      - Pendulum evaluation states: pendulum_eval_states.md
  - Testing: testing.md
  - API reference: reference.md
  - Changelog: changelog.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.arithmatex
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2
hooks:
  - tools/docs_roles.py
validation:
  links:
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
exclude_docs: |
  *.csv
  *.json
