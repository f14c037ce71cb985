"""Estimation: Kalman numerics and the filter steps, the batch estimator, the Cramér–Rao bound (docs/design.md §4, §4a, §4b); imports the physics and the base only."""
