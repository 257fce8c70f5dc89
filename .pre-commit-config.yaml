# Lint, format and type-check before each commit:  .venv/bin/pre-commit install
# Every hook is local and runs the tools of the project's venv (./dev setup installs them with the
# test extra), so the versions are those of pyproject.toml and nothing is fetched from the network.
# The settings are pyproject.toml's ([tool.ruff], [tool.mypy]).  By hand: .venv/bin/pre-commit run --all-files
default_install_hook_types: [pre-commit]
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: mypy
        name: mypy (the core, as configured)
        entry: .venv/bin/mypy
        language: system
        # Whole-program: mypy checks [tool.mypy] files whichever file changed.
        pass_filenames: false
        files: ^(sketchfit/.*\.py|pyproject\.toml)$
        require_serial: true
