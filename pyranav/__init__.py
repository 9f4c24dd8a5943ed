"""pyranav: HIL bench, calibration suite and firmware tooling for the four-MPU9250 pyramid navigator."""

from common import __version__

__all__ = ["__version__"]
