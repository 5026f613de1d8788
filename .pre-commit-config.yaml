# pre-commit install  (then every commit runs what `make lint` and CI run)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-format
      - id: ruff
