"""`pyranav` subcommands of the calibration package (see pyranav/cli.py)."""
