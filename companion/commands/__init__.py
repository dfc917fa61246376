"""Subcommands of ``enclose``; see :mod:`companion.cli`."""
