# The paper's test (docs/design.md §1): a gimballed INS at rest at 36.4 N 127.4 E,
# aligned, gets a -1500 ft/s error written into its east velocity at t = 0.
# Its 11 sensor errors are random constants drawn from Table 1 of the paper
# (1 sigma below) with the quantization-noise seed, one draw per run index
# (`ginscal run --run-index K`). An error-free true model runs alongside, and
# three calibration filters (cases 1, 2, 3) estimate the sensor errors from
# GINS - true, each fed by the same GINS/true pair (Jacobi coupling, 1 s);
# after the run the batch estimator (MAP Gauss-Newton over the whole record,
# docs/design.md §4a) estimates them from the same recorded signals.
name: paper_east_1500
description: Paper test - 36.4 N 127.4 E, -1500 ft/s east injected, Table 1 sensor errors, filter cases 1-3, 5000 s at 1 s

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

# `ginscal mc` defaults: the paper's Monte Carlo (--runs / --record-every override them).
monte_carlo:
  runs: 100
  record_every: 10 s
