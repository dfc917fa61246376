"""Subcommands of ``enclose``; see :mod:`enclose.cli`.

One convention for every subcommand's options:

* a configuration file (case, scenario, companion configuration, sweep, ``[tune]`` table) is a
  positional argument, after the log for the commands that read one (``replay LOG [CONFIG]``);
* everything a command writes goes into the folder ``--out DIR``, under fixed names (the fake
  autopilot's ground-truth report is ``DIR/report.json``); ``--csv FILE`` (and ``run``'s ``--log``,
  ``--latency``) name one extra file where the user wants it;
* a duration says which clock it counts: ``--sim-seconds S`` of simulated time (``sim``,
  ``fake-autopilot``, ``target``, ``demo``), ``--wall-seconds S`` of wall-clock time (``run``);
* the target's system id and message form are ``--target-sysid N`` and ``--target-as FORM`` wherever
  a command sets them (``target``, ``fake-autopilot``, ``replay``).

The spellings these replaced are refused with a one-line error that names the new one
(:func:`removed_options`).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path


class UserError(Exception):
    """A mistake in what the user asked for; the command line prints it as one line, exit code 2."""


class _Removed(argparse.Action):
    """An option that no longer exists: using it is a usage error saying what replaced it."""

    def __init__(self, option_strings, dest, replacement: str = "", **kwargs):
        # nargs="?": the option is caught with or without its old value, before any other check.
        super().__init__(option_strings, dest=argparse.SUPPRESS, nargs="?", default=argparse.SUPPRESS,
                         help=argparse.SUPPRESS)
        self.replacement = replacement

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error(f"{option_string} was removed: {self.replacement}")


def removed_options(parser: argparse.ArgumentParser, replacements: dict[str, str]) -> None:
    """Refuse each old option of ``replacements`` with its one-line hint (hidden from ``--help``)."""
    for option, replacement in replacements.items():
        parser.add_argument(option, action=_Removed, replacement=replacement)


def output_file(path: str | os.PathLike, option: str) -> Path:
    """``path`` as a file a command may write at its end: checked now, so a long run does not fail at exit.

    Its folder is created if missing; a path that is a folder, or whose folder is a file, is a
    :class:`UserError` naming ``option``.
    """
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{option} {p}: is a folder; give a file name")
    _make_folder(p.parent, option, p)
    if p.exists() and not os.access(p, os.W_OK):
        raise UserError(f"{option} {p}: not writable")
    return p


def output_folder(path: str | os.PathLike, option: str, *, create: bool = True) -> Path:
    """``path`` as a folder a command writes into, created now; a file there is a :class:`UserError`.

    ``create=False`` checks only (the path and its existing ancestors are folders), creating nothing.
    """
    p = Path(path)
    if create:
        _make_folder(p, option, p)
    else:
        _check_folder(p, option, p)
    return p


def _check_folder(folder: Path, option: str, shown: Path) -> None:
    for ancestor in (folder, *folder.parents):
        if ancestor.exists():
            if not ancestor.is_dir():
                what = ("is a file, not a folder" if ancestor == shown
                        else f"{ancestor} is a file, not a folder")
                raise UserError(f"{option} {shown}: {what}")
            return


def _make_folder(folder: Path, option: str, shown: Path) -> None:
    _check_folder(folder, option, shown)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{option} {shown}: cannot create the folder: {exc.strerror or exc}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UserError(f"{option} {shown}: the folder is not writable")
