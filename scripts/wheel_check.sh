#!/usr/bin/env bash
# The package as a user gets it (run by scripts/test.sh): build the wheel, install it, not editable, in a
# fresh venv, and run a scenario with its console script from an empty directory, far from this
# checkout. Then the controllers on the newest Python found here (python3.13, python3.12), where the
# twin cannot go (pybullet ships wheels for CPython 3.11 only): the wheel without its simulator
# dependencies, and the controllers' own tests against it.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# from a copy of the tracked files, so the build leaves nothing in the checkout
mkdir "$work/src"
git ls-files -z controllers twin urdf pyproject.toml setup.py MANIFEST.in README.md LICENSE 2>/dev/null \
  | xargs -0 cp --parents -t "$work/src"
.venv/bin/python -m pip wheel -q --no-deps -w "$work/dist" "$work/src" 2>&1 | grep -v "is ignored" || true
wheel=$(ls "$work"/dist/gentle_grasp-*.whl)
base=$(.venv/bin/python -c 'import sys; print(sys._base_executable)')
"$base" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q "$wheel" 2>&1 | grep -v "is ignored" || true
mkdir "$work/empty"
# the robot description (urdf/ at the top of the tree) travels inside the wheel as twin/urdf/
(cd "$work/empty" && "$work/venv/bin/python" -c '
import sys
from twin.resources import URDF_NAMES, urdf_path
for name in URDF_NAMES:
    p = urdf_path(name)
    assert p.is_file() and "site-packages" in str(p), p
print(f"wheel_check: the wheel carries {len(URDF_NAMES)} URDFs ({urdf_path(URDF_NAMES[0]).parent})")
')
(cd "$work/empty" && "$work/venv/bin/gentle-grasp" run --scenario shake --fast --headless --summary s.json -q)
"$work/venv/bin/python" - "$work/empty/s.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
assert s["scenario"] == "shake" and s["held"] is True, s
print(f"wheel_check: the wheel ran shake from an empty directory: held, grip ratio {s['grip_ratio_median']:.2f}")
PY
newest=""
for cand in python3.13 python3.12 "$(pyenv root 2>/dev/null)"/versions/3.13*/bin/python \
    "$(pyenv root 2>/dev/null)"/versions/3.12*/bin/python; do
  if "$cand" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then newest=$cand; break; fi
done
if [ -z "$newest" ]; then
  echo "wheel_check: no Python newer than 3.11 here; the controllers were checked on 3.11 only" >&2
  exit 0
fi
"$newest" -m venv "$work/venv-new"
"$work/venv-new/bin/python" -m pip install -q --no-deps "$wheel"
# (pip notes that the simulator's dependencies are missing: they are, on purpose)
"$work/venv-new/bin/python" -m pip install -q numpy scipy numba filterpy pytest 2>&1 \
  | grep -v -e "is ignored" -e "which is not installed" -e "dependency conflicts" || true
cp -r "$root/tests" "$work/tests-new"
(cd "$work/tests-new/.." && "$work/venv-new/bin/python" -m pytest -q -p no:cacheprovider \
  tests-new/test_particle_filter.py tests-new/test_field_model.py tests-new/test_field_kernel.py tests-new/test_grasp.py \
  tests-new/test_contact.py tests-new/test_resampling.py tests-new/test_baseline.py | tail -n 1)
echo "wheel_check: the controllers passed their tests on $("$newest" --version)"
