#!/usr/bin/env bash
# Hardware in the loop: the real backend (Tac3D UDP receiver, Robotiq socket client, the ur_rtde
# interface) against the twin served as emulators on 127.0.0.1 (Tac3D UDP stream, Robotiq URCap
# server; the arm through a ur_rtde-shaped adapter: RTDE itself is not emulated). Real time, about 15 s.
#
#   bash launch_scripts/hil.sh [--tactile-source vendor] [--summary hil.json] [--dashboard]
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh hardware >&2
exec .venv/bin/python -m twin hil --scenario cup_watering "$@"
