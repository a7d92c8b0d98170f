# yaml-language-server: $schema=../schemas/objects.schema.json
# Object catalogue of the PyBullet twin (loaded by twin.objects.load_catalogue).
#
# Sizes in m; mass in kg; mu is the pad-object friction coefficient; compliance_mm_per_n is the
# object's surface compliance per 1 mm^2 sensing point, in series with the pad elastomer
# (pad: 5 mm/N per point, see docs/patch_model.md; 0 = rigid). contact_threshold_n is the paper's
# F_n_thr, "set per object weight": here about m g / (2 mu) of the object's nominal mass, rounded up,
# so that the reach phase ends near the least holding force and not far above it.
#
# Any of mass_kg, mu, fill_level may be a number or a piecewise-linear schedule over time:
#   mu: {schedule: [[0.0, 0.8], [5.0, 0.8], [8.0, 0.5]]}   # [t_s, value], dry -> wet
# The grasp axis is the object's y axis (the gripper closes along it); objects must be narrower
# than the 85 mm stroke along y.
objects:
  cup:
    description: thin-walled plastic cup; fill_level (0-1) of water sets the mass
    shape: cylinder
    radius_m: 0.035
    height_m: 0.095
    empty_mass_kg: 0.012
    contents_full_kg: 0.25
    fill_level: 0.0
    mu: 0.8                     # dry PP on silicone; wet about 0.5 (set a schedule)
    compliance_mm_per_n: 2.0    # the thin wall gives under the pads
    contact_threshold_n: 0.3
  plastic_chips:
    description: a packet of crisps (plastic film over chips), box-like, squashable
    shape: box
    half_extents_m: [0.02, 0.03, 0.06]
    mass_kg: 0.03
    mu: 0.5                     # glossy film
    compliance_mm_per_n: 4.0
    contact_threshold_n: 0.3
  sponge_wipe:
    description: a folded sponge wipe, light and very soft
    shape: box
    half_extents_m: [0.04, 0.012, 0.05]
    mass_kg: 0.015
    mu: 1.0
    compliance_mm_per_n: 15.0
    contact_threshold_n: 0.15
  balloon:
    description: a small air balloon (rubber skin; air mass cancels buoyancy), the lightest object
    shape: sphere
    radius_m: 0.038
    mass_kg: 0.008
    mu: 0.9                     # latex on silicone
    compliance_mm_per_n: 10.0
    contact_threshold_n: 0.1
  soft_toy:
    description: a plush toy, soft fabric over stuffing
    shape: ellipsoid
    semi_axes_m: [0.04, 0.035, 0.05]
    mass_kg: 0.06
    mu: 0.9
    compliance_mm_per_n: 15.0
    contact_threshold_n: 0.4
  kiwifruit:
    description: a kiwifruit, firm, fuzzy skin
    shape: ellipsoid
    semi_axes_m: [0.026, 0.026, 0.033]
    mass_kg: 0.09
    mu: 0.7
    compliance_mm_per_n: 1.0
    contact_threshold_n: 0.7
