# pre-commit install   (hooks run the tools the test extras install; no hook downloads anything)
repos:
  - repo: local
    hooks:
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: system
        types: [python]
      - id: ruff-check
        name: ruff check
        entry: ruff check --fix
        language: system
        types: [python]
      - id: mypy-contract
        name: mypy (contract modules)
        entry: .ci/mypy
        language: system
        pass_filenames: false
        files: ^lookout/[a-z_]+\.py$
      - id: import-linter
        name: import-linter layer contracts
        entry: .ci/lint-imports
        language: system
        pass_filenames: false
        types: [python]
