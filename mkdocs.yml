site_name: multihyrl
site_description: MultiHyRL, hybrid (hysteresis-switching) RL for obstacle avoidance under observation attacks, in JAX
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
nav:
  - Home: index.md
  - Method: METHOD.md
  - Command line: CLI.md
  - Python API: PYTHON_API.md
  - Results: RESULTS.md
  - Artefacts: ARTIFACTS.md
  - Layouts: LAYOUTS.md
  - Checkpoints: CHECKPOINTS.md
  - Robustness of inputs: ROBUSTNESS_OF_INPUTS.md
  - Architecture: ARCHITECTURE.md
  - Conventions: CONVENTIONS.md
  - Notes: NOTES.md
  - API reference:
      - api/foundation.md
      - api/env.md
      - api/layouts.md
      - api/learning.md
      - api/hybrid.md
      - api/sim.md
      - api/applications.md
      - api/pipeline.md
hooks:
  - docs/hooks/repository_links.py
exclude_docs: |
  hooks/
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: null  # free-form docstrings that cite the paper's equations
            show_source: false
            members_order: source
            filters: ["!^_"]
            show_submodules: false
            heading_level: 2
markdown_extensions:
  - tables
  - toc:
      permalink: true
