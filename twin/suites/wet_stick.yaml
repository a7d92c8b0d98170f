# yaml-language-server: $schema=../schemas/suite.schema.json
# Surfaces that wet deeply while the grasp is in full stick, mostly without a load step to give them
# away: mu falls to x0.3-0.55 over 1-4 s at a constant tangential load, so no load cue fires until
# the object slides. Held out: nothing is tuned on it at any seed.
name: wet_stick
description: >
  Held-out wetting in stick (nothing is tuned on it): 24 randomized trials over the standard
  objects, mu 0.2-1.2, every surface wets (mu x 0.3-0.55 over 1-4 s), 20 % load steps
  (+50-100 % in 0.1 s), mass x 0.8-1.5, 20 % shakes, tactile noise.
seed: 9090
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
wet: {probability: 1.0, factor: [0.3, 0.55], ramp_s: [1.0, 4.0]}
mass_factor: [0.8, 1.5]
mass_step: {probability: 0.2, increase: [0.5, 1.0], ramp_s: 0.1}
event_time_s: [6.5, 7.5]
hold_s: 9.0
shake:
  probability: 0.2
  amplitude_m: [0.1, 0.3]
  speed: [0.5, 3.0]
  acceleration: [1.0, 3.0]
  repeat: [1, 3]
sensor_noise_n: [0.0, 0.004]
duration_s: 22
figures: []
