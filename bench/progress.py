"""Progress for long commands: a line with an ETA that redraws itself on a terminal,
and on anything else (a CI log, a pipe) a plain line per step or per tenth, no
carriage returns."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    def __init__(self, label: str, stream: TextIO | None = None, quiet: bool = False) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.quiet = quiet
        self.t0 = time.monotonic()
        self.last_draw = 0.0
        self.last_what = ""
        self.last_tenth = -1
        self.drawn = False

    def eta(self, frac: float) -> str:
        el = time.monotonic() - self.t0
        if frac <= 0.02 or frac >= 1:
            return f"{el:.0f} s"
        left = el * (1 - frac) / frac
        return f"{el:.0f} s, about {left:.0f} s left"

    def __call__(self, what: str, frac: float) -> None:
        if self.quiet:
            return
        frac = min(max(frac, 0.0), 1.0)
        line = f"{self.label}: {what} {100 * frac:3.0f}% ({self.eta(frac)})"
        now = time.monotonic()
        if self.tty:
            if now - self.last_draw >= 0.2 or frac >= 1 or what != self.last_what:
                self.stream.write("\r\x1b[K" + line)
                self.stream.flush()
                self.last_draw = now
                self.drawn = True
        else:
            tenth = int(frac * 10)
            if what != self.last_what or tenth > self.last_tenth:
                self.stream.write(line + "\n")
                self.stream.flush()
            self.last_tenth = tenth
        self.last_what = what

    def done(self) -> None:
        if self.tty and self.drawn and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()
            self.drawn = False
