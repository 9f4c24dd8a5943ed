"""The bottom layer: errors, atomic output files and the JSON policy. It imports nothing of the project, so every
package (protocols, reference, bench, calibration, hil and the CLI in pyranav/) can use it without a cycle."""

# The one version string (pyranav.__version__, the --version option, calibration files' "software" field): here,
# at the bottom, so library code can name it without importing the CLI package on top.
__version__ = "0.1.0"
