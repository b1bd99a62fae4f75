site_name: cpa-gym
site_description: The Constant Pitch Angle bicycle as a validated model and a Gymnasium benchmark
repo_name: cpa-gym
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - Tasks:
      - CPABicycle-v1: tasks/CPABicycle-v1.md
      - CPABicycleFullRange-v1: tasks/CPABicycleFullRange-v1.md
      - CPABicyclePath-v0: tasks/CPABicyclePath-v0.md
      - CPABicycle-v0: tasks/CPABicycle-v0.md
      - CPABicycleFullRange-v0: tasks/CPABicycleFullRange-v0.md
  - Using the environments: using.md
  - The model and its validation: model.md
  - Integration: integration.md
  - Self-stability and analysis: analysis.md
  - Roads with friction: friction.md
  - Actuators, sensors and robustness: robustness.md
  - Agents and results: agents.md
  - Reaching the ceiling: optimum.md
  - Following a path: paths.md
  - Agents on the -v0 tasks: agents-v0.md
  - How the shipped policies were chosen: selection.md
  - Benchmarks: benchmarks.md
  - Scaling out: scaling.md
  - Reliability and security: reliability.md
  - Figures: figures.md
  - API reference: api.md
  - Changelog: changelog.md
hooks:
  - docs/hooks.py
markdown_extensions:
  - tables
  - admonition
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            members_order: source
