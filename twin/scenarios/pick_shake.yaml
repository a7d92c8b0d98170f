# yaml-language-server: $schema=../schemas/scenario.schema.json
# The fault campaign's grasp (python -m twin faults): every phase a fault is injected in, in 13 s.
# A cup with some water is loaded, lifted, held, shaken along x at a moderate speed, held again,
# put down and released.
name: pick_shake
description: >
  The fault campaign's grasp: a cup with 60 g of water loaded, lifted 5 cm, held 1.5 s, shaken
  back and forth along x (4 cm strokes at 0.3 m/s, twice), held, put down and released.
object: cup
mu: 0.6
mass_kg: 0.072
duration_s: 16
control_hz: 30
start:
  gripper_width_mm: 80
steps:
  - {phase: reach, timeout_s: 8}
  - phase: load
    timeout_s: 3
    arm: {moves: [{to: [0, 0, 0.002], speed: 0.01, acceleration: 0.1}]}
  - phase: lift
    arm: {moves: [{to: [0, 0, 0.05], speed: 0.1, acceleration: 0.5}]}
  - {phase: hold, until: duration, duration_s: 1.5}
  - phase: hold
    arm:
      repeat: 2
      moves:
        - {to: [0.04, 0, 0.05], speed: 0.3, acceleration: 1.5}
        - {to: [0.00, 0, 0.05], speed: 0.3, acceleration: 1.5}
  - {phase: hold, until: duration, duration_s: 0.5}
  - phase: replace
    arm: {moves: [{to: [0, 0, 0.001], speed: 0.05, acceleration: 0.3}]}
  - {phase: unload, timeout_s: 3}
  - {phase: release, until: duration, duration_s: 0.5}
