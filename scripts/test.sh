#!/usr/bin/env bash
# The project's test command (README quick start, and what .ci/run calls):
# set up .venv (and Debian's chromium for the browser tests, where this machine can install it),
# lint (ruff), type-check (mypy on controllers/ and twin/), run the test suite, the built wheel from an
# empty directory (scripts/wheel_check.sh), a quick benchmark smoke run and the recording benchmark with
# both reference readers. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
# the hardware extra (ur-rtde, pytac3d 3.3.0.9) so the vendor SDK and HIL tests run, the ray extra so
# the evaluation suite is tested on a local Ray instance, and the foxglove extra for the live view
scripts/setup.sh hardware ray foxglove
if ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "test.sh: installing Debian's chromium for the dashboard's browser tests" >&2
    apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "test.sh: no chromium and cannot install it here; the browser tests will be skipped" >&2
  fi
fi
if ! command -v npm >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "test.sh: installing Debian's nodejs and npm for the checks against Foxglove's packages" >&2
    apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nodejs npm >/dev/null
  else
    echo "test.sh: no npm and cannot install it here; the checks with Foxglove's npm packages are skipped" >&2
  fi
fi
.venv/bin/ruff check .
.venv/bin/ruff format --check controllers
.venv/bin/mypy
.venv/bin/python -m pytest "$@"
bash scripts/wheel_check.sh
.venv/bin/python benchmarks/bench_controllers.py --quick | tail -n 1 > /dev/null
# the recording read back bit-exact by Python's mcap and by @mcap/core (exit 1 otherwise)
.venv/bin/python benchmarks/bench_recording.py --realtime-s 0 | tail -n 1 > /dev/null
echo "test.sh: all checks passed"
