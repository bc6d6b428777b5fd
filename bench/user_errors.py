"""The CLI's error vocabulary: exit codes, the one-line user error, and the check of
an output file before anything runs (shared by ``bench.cli`` and its sub-command
modules)."""

from __future__ import annotations

import os
from pathlib import Path

import click

#: exit codes
EXIT_USAGE = 2  # bad config, profile, arguments: nothing moved
EXIT_FAULT = 1  # a device or the session failed; the plate was stopped
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM; the plate was stopped, the file finished


class UserError(click.ClickException):
    """A one-line error about what the user asked for (exit code 2)."""

    exit_code = EXIT_USAGE


def check_writable_file(path: Path, force: bool, what: str, *, not_one_of: list[Path]) -> None:
    """Refuse, before anything runs, a file that cannot or should not be written."""
    p = path.resolve()
    for other in not_one_of:
        if p == other.resolve():
            raise UserError(f"{what} {path}: is also {other}; give it a name of its own")
    if p.exists() and p.is_dir():
        raise UserError(f"{what} {path}: is a folder; give a file name")
    if p.exists() and not force:
        raise UserError(f"{what} {path}: already exists; use --force to replace it")
    if p.exists() and not p.is_file():
        raise UserError(f"{what} {path}: is not a regular file; refusing to replace it")
    if not p.parent.is_dir():
        raise UserError(f"{what} {path}: folder {p.parent} does not exist")
    if not os.access(p.parent, os.W_OK):
        raise UserError(f"{what} {path}: folder {p.parent} is not writable")
