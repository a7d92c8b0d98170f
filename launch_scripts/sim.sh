#!/usr/bin/env bash
# The main job: set up what is missing, then run the default scenario (cup_watering) on the
# PyBullet twin in real time with the live dashboard, and keep the dashboard up afterwards
# (press start or reset in it to run again; Ctrl-C quits).
#
#   bash launch_scripts/sim.sh [--scenario shake] [--backend sim] [any `python -m twin run` flag]
#
# The backend is chosen with --backend (sim is the default); launch_scripts/rig.sh and
# launch_scripts/hil.sh are the siblings for the real rig and the hardware-in-the-loop emulators.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh >&2
PORT=${PORT:-8080}
echo "sim: starting the twin with the recommended stack (field estimator, catch controller; --stack paper for the paper's); open the dashboard at http://localhost:${PORT} (printed again below)" >&2
exec .venv/bin/python -m twin run --backend sim --scenario cup_watering --realtime --headless \
  --dashboard --port "${PORT}" --linger "$@"
