name: ci
on:
  push:
    branches: [main]
  pull_request:

jobs:
  test:
    runs-on: ubuntu-latest
    timeout-minutes: 30
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
          cache: pip
          cache-dependency-path: pyproject.toml
      - name: Install (CPU build of torch, as in the README)
        run: |
          python -m pip install --upgrade pip
          pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
          pip install -e ".[dev]"
      - name: Lint, format and type checks
        run: |
          ruff check .
          ruff format --check .
          mypy covis_lightning
      - name: Tests (the README's test command)
        run: python -m pytest
      - name: Slow tests
        if: github.event_name == 'push'
        run: python -m pytest -m slow
