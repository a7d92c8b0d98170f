# yaml-language-server: $schema=../schemas/scenario.schema.json
# The paper's second experiment: a soft toy held while the arm accelerates and decelerates
# repeatedly. The moves are ur_rtde moveL calls with speed 3.0 m/s and acceleration 3.0 m/s^2,
# as the paper gives them; over 0.3 m strokes the trapezoid never reaches its 3.0 m/s cap and
# peaks at sqrt(a d) = 0.95 m/s, with the full 3.0 m/s^2 (0.3 g) at every start and stop.
name: shake
description: >
  Soft toy lifted, then the arm accelerates and decelerates along x three times back and forth
  (moveL speed 3.0 m/s, acceleration 3.0 m/s^2, 0.3 m strokes), returns, puts the toy down and
  releases it.
object: soft_toy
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
    arm: {moves: [{to: [0, 0, 0.10], speed: 0.1, acceleration: 0.5}]}
  - {phase: hold, until: duration, duration_s: 1.0}
  - phase: hold
    arm:
      repeat: 3
      moves:
        - {to: [0.30, 0, 0.10], speed: 3.0, acceleration: 3.0}
        - {to: [0.00, 0, 0.10], speed: 3.0, acceleration: 3.0}
  - {phase: hold, until: duration, duration_s: 1.0}
  - phase: replace
    arm: {moves: [{to: [0, 0, 0.001], speed: 0.05, acceleration: 0.3}]}
  - {phase: unload, timeout_s: 4}
  - {phase: release, until: duration, duration_s: 1.0}
