# pre-commit (https://pre-commit.com): `pip install pre-commit && pre-commit install` runs
# these before every commit; CI runs the same checks as tests (tests/test_lint.py), with the
# versions pinned in pyproject.toml's dev extra.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check
      - id: ruff-format
  - repo: local
    hooks:
      - id: mypy
        name: mypy (the public API's type hints)
        entry: python -m mypy
        language: system
        types: [python]
        pass_filenames: false
