"""Subcommands of ``enclose``; see :mod:`enclose.cli`."""

from __future__ import annotations

import os
from pathlib import Path


class UserError(Exception):
    """A mistake in what the user asked for; the command line prints it as one line, exit code 2."""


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
