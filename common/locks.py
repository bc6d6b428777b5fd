"""Exclusive use of devices and output files between processes.

A session, a turntable command or a recording takes an exclusive lock on what it
uses: the serial port (the U2D2), each I2C bus it drives, the recording it writes.
A second process asking for the same one is refused at once with the holder's PID
and what it is doing, instead of two programs stopping, spinning or replacing each
other's work.

The locks are ``flock`` locks on small files in one folder (``lock_dir()``): the
kernel drops them when their process ends, however it ends, so a crashed session
never leaves a stale lock. A lock file holds its holder's PID and purpose; it is
named after the locked thing's real path (``/dev/serial/by-id/...`` and the
``/dev/ttyUSB0`` it points to are one port), and removed when released.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import re
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

#: where the lock files live (``MODBENCH_LOCK_DIR`` overrides it, e.g. in tests)
ENV_LOCK_DIR = "MODBENCH_LOCK_DIR"


class LockedError(RuntimeError):
    """Someone else holds it; the message names the holder's PID and purpose."""

    def __init__(self, message: str, pid: int | None) -> None:
        super().__init__(message)
        self.pid = pid


def lock_dir() -> Path:
    """The folder of the lock files: shared by every user of the machine (sticky,
    like /tmp), made on first use."""
    env = os.environ.get(ENV_LOCK_DIR)
    d = Path(env) if env else Path(tempfile.gettempdir()) / "modbench-locks"
    if not d.is_dir():
        with contextlib.suppress(FileExistsError):
            d.mkdir(parents=True)
            if not env:
                with contextlib.suppress(OSError):
                    d.chmod(0o1777)
    return d


def _key(resource: str | Path) -> str:
    try:
        real = os.path.realpath(resource)
    except (OSError, ValueError):
        real = str(resource)
    tail = re.sub(r"[^A-Za-z0-9._-]+", "_", real)[-60:].strip("_")
    digest = hashlib.sha1(real.encode("utf-8", "surrogatepass")).hexdigest()[:12]
    return f"{tail}-{digest}.lock"


@dataclass
class Lock:
    """A held lock; ``release()`` (or leaving a ``with`` block) gives it back."""

    resource: str
    what: str
    path: Path
    fd: int | None

    def release(self) -> None:
        if self.fd is None:
            return
        # unlink while still holding it: a process that opened the old file finds
        # it is no longer the one at the path and starts over (see acquire)
        with contextlib.suppress(OSError):
            if _same_file(self.fd, self.path):
                self.path.unlink()
        with contextlib.suppress(OSError):
            os.close(self.fd)
        self.fd = None

    def __enter__(self) -> Lock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _same_file(fd: int, path: Path) -> bool:
    try:
        a, b = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _holder(path: Path) -> tuple[int | None, str]:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None, ""
    first, _, rest = text.partition("\n")
    try:
        return int(first.strip()), rest.strip()
    except ValueError:
        return None, rest.strip()


def refusal(resource: str | Path, kind: str, pid: int | None, purpose: str) -> str:
    who = f"process {pid}" if pid is not None else "another process"
    doing = f" ({purpose})" if purpose else ""
    return (
        f"{kind} {resource} is in use by {who}{doing}; wait for it to finish or stop it "
        "(its plate stops when it ends)"
        if kind != "recording"
        else f"{resource} is being recorded by {who}{doing}; it is never replaced while "
        "in use: choose another --out"
    )


def acquire(resource: str | Path, kind: str, what: str) -> Lock:
    """Take the lock of ``resource`` (a device or file path) now, or raise LockedError.

    ``kind`` names it in messages ("serial port", "I2C bus", "recording"); ``what``
    says what this process uses it for (it is written into the lock file).
    """
    path = lock_dir() / _key(resource)
    for _ in range(20):  # (a holder releasing meanwhile: try again on the new file)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
        except OSError as e:
            raise LockedError(
                f"{kind} {resource}: cannot make its lock file {path} ({e.strerror})", None
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            pid, purpose = _holder(path)
            raise LockedError(refusal(resource, kind, pid, purpose), pid) from None
        if not _same_file(fd, path) or not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)  # released and removed between our open and our flock
            continue
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n{what}\n".encode("utf-8", "replace"))
        return Lock(str(resource), what, path, fd)
    raise LockedError(f"{kind} {resource}: its lock file {path} keeps changing", None)


def check_free(resource: str | Path, kind: str) -> None:
    """Raise LockedError if another process holds ``resource`` now (takes nothing)."""
    path = lock_dir() / _key(resource)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return  # no lock file: nobody holds it
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        pid, purpose = _holder(path)
        raise LockedError(refusal(resource, kind, pid, purpose), pid) from None
    finally:
        os.close(fd)
