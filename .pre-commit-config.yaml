# pre-commit install   (then every commit runs what .ci/run runs before the tests)
# The hooks run the tools of the project's own environment (.venv: pip install -e '.[test]' ruff==0.17.8 mypy==2.5.0, the versions .ci/run pins), so they need
# no network and check with the very versions CI installs.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff (lint, configured in pyproject.toml)
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format (the layout, configured in pyproject.toml)
        entry: .venv/bin/ruff format --force-exclude --check
        language: system
        types: [python]
      - id: mypy
        name: mypy (framework/, configured in pyproject.toml)
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false
      - id: docs
        name: mkdocs build --strict (the generated reference follows the code)
        entry: .venv/bin/python -m mkdocs build --strict --site-dir /tmp/fw-pre-commit-site
        language: system
        files: ^(docs/|mkdocs.yml|framework/|plugins/)
        pass_filenames: false
