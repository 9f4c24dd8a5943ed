"""Calibration suite: per-sensor models from static multi-pose sessions, array alignment, noise, the calibration
file, upload/verify. See docs/calibration.md.

static     still-pose detection (seconds-based windows/hold times, threshold from an initial still period)
ellipsoid  algebraic ellipsoid fit (accelerometer start, magnetometer)
accel      imu_tk T K (r - b) and full (symmetric) models, least squares on |a| = g, Cramer-Rao bound
gyro       bias from still poses, scale/misalignment from the turns between poses
mag        hard/soft iron with coverage check and refusal of non-ellipsoids
alignment  mounting rotations from the shared gravity (Wahba), mean-zero array frame
noise      Allan deviation read-outs (white density, bias instability, random walk)
session    the pipeline: checks, detection, fits, alignment -> SolveResult
calfile    versioned JSON calibration file, validation, blob fields
device     blob packing and upload/download over the protocol
verify     fresh-session check against a calibration (pass/fail)
guide      live operator guidance during capture; capture: the capture loop
report     HTML + PNG report; benchmark: `pyranav bench calibration`; cli: `pyranav calibrate ...`
"""
