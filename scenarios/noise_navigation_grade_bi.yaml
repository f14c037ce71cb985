# The paper's test with navigation-grade sensor noise on the GINS, bias
# instability included: angle random walk 0.001 deg/sqrt(h) on each gyro,
# velocity random walk 10 ug/sqrt(Hz) on each horizontal accelerometer, and a
# first-order Gauss-Markov bias (docs/design.md §3) of stationary 1 sigma
# 0.003 deg/h on each gyro and 10 ug on each horizontal accelerometer, both
# with correlation time 1 h. Sources: the terms (angle and velocity random
# walk, bias instability) are those of the Allan-variance analysis of IEEE Std
# 952-1997, IEEE Standard Specification Format Guide and Test Procedure for
# Single-Axis Interferometric Fiber Optic Gyros (its bias instability is
# modelled here as a Gauss-Markov process of correlation time tau); the values
# are typical navigation-grade figures (D. H. Titterton, J. L. Weston,
# Strapdown Inertial Navigation Technology, 2nd ed., IEE/AIAA, 2004) and lie in
# the design reference's "typical values": navigation grade ARW
# 0.001-0.003 deg/sqrt(h), VRW 5-20 ug/sqrt(Hz), bias instability
# 0.002-0.005 deg/h and 5-10 ug, tau ~ 1 h (DESIGN.md §4c).
# Otherwise as paper_east_1500.yaml.
name: noise_navigation_grade_bi
description: Paper test with navigation-grade noise and bias instability (ARW 0.001 deg/sqrt(h), VRW 10 ug/sqrt(Hz), BI 0.003 deg/h and 10 ug, tau 1 h) - 36.4 N 127.4 E, -1500 ft/s east, Table 1 sensor errors, filter cases 1-3, 5000 s at 1 s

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
  # (docs/design.md §3, §4.1): set here, each reaches every instance that
  # declares it. position_quantum stays the default 2 pi / 2^32 rad (a 32-bit
  # binary angle, ~9 mm north-south) on latitude and longitude.
  velocity_quantum: 0.15 ft/s
  quantization_mode: dither
  # Sensor noise (IEEE Std 952-1997 terms), navigation grade, bias instability
  # as a first-order Gauss-Markov process (docs/design.md §3).
  gyro_random_walk: 0.001 deg/sqrt(h)
  accel_random_walk: 10 ug/sqrt(Hz)
  gyro_bias_instability: 0.003 deg/h
  gyro_bias_correlation_time: 1 h
  accel_bias_instability: 10 ug
  accel_bias_correlation_time: 1 h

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
