"""The ``enclose`` command line. Each subcommand lives in :mod:`enclose.commands`.

A subcommand module exposes ``register(subparsers)``, which adds its parser and
sets ``func`` to a callable taking the parsed arguments and returning an exit
code. User mistakes (bad config, bad arguments) end with a one-line message
and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from companion import __version__
from companion.config import ConfigError
from enclose.commands import UserError

__all__ = ["main", "SUBCOMMANDS", "UserError"]

SUBCOMMANDS = (
    "enclose.commands.sim",
    "enclose.commands.bench",
    "enclose.commands.fake_autopilot",
    "enclose.commands.target",
    "enclose.commands.run",
    "enclose.commands.demo",
    "enclose.commands.sweep",
    "enclose.commands.replay",
    "enclose.commands.identify",
    "enclose.commands.tune",
)


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors on one line (the usage is one ``--help`` away)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _CommandParser(_Parser):
    """A subcommand's parser: its positionals may stand anywhere among its options.

    A config is positional, and two commands take two (``replay LOG [CONFIG]``, ``demo [SCENARIO
    [CONFIG]]``); plain argparse fills an optional positional with nothing at the first option, so
    ``replay LOG --json CONFIG`` would be refused. Intermixed parsing reads every positional wherever
    it stands.
    """

    _intermixing = False

    def parse_known_args(self, args=None, namespace=None):
        # parse_known_intermixed_args runs parse_known_args itself (Python 3.11, 3.12): that inner call
        # is the plain one.
        if self._intermixing:
            return super().parse_known_args(args, namespace)
        self._intermixing = True
        try:
            return self.parse_known_intermixed_args(args, namespace)
        finally:
            self._intermixing = False


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="enclose",
        description="Robust near-optimal target enclosing guidance (Sinha and Nanavati).",
    )
    parser.add_argument("--version", action="version", version=f"enclose {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=_CommandParser)
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # What was typed, for commands that print the command line that produced their output.
    args.raw_argv = list(argv) if argv is not None else sys.argv[1:]
    try:
        return int(args.func(args) or 0)
    except (ConfigError, UserError) as exc:
        print(f"enclose {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        # A file or device the command was pointed at that cannot be used: the user's to fix, in one line.
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"enclose {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"enclose {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
