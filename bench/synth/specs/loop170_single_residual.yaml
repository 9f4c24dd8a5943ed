# One orthogonal MPU9250 on the same loop, with the errors left after calibration (baseline for Table 1).
path: loop170
mode: single
seed: 1
errors: residual
