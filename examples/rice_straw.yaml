# The full rice-straw calibration of BRIEF §4 on the built-in Numba DEM engine, with the
# physical measurements of doe_straw/data/rice_straw_measurements.yaml (the default when
# `measurements` is not given; point `measurements: {file: ...}` at your own file).
#
#   doe-straw run examples/rice_straw.yaml            # store: examples/rice_straw.sqlite
#   doe-straw status examples/rice_straw.yaml
#
# Sized for a 2-core laptop: two worker processes of one Numba thread each; the expensive
# bulk tests are reduced through their options (lifting cylinder: the test's 1 000 straws in
# the study's 100 x 65 mm tube, lifted at 0.05 m/s instead of the study's 0.001 m/s; side-plate
# boxes of about 3 straw lengths, fewer spheres per long straw).  Run time: README ("Set up and
# run").  Kill it at any moment and run the same command again: it resumes.
#
# Faster lifting is cheaper but can change the angle of repose (BRIEF §3.5): check it by
# running the verification of step mu_2 at another lift_speed_m_s.

name: rice-straw
description: BRIEF §4 calibration of rice straw on Q235 steel, built-in Numba engine, laptop sizes
backend: {name: numba, options: {threads: 1}}
execution: {workers: 2}

steps:
  # 1. straw-steel restitution e_s: 5-level sweep at H_a = 70 mm in the quarter-pipe twin of
  #    the pendulum, quadratic fit of the rebound height, solve for h_a = 9.17 mm; verify at
  #    40/70/100 mm, 3 repeats (repeats differ by the seed: a small random turn of the straw).
  - name: e_s
    test: pipe-collision
    options: {release_height_mm: 70}
    factors:
      straw-steel.restitution: {range_from: straw_steel_collision.restitution_range_seen}
    design: {type: sweep, levels: 5}
    surrogate: quadratic
    targets:
      - index: rebound_height_mm
        measurement: straw_steel_collision.rebound_height_mm
        at: {release_height_mm: 70}
    verification:
      cases: [{release_height_mm: 40}, {release_height_mm: 70}, {release_height_mm: 100}]
      repeats: 3
      compare:
        - {index: rebound_height_mm, measurement: straw_steel_collision.rebound_height_mm,
           match: release_height_mm, tolerance: 1.0}

  # 2. straw-steel static friction mu_1: 5 levels over 0.15-0.55, tilt angle at sliding.
  - name: mu_1
    test: inclined-plate
    options: {max_angle_deg: 32}
    factors:
      straw-steel.static_friction: [0.15, 0.55]
    design: {type: sweep, levels: 5}
    surrogate: quadratic
    targets:
      - {index: sliding_angle_deg, measurement: inclined_plate.sliding_angle_deg, spread: sd}
    fixed:
      straw-steel.restitution: {from: e_s}
    verification:
      repeats: 3
      compare:
        - {index: sliding_angle_deg, measurement: inclined_plate.sliding_angle_deg, tolerance: 1.5}

  # 3. straw-steel rolling friction mu'_1: 8 levels over 0.15-0.325, rolling distance.
  - name: mu_r1
    test: slope
    options: {start_distance_mm: 100, incline_deg: 30}
    factors:
      # lower bound below the study's 0.15: on the built-in engine the straw loses energy at
      # the sharp corner between incline and plate, and EDEM's rolling arm (contact point
      # to centre of mass) is longer than the radius for the outer spheres of the clump, so
      # mu_r = 0.15 rolls only about 145 mm (< the measured 150.4 mm); see README, "Physics"
      straw-steel.rolling_friction: [0.08, 0.325]
    design: {type: sweep, levels: 8}
    surrogate: quadratic
    targets:
      - {index: rolling_distance_mm, measurement: slope.rolling_distance_mm}
    fixed:
      straw-steel.restitution: {from: e_s}
      straw-steel.static_friction: {from: mu_1}
    verification:
      repeats: 3
      compare:
        - {index: rolling_distance_mm, measurement: slope.rolling_distance_mm, tolerance: 10.0}

  # 4. straw-straw restitution e_r: 10 levels over 0.18-1.0, striker and struck heights
  #    fitted separately and inverted jointly (least squares); verify at 40/70/100 mm.
  - name: e_r
    test: pair-collision
    options: {release_height_mm: 70}
    factors:
      straw-straw.restitution: [0.18, 1.0]
    design: {type: sweep, levels: 10}
    surrogate: quadratic
    targets:
      - {index: striker_height_mm, measurement: straw_straw_collision.striker_height_mm,
         at: {release_height_mm: 70}}
      - {index: struck_height_mm, measurement: straw_straw_collision.struck_height_mm,
         at: {release_height_mm: 70}}
    verification:
      cases: [{release_height_mm: 40}, {release_height_mm: 70}, {release_height_mm: 100}]
      repeats: 3
      compare:
        - {index: striker_height_mm, measurement: straw_straw_collision.striker_height_mm,
           match: release_height_mm, tolerance: 2.0}
        - {index: struck_height_mm, measurement: straw_straw_collision.struck_height_mm,
           match: release_height_mm, tolerance: 2.0}

  # 5. straw-straw friction mu_2 and rolling friction mu'_2 together: rotatable CCD
  #    (alpha 1.414, 5 centre points, 13 runs), full quadratic with ANOVA, target the mean
  #    angle of repose.  One target, two factors: the solution is a curve; the reported
  #    point is the one closest to the design centre.  Verification: 3 seeded repeats.
  - name: mu_2
    test: lifting-cylinder
    # 2.5 mm profile bins: at the default (one sphere diameter) the flanks of these heaps
    # (about 28 mm high) held 2-3 profile points and runs failed the fit (measured)
    # 1 000 straws (the test's default, the tube filled to about 48 mm): with 500 (a 36 mm bed)
    # 29 of the first 34 design piles were refused by the cone check (flat tops, apex ratio
    # 0.53-0.68; measured 2026-12-24)
    options: {n_straws: 1000, lift_speed_m_s: 0.05, fill_max_s: 1.0, settle_max_s: 1.0, profile_bin_mm: 2.5}
    factors:
      # wider and lower than the study's pre-simulated ranges (0.35-0.45, 0.06-0.08): the
      # built-in engine's heaps are steeper than LIGGGHTS' (README, "Agreement"), and over
      # the study's ranges the quick example's heaps measured 33.7-44.5 deg against 33.5
      straw-straw.static_friction: [0.20, 0.45]
      straw-straw.rolling_friction: [0.02, 0.08]
    design: {type: ccd, alpha: 1.414, center: 5}
    surrogate: quadratic
    targets:
      - {index: angle_of_repose_deg, measurement: lifting_cylinder.angle_of_repose_deg}
    inversion: {rule: closest_to_centre}
    fixed:
      straw-steel.restitution: {from: e_s}
      straw-steel.static_friction: {from: mu_1}
      straw-steel.rolling_friction: {from: mu_r1}
      straw-straw.restitution: {from: e_r}
    verification:
      repeats: 3
      compare:
        - {index: angle_of_repose_deg, measurement: lifting_cylinder.angle_of_repose_deg, tolerance: 1.5}

  # 6. validation with the side-plate test for straw of 10-100 mm.
  - name: side_plate
    test: side-plate
    fixed:
      straw-steel.restitution: {from: e_s}
      straw-steel.static_friction: {from: mu_1}
      straw-steel.rolling_friction: {from: mu_r1}
      straw-straw.restitution: {from: e_r}
      straw-straw.static_friction: {from: mu_2}
      straw-straw.rolling_friction: {from: mu_2}
    options: {lift_speed_m_s: 0.05}
    verification:
      cases:
        - {straw_length_mm: 10}
        - {straw_length_mm: 30, box_length_mm: 120, box_width_mm: 60, fill_height_mm: 60}
        - {straw_length_mm: 50, box_length_mm: 180, box_width_mm: 100, fill_height_mm: 70, n_spheres: 14}
        - {straw_length_mm: 70, box_length_mm: 240, box_width_mm: 140, fill_height_mm: 70, n_spheres: 18}
        - {straw_length_mm: 100, box_length_mm: 300, box_width_mm: 150, fill_height_mm: 60, n_spheres: 24}
      compare:
        - {index: angle_of_repose_deg, measurement: side_plate_lifting.angle_of_repose_deg,
           match: straw_length_mm, tolerance: 3.0}
