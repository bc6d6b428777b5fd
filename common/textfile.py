"""Bounded reading of the small text files a user names (bench files, profiles).

A path may name anything: a FIFO (reading one blocks until a writer comes), a
character device (``/dev/zero`` never ends), a folder, a huge file. Each is refused
before it is read, with the path and what it is; only a regular file of at most
``limit`` bytes is read, and its text must be UTF-8.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

#: the largest bench or profile file read (a real one is a few kB)
MAX_TEXT_BYTES = 1 << 20


class TextFileError(ValueError):
    """The file cannot be read as a small text file; the message names it."""


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def read_small_text(path: str | Path, what: str, limit: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of the regular file ``path`` (``what``: "config file", ...).

    Never blocks on a FIFO or a device and never reads more than ``limit`` + 1 bytes;
    every failure is a :class:`TextFileError` naming the path.
    """
    p = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO with no writer returns at once instead of waiting
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise TextFileError(f"{p}: no such {what}") from None
    except IsADirectoryError:
        raise TextFileError(f"{p}: is a folder; give a {what}") from None
    except (OSError, ValueError) as e:  # ValueError: a NUL in the path
        reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise TextFileError(f"{p}: cannot read {what} ({reason})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise TextFileError(f"{p}: is {_kind(st.st_mode)}; give a {what} (a regular file)")
        if st.st_size > limit:
            raise TextFileError(
                f"{p}: {st.st_size} bytes is too large for a {what} (at most {limit} bytes)"
            )
        chunks: list[bytes] = []
        size = 0
        while size <= limit:
            try:
                b = os.read(fd, limit + 1 - size)
            except OSError as e:
                raise TextFileError(f"{p}: cannot read {what} ({e.strerror})") from None
            if not b:
                break
            chunks.append(b)
            size += len(b)
        if size > limit:  # (it grew while being read)
            raise TextFileError(f"{p}: too large for a {what} (at most {limit} bytes)")
    finally:
        os.close(fd)
    data = b"".join(chunks)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise TextFileError(f"{p}: not a text file (byte {e.start} is not UTF-8)") from None
