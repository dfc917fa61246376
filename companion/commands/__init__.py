"""Subcommands of ``enclose``; see :mod:`companion.cli`."""


class UserError(Exception):
    """A mistake in what the user asked for; the command line prints it as one line, exit code 2."""
