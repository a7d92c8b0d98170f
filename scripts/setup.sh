#!/usr/bin/env bash
# Create .venv (Python 3.11) and install the project with its dev extra. Idempotent: a second
# run only reinstalls when pyproject.toml changed. Usage: scripts/setup.sh [extra ...]
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for cand in python3.11 python3; do
    if command -v "$cand" >/dev/null && "$cand" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      PY=$cand; break
    fi
  done
fi
[ -n "$PY" ] || { echo "setup: need Python 3.11 (set PYTHON=/path/to/python3.11)" >&2; exit 1; }
[ -x .venv/bin/python ] || "$PY" -m venv .venv
extras="dev${1:+,$(IFS=,; echo "$*")}"
stamp=".venv/.installed-$(sha1sum pyproject.toml | cut -c1-12)-${extras//,/_}"
if [ ! -f "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip 2>&1 | grep -v "is ignored" || true
  .venv/bin/python -m pip install -q -e ".[${extras}]" 2>&1 | grep -v "is ignored" || true
  .venv/bin/python -c "import controllers, twin, numpy, numba, pybullet, viser, filterpy, yaml" 2>/dev/null \
    || { echo "setup: installation failed" >&2; exit 1; }
  rm -f .venv/.installed-*; touch "$stamp"
fi
# the compiled kernels (the twin's tactile patches and its steps between frames, the field-aware
# model's per-frame arithmetic): compiled once per machine (tens of seconds), then loaded from
# numba's cache beside their sources. A twin's configure compiles the first two.
.venv/bin/python -c "from twin.backend import make_backend; make_backend('sim').configure({})" \
  || { echo "setup: the twin's kernels did not compile" >&2; exit 1; }
.venv/bin/python -c "from controllers.field_kernel import compile_kernel; compile_kernel()" \
  || { echo "setup: the field model's kernel did not compile" >&2; exit 1; }
echo "setup: .venv ready ($(.venv/bin/python --version))"
