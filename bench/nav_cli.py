"""`pyranav` subcommands (see pyranav/cli.py)."""
