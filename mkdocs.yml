site_name: fw
site_description: A plugin-based experiment framework for identifying robot manipulation anomalies
docs_dir: docs
strict: true
exclude_docs: |
  *.py
  examples/
hooks:
  - docs/hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.suggest
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs/examples]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            docstring_style: sphinx
            show_signature_annotations: true
            separate_signature: true
nav:
  - Home: index.md
  - Tutorials:
      - The first hour: tutorials/first-hour.md
      - Your own robot's data: tutorials/own-data.md
      - Watching a robot with fw monitor: tutorials/monitor.md
  - How-to guides:
      - Write a study file: how-to/study-files.md
      - Write a plugin: how-to/plugins.md
      - Write an encoder: how-to/encoder.md
      - Write a head: how-to/head.md
      - Write a fusion: how-to/fusion.md
      - Write a source: how-to/source.md
      - Write a detector: how-to/detector.md
      - Compare methods with significance: how-to/compare.md
      - Rank a method on the benchmark: how-to/benchmark.md
      - Tune hyperparameters: how-to/tune.md
      - Train beyond one machine: how-to/beyond-one-machine.md
      - Run on several workers or a Ray cluster: how-to/workers.md
      - Import rosbag, LeRobot, HDF5, files: how-to/import.md
      - Open set and simultaneous anomalies: how-to/open-set.md
      - Use fw from Python: how-to/python-api.md
  - Reference:
      - Command line: reference/cli.md
      - Study schema: reference/study.md
      - Plugin catalogue: reference/plugins.md
      - The plugin contract: reference/contract.md
      - Python API: reference/api.md
      - On-disk data format: reference/data-format.md
      - Modules of framework/: reference/modules.md
  - Explanation:
      - Architecture: explanation/architecture.md
      - The thesis' two frameworks in fw: explanation/thesis.md
      - The simulated benchmark: explanation/simulator.md
      - Training on small sets: explanation/training.md
      - How fw watches a robot: explanation/online.md
  - Results:
      - Overview: results/index.md
      - CLUE-AI on the 249-episode set: results/clue-ai.md
      - Thesis tables: results/thesis-tables.md
      - Leaderboard: results/leaderboard.md
      - UCI robot execution failures: results/uci.md
      - Online detection: results/online.md
      - Speed: results/speed.md
