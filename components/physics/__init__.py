"""The physics of the test: Earth model, rotations, sensor errors, the INS and its tangent-linear model, the error model, the platform's declared parameters (docs/design.md §2, §3, §4)."""
