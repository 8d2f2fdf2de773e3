# pre-commit install   (then every commit runs these; `pre-commit run --all-files` runs them by hand)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.8.4
    hooks:
      - id: ruff
        args: [--fix]
  - repo: local
    hooks:
      - id: import-linter
        name: import contract (layers)
        entry: lint-imports
        language: system
        pass_filenames: false
        types: [python]
