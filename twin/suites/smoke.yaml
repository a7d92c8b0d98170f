# yaml-language-server: $schema=../schemas/suite.schema.json
# CI suite: 6 short randomized trials, the default methods with the oracle (about 30 s on 2 workers).
name: smoke
description: Six short randomized trials (dry and wet, load steps, a shake, noise) for CI.
seed: 1
tuned: true
trials: 6
base: [pick_cup]
objects: [cup, kiwifruit, soft_toy]
mu: [0.2, 1.2]
wet: {probability: 0.5, factor: [0.5, 0.8], ramp_s: [2.0, 3.0]}
mass_factor: [1.0, 2.0]
mass_step: {probability: 0.5, increase: [0.5, 1.5], ramp_s: 0.1}
event_time_s: [6.5, 7.0]
hold_s: 6.0
shake: {probability: 0.3, amplitude_m: [0.1, 0.2], speed: [1.0, 3.0], acceleration: [1.0, 3.0], repeat: [1, 1]}
sensor_noise_n: [0.0, 0.004]
duration_s: 18
figures: [cup_watering, shake]
