# yaml-language-server: $schema=../schemas/scenario.schema.json
# The paper's first experiment: a plastic cup with a wet surface, held while water is poured in
# (about 5 s to 8 s), through all seven phases; transported and returned.
name: cup_watering
description: >
  Wet plastic cup through reach, load, lift, hold, replace, unload and release. Water is poured
  during the hold from t = 5 s to t = 8 s: the mass rises from 37 g (10 % full) to 87 g (30 %
  full) while the wetted surface's friction falls from 0.8 to 0.5. After the pour the arm
  carries the cup 15 cm sideways and back, then puts it down.
object: cup
mu: {schedule: [[0.0, 0.8], [5.0, 0.8], [8.0, 0.5]]}
mass_kg: {schedule: [[0.0, 0.037], [5.0, 0.037], [8.0, 0.087]]}
duration_s: 30
control_hz: 30
start:
  gripper_width_mm: 80
steps:
  - {phase: reach, timeout_s: 8}
  - phase: load
    timeout_s: 3
    arm: {moves: [{to: [0, 0, 0.002], speed: 0.01, acceleration: 0.1}]}
  - phase: lift
    arm: {moves: [{to: [0, 0, 0.08], speed: 0.1, acceleration: 0.5}]}
  - {phase: hold, until: duration, duration_s: 7.0}
  - phase: hold
    arm:
      moves:
        - {to: [0.15, 0, 0.08], speed: 0.2, acceleration: 0.5}
        - {to: [0, 0, 0.08], speed: 0.2, acceleration: 0.5}
  - phase: replace
    arm: {moves: [{to: [0, 0, 0.001], speed: 0.05, acceleration: 0.3}]}
  - {phase: unload, timeout_s: 4}
  - {phase: release, until: duration, duration_s: 1.0}
