# yaml-language-server: $schema=../schemas/scenario.schema.json
# Pick and place of the catalogue's cup: lift 8 cm, carry 10 cm sideways, put down, release.
name: pick_cup
description: Pick-and-place of the cup with its catalogue friction and mass.
object: cup
duration_s: 25
control_hz: 30
start:
  gripper_width_mm: 85
steps:
  - {phase: reach, timeout_s: 8}
  - phase: load
    timeout_s: 3
    arm: {moves: [{to: [0, 0, 0.002], speed: 0.01, acceleration: 0.1}]}
  - phase: lift
    arm: {moves: [{to: [0, 0, 0.08], speed: 0.1, acceleration: 0.5}]}
  - {phase: hold, until: duration, duration_s: 1.0}
  - phase: hold
    arm: {moves: [{to: [0.10, 0, 0.08], speed: 0.2, acceleration: 0.5}]}
  - phase: replace
    arm: {moves: [{to: [0.10, 0, 0.001], speed: 0.05, acceleration: 0.3}]}
  - {phase: unload, timeout_s: 4}
  - {phase: release, until: duration, duration_s: 1.0}
