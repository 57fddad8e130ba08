# ruff lint and ruff format, with the ruff installed in the environment (`pip install -e ".[test]"`):
# local hooks, language: system, so pre-commit needs no network. Enable with `pre-commit install`;
# run on the whole tree with `pre-commit run --all-files`. Settings: pyproject.toml ([tool.ruff*]).
# --force-exclude applies the configured excludes (*.ipynb, and *.md for the formatter) to the files
# pre-commit passes, as `ruff check .` and `ruff format --check .` do.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
