# The paper's test without the calibration filter: the GINS and its
# error-free true model side by side after a -1500 ft/s east velocity error
# is injected at t = 0 (docs/design.md §1). Sensor errors are zero here; set any
# of them on `gins` to watch its effect on GINS - true.
name: paper_true_model
description: GINS and true model, 36.4 N 127.4 E, -1500 ft/s east injected, 5000 s at 1 s

time:
  start: 0 s
  stop: 5000 s
  step: 1 s

# Set on every instance that declares a parameter of that name.
parameters:
  latitude0: 36.4 deg
  longitude0: 127.4 deg
  height0: 0 m
  v0_north: 0 ft/s
  v0_east: -1500 ft/s

instances:
  truth:
    model: TrueModel
  gins:
    model: GinsPlatform
    parameters:
      velocity_quantum: 0.15 ft/s
      seed: 1

connections: []
