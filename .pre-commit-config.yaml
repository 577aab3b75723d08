# The same checks as .ci/run, with the tools that `pip install -e ".[lint]"` put in .venv
# (local hooks: nothing is downloaded). Install: .venv/bin/pip install pre-commit &&
# .venv/bin/pre-commit install; run on everything: .venv/bin/pre-commit run --all-files
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
        files: ^(norml|tests|benchmarks|scripts)/
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --force-exclude
        language: system
        types: [python]
        files: ^(norml|tests|benchmarks|scripts)/
      - id: mypy
        name: mypy (norml/)
        entry: .venv/bin/mypy
        language: system
        types: [python]
        files: ^norml/
        pass_filenames: false  # mypy checks the files named in pyproject.toml
