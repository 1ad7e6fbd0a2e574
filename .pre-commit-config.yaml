# pre-commit install   (then ruff lints and formats, and mypy checks, every commit)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
  - repo: local
    hooks:
      - id: mypy
        name: mypy (the settings of pyproject.toml)
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
