"""The bottom layer: errors, atomic output files and the JSON policy. It imports nothing of the project, so every
package (protocols, reference, bench, calibration, hil and the CLI in pyranav/) can use it without a cycle."""
