# yaml-language-server: $schema=../schemas/suite.schema.json
# The main comparison (docs/results.md): 40 randomized trials over every catalogue object, the default methods
# and the two ground-truth references (the catch controller fed the true mu, and the oracle),
# paired: every method runs the same 40 trials. Its seed is the tuning seed: report held-out
# results with --seeds (other master seeds) and on the stress suite.
name: standard
description: >
  40 randomized trials: any catalogue object, mu 0.2-1.2, 40 % dry-to-wet (mu x 0.5-0.8 over
  2-3 s), mass x 0.8-1.5, 50 % load steps (+50-150 % in 0.1 s), 30 % shakes, tactile noise.
seed: 2026
tuned: true
trials: 40
methods:
  - {estimator: paper, controller: paper}
  - {estimator: field, controller: paper}
  - {estimator: field, controller: risk_aware}
  - {estimator: field, controller: catch}
  - {estimator: field, controller: catch, set: {grasp.contact_detection: field}}
  - {estimator: paper, controller: fixed_force}
  - {estimator: paper, controller: catch_true_mu}
  - {estimator: paper, controller: oracle}
base: [pick_cup]
objects: [cup, plastic_chips, sponge_wipe, balloon, soft_toy, kiwifruit]
mu: [0.2, 1.2]
wet: {probability: 0.4, factor: [0.5, 0.8], ramp_s: [2.0, 3.0]}
mass_factor: [0.8, 1.5]
mass_step: {probability: 0.5, increase: [0.5, 1.5], ramp_s: 0.1}
event_time_s: [6.5, 7.5]
hold_s: 9.0
shake:
  probability: 0.3
  amplitude_m: [0.1, 0.3]
  speed: [0.5, 3.0]
  acceleration: [1.0, 3.0]
  repeat: [1, 3]
sensor_noise_n: [0.0, 0.004]
duration_s: 22
figures: [cup_watering, shake]
