# pre-commit install: ruff's lint and format and the layers contract on every commit (as .ci/run).
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8
    hooks:
      - id: ruff
      - id: ruff-format
  - repo: local
    hooks:
      - id: lint-imports
        name: the layers contract (.importlinter)
        entry: lint-imports
        language: system
        pass_filenames: false
        types: [python]
      - id: mypy
        name: the type check of the control core ([tool.mypy])
        entry: mypy
        language: system
        pass_filenames: false
        types: [python]
