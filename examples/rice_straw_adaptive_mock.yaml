# The rice-straw calibration chain of rice_straw_mock.yaml with step 5 (mu_2 and mu'_2 from
# the angle of repose) on an ADAPTIVE design instead of the 13-run CCD: a 5-point Latin
# hypercube, then runs added one at a time where a Gaussian process locates the target
# contour worst, until the whole contour is located within the tolerance (7 runs on the mock
# backend).  Mock backend: closed-form stand-ins for the DEM runs, seconds in all.
#
#   doe-straw run examples/rice_straw_adaptive_mock.yaml    # store: examples/rice_straw_adaptive_mock.sqlite
#   doe-straw status examples/rice_straw_adaptive_mock.yaml --json
#   doe-straw report examples/rice_straw_adaptive_mock.yaml --out report-adaptive
#
# The design keys are described in docs/campaigns.md ("Adaptive designs").

name: rice-straw-adaptive-mock
description: BRIEF §4 chain on the mock backend, mu_2 on an adaptive design (seconds)
# material and measurements: the packaged rice-straw file (doe_straw/data/rice_straw_measurements.yaml);
# give `measurements: {file: my_measurements.yaml}` (relative to this file) for your own.
backend: mock
execution: {workers: 1}

steps:
  # 1. straw-steel restitution e_s: 5-level sweep at H_a = 70 mm, quadratic fit of the
  #    rebound height, solve for h_a = 9.17 mm; verify at 40/70/100 mm, 3 repeats.
  - name: e_s
    test: drop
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
    options: {record_interval_ms: 5}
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
      straw-steel.rolling_friction: [0.15, 0.325]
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

  # 5. straw-straw friction mu_2 and rolling friction mu'_2 together, ADAPTIVE: a maximin
  #    Latin hypercube of 5 points, then sequential Gaussian-process runs until the target
  #    angle-of-repose contour is located within +-0.005 in mu_2 and +-0.001 in mu'_2 (5 % of
  #    each range) at 95 % confidence, at most 12 runs (the CCD of rice_straw_mock.yaml has 13).
  #    One target, two factors: the solution is a curve; the reported point is the one closest
  #    to the centre of the ranges.  Verification: 3 seeded repeats.
  - name: mu_2
    test: lifting-cylinder
    options: {n_straws: 200}
    factors:
      straw-straw.static_friction: {range_from: lifting_cylinder.prior_range_static_friction}
      straw-straw.rolling_friction: {range_from: lifting_cylinder.prior_range_rolling_friction}
    design:
      type: adaptive
      initial: {type: lhs, samples: 5, criterion: maximin, seed: 0}
      tolerance: {straw-straw.static_friction: 0.005, straw-straw.rolling_friction: 0.001}
      max_runs: 12
      batch_size: 1            # runs added per fit; set it to the number of workers
      seed: 0
    surrogate: gp              # an adaptive design always fits a Gaussian process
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
    verification:
      cases:
        - {straw_length_mm: 10}
        - {straw_length_mm: 30}
        - {straw_length_mm: 50}
        - {straw_length_mm: 70}
        - {straw_length_mm: 100}
      compare:
        - {index: angle_of_repose_deg, measurement: side_plate_lifting.angle_of_repose_deg,
           match: straw_length_mm, tolerance: 3.0}
