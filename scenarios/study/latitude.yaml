# Study (docs/studies.md): the paper's test (-1500 ft/s east, 5000 s) at the equator and at 70 N
# (36.4 N is point-004 of magnitude.yaml, the same seeds). Every estimator, case 2 included (its
# round-off stop at these latitudes near t = 2531-2537 s is fixed: docs/studies.md, the defects).
name: study_latitude
description: Paper test, -1500 ft/s east, 5000 s, site latitude 0 and 70 deg
time:
  start: 0 s
  stop: 5000 s
  step: 1 s

# Set on every instance that declares a parameter of that name (the site also
# tells each filter where it is).
parameters:
  latitude0: 36.4 deg
  longitude0: 127.4 deg
  height0: 0 m
  v0_north: 0 ft/s
  v0_east: -1500 ft/s
  # The GINS output noise and the estimators' model of it, from one value each
  # (docs/design.md §4.1). Defaults, the paper's: position_quantum 2 pi / 2^32 rad
  # (a 32-bit binary angle, ~9 mm north-south) on latitude and longitude; no
  # sensor white noise (gyro_random_walk, accel_random_walk = 0; e.g.
  # 0.001 deg/sqrt(h), 10 ug/sqrt(Hz) to add some).
  velocity_quantum: 0.15 ft/s

instances:
  gins:
    model: GinsPlatform
  truth:
    model: TrueModel
  case1:
    model: CalibrationFilter
    parameters: {case: 1}
  case2:
    model: CalibrationFilter
    parameters: {case: 2}
  case3:
    model: CalibrationFilter
    parameters: {case: 3}
  batch:
    model: BatchCalibration

connections:
  - from: gins
    to: [case1, case2, case3, batch]
    variables:
      latitude: gins_latitude
      longitude: gins_longitude
      v_north: gins_v_north
      v_east: gins_v_east
  - from: truth
    to: [case1, case2, case3, batch]
    variables:
      latitude: ref_latitude
      longitude: ref_longitude
      v_north: ref_v_north
      v_east: ref_v_east
  - from: truth
    to: [case1, case2, case3]
    variables:
      q0: ref_q0
      q1: ref_q1
      q2: ref_q2
      q3: ref_q3
      f_x: ref_f_x
      f_y: ref_f_y
      f_z: ref_f_z

# Table 1 of the paper, 1 sigma (mean 0); drawn per run index from the seed. The 1 sigma of
# each sensor error P of gins is the filters' prior_P, whose default is Table 1
# (`ginscal info CalibrationFilter`): one place for the numbers, and the filter's prior is
# the distribution the errors are drawn from. `gins.accel_bias_x: 100 ug` instead sets one
# explicitly; `gins.accel_bias_x: case3.prior_accel_bias_x` names one reference.
random:
  seed: 20240613
  normal:
    gins.*: case3.prior_*
  seeds: [gins.seed]

monte_carlo:
  runs: 50
  record_every: 50 s

sweep:
  product:
    parameters.latitude0: [0 deg, 70 deg]
