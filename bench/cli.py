"""`pyranav` subcommands of the bench package (see pyranav/cli.py)."""
