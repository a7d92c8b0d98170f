#!/usr/bin/env bash
# The real rig: run a scenario on the UR5e + Robotiq 2F-85 + two Tac3D sensors that a rig YAML
# points at (configs/rig.example.yaml documents every key). The robot moves only with
# --i-understand-the-robot-will-move (or confirm_motion: true in the YAML); --dry-run connects and
# reads everything but never writes.
#
#   bash launch_scripts/rig.sh RIG.yaml --dry-run [--scenario cup_watering] [--dashboard]
#   bash launch_scripts/rig.sh RIG.yaml --i-understand-the-robot-will-move [--summary s.json]
#
# Needs the hardware extra (ur_rtde; pytac3d for tactile.source: vendor), installed below.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -lt 1 ] || [ ! -f "$1" ]; then
  echo "usage: $0 RIG.yaml [--dry-run | --i-understand-the-robot-will-move] [python -m twin rig flags]" >&2
  exit 2
fi
RIG=$1; shift
scripts/setup.sh hardware >&2
exec .venv/bin/python -m twin rig "$RIG" --scenario cup_watering "$@"
