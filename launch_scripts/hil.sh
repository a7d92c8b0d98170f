#!/usr/bin/env bash
# Hardware in the loop: the real backend (Tac3D UDP receiver, Robotiq socket client, ur_rtde) against
# the twin served on all three wires on loopback (Tac3D UDP stream, Robotiq URCap server, a UR
# controller: RTDE 30004, the script ports, the dashboard server 29999). Real time, about 15 s.
#
#   bash launch_scripts/hil.sh [--tactile-source vendor] [--summary hil.json] [--dashboard]
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh hardware >&2
exec .venv/bin/python -m twin hil --scenario cup_watering "$@"
