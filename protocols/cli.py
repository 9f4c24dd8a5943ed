"""`pyranav` subcommands of the protocols package (see pyranav/cli.py)."""
