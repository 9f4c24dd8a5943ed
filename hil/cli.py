"""`pyranav` subcommands of the hil package (see pyranav/cli.py)."""
