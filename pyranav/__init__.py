"""pyranav: HIL bench, calibration suite and firmware tooling for the four-MPU9250 pyramid navigator."""

__version__ = "0.1.0"
