# The rice-straw calibration chain of BRIEF §4 at tiny sizes on the built-in Numba engine:
# the same steps and designs as rice_straw.yaml, with the bulk tests shrunk (lifting
# cylinder: 80 x 60 mm tube, 600 three-sphere straws, lifted at 0.1 m/s; side-plate: small boxes and
# few straws) and the slow single-body tests shortened (tilt 20 deg/s, shorter records).
# Run time: see the README (measured on a 2-core machine).  The angles of repose of such small heaps are rough: use
# rice_straw.yaml for values you want to keep.
#
#   doe-straw run examples/rice_straw_quick.yaml       # store: examples/rice_straw_quick.sqlite

name: rice-straw-quick
description: BRIEF §4 chain at tiny sizes on the Numba engine (minutes)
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
    options: {tilt_rate_deg_s: 20, max_angle_deg: 32, settle_s: 0.05, record_interval_ms: 2}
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
    options: {start_distance_mm: 100, incline_deg: 30, max_time_s: 2.5}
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
  #    (alpha 1.414, 5 centre points, 13 points), each point on 3 seeds (the default repeats
  #    of a random-fill test, 39 runs), full quadratic with ANOVA, target the mean angle of repose.  One target, two factors: the solution is a curve; the reported
  #    point is the one closest to the design centre.  Verification: 3 seeded repeats.
  - name: mu_2
    test: lifting-cylinder
    # 600 three-sphere straws in an 80 x 60 mm tube, the angle read from 8 side views (the
    # default).  500 straws in 80 x 50 mm (the example before) stopped domed too often for the
    # cone check: 1 and then 11 of the 39 design runs refused in two runs of this example whose
    # straw-steel values differed in the fifth digit, at low friction too.  At 600 in 80 x 60 mm
    # the 8 piles of those settings that had been refused or stood at the corners were cones
    # (apex ratio 0.70-0.85), and 10 seeds at the design centre all cones (0.73-0.87) with an SD
    # of 1.86 deg between seeds, for about 12 % more time per pile (docs/validation.md 4.6).
    options: {tube_inner_diameter_mm: 80, tube_height_mm: 60, n_straws: 600, n_spheres: 3,
              lift_speed_m_s: 0.1, fill_max_s: 0.4, settle_max_s: 0.4}
    factors:
      # wider and lower than the study's pre-simulated ranges (0.35-0.45, 0.06-0.08): over
      # those the built-in engine's heaps of this size measured 33.7-44.5 deg, above the
      # measured 33.5 deg (its heaps are steeper than LIGGGHTS', see README)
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

  # 6. validation with the side-plate test for straw of 10, 30 and 50 mm (the full example
  #    adds 70 and 100 mm), in boxes of about 3 straw lengths, fewer spheres per long straw;
  #    the straw count follows from the fill height (n_straws left at its default)
  - name: side_plate
    test: side-plate
    fixed:
      straw-steel.restitution: {from: e_s}
      straw-steel.static_friction: {from: mu_1}
      straw-steel.rolling_friction: {from: mu_r1}
      straw-straw.restitution: {from: e_r}
      straw-straw.static_friction: {from: mu_2}
      straw-straw.rolling_friction: {from: mu_2}
    options: {lift_speed_m_s: 0.1, fill_max_s: 0.6, settle_max_s: 0.8, profile_bin_mm: 2.5}
    verification:
      cases:
        - {straw_length_mm: 10, box_length_mm: 60, box_width_mm: 30, fill_height_mm: 30}
        - {straw_length_mm: 30, box_length_mm: 90, box_width_mm: 60, fill_height_mm: 35, n_spheres: 8}
        - {straw_length_mm: 50, box_length_mm: 150, box_width_mm: 100, fill_height_mm: 40, n_spheres: 10}
      compare:
        - {index: angle_of_repose_deg, measurement: side_plate_lifting.angle_of_repose_deg,
           match: straw_length_mm, tolerance: 3.0}
