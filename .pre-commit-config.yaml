# pre-commit install  (then ruff runs on every commit; CI-equivalent: python -m ruff check .)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.6.9
    hooks:
      - id: ruff
