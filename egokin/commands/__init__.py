"""Subcommands of the `egokin` console command (see `egokin.cli`)."""
