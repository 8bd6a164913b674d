site_name: posetsearch
site_description: Uncertainty-driven structure search for branching Deep Q-Networks
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - How it works: how-it-works.md
  - Using it:
      - Commands: commands.md
      - Outputs: outputs.md
      - Specs: specs.md
      - Spec reference: spec-reference.md
      - The structure file: structure-file.md
      - Tuning with Optuna: tuning.md
      - On a cluster: cluster.md
      - Resuming and reliability: reliability.md
  - Reference:
      - CLI: cli.md
      - Python API: api.md
  - Results:
      - Reproducing the paper: reproducing.md
      - Performance: performance.md
      - Development record: development-record.md
  - Development:
      - Architecture: architecture.md
      - Contributing: contributing.md
plugins:
  - search
  - mkdocs-typer2
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            heading_level: 2
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
