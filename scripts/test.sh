#!/usr/bin/env bash
# The project's test command (README quick start, and what .ci/run calls):
# set up .venv, lint (ruff), type-check (mypy on controllers/), run the test suite and a
# quick benchmark smoke run. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check controllers
.venv/bin/mypy
.venv/bin/python -m pytest "$@"
.venv/bin/python benchmarks/bench_controllers.py --quick | tail -n 1 > /dev/null
echo "test.sh: all checks passed"
