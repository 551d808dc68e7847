# pre-commit install: the linter of CI (.ci/run) before each commit
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8
    hooks:
      - id: ruff
