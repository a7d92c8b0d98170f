# yaml-language-server: $schema=../schemas/suite.schema.json
# A harsher distribution than standard's, held out: nothing is tuned on it. The same objects,
# mu and noise ranges as standard, with faster and deeper wetting, larger and faster load steps
# and shakes in about half of the trials; its own seed.
name: stress
description: >
  Held-out stress distribution (nothing is tuned on it): 24 randomized trials over the standard
  objects, mu 0.2-1.2, 50 % fast dry-to-wet (mu x 0.4-0.7 over 0.5-1.5 s), mass x 0.8-1.5,
  50 % load steps (+100-200 % in 0.05 s), 50 % shakes, tactile noise.
seed: 4711
held_out: true
trials: 24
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
wet: {probability: 0.5, factor: [0.4, 0.7], ramp_s: [0.5, 1.5]}
mass_factor: [0.8, 1.5]
mass_step: {probability: 0.5, increase: [1.0, 2.0], ramp_s: 0.05}
event_time_s: [6.5, 7.5]
hold_s: 9.0
shake:
  probability: 0.5
  amplitude_m: [0.1, 0.3]
  speed: [0.5, 3.0]
  acceleration: [1.0, 3.0]
  repeat: [1, 3]
sensor_noise_n: [0.0, 0.004]
duration_s: 22
# the figure scenarios are the packaged ones, the same as standard's: not run again here
figures: []
