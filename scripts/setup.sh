#!/usr/bin/env bash
# Create .venv (Python 3.11) and install the project with its dev extra and any extras named. Idempotent:
# a run reinstalls only when the build files changed or an extra is new. Usage: scripts/setup.sh [extra ...]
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
# one marker: the hash of the build files and the extras installed with them. A request for extras
# already installed (sim.sh's none after test.sh's hardware, ray and foxglove) installs nothing; a new
# extra installs the union, so the commands never undo each other's install.
want=(dev "$@")
hash=$(cat pyproject.toml setup.py | sha1sum | cut -c1-12)
marker=.venv/.installed
have=()
if [ -f "$marker" ] && [ "$(head -n 1 "$marker")" = "$hash" ]; then
  mapfile -t have < <(tail -n +2 "$marker")
fi
missing=0
for e in "${want[@]}"; do
  printf '%s\n' "${have[@]}" | grep -qx -- "$e" || missing=1
done
if [ "$missing" = 1 ]; then
  mapfile -t all < <(printf '%s\n' "${have[@]}" "${want[@]}" | grep -v '^$' | sort -u)
  extras=$(IFS=,; echo "${all[*]}")
  .venv/bin/python -m pip install -q --upgrade pip 2>&1 | grep -v "is ignored" || true
  # setuptools' editable-install notice (ten lines, every time) is not ours to act on
  .venv/bin/python -m pip install -q -e ".[${extras}]" 2>&1 \
    | grep -v -e "is ignored" -e "BuildBackendWarning" -e "^ *!!" -e "^ *\*\*\*" -e "Please be careful" \
      -e "name as your package" -e "with strategy, WheelFile" -e "^ *$" || true
  .venv/bin/python -c "import controllers, twin, numpy, numba, pybullet, viser, filterpy, yaml" 2>/dev/null \
    || { echo "setup: installation failed" >&2; exit 1; }
  rm -f .venv/.installed-*
  { echo "$hash"; printf '%s\n' "${all[@]}"; } > "$marker"
fi
# the compiled kernels (the twin's tactile patches and its steps between frames, the field-aware
# model's per-frame arithmetic): compiled once per machine (tens of seconds), then loaded from
# numba's cache beside their sources. A twin's configure compiles the first two.
.venv/bin/python -c "from twin.backend import make_backend; make_backend('sim').configure({})" \
  || { echo "setup: the twin's kernels did not compile" >&2; exit 1; }
.venv/bin/python -c "from controllers.field_kernel import compile_kernel; compile_kernel()" \
  || { echo "setup: the field model's kernel did not compile" >&2; exit 1; }
echo "setup: .venv ready ($(.venv/bin/python --version))"
