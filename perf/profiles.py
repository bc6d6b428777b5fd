"""The profile limit check's cost (printed by `make bench`, never asserted).

``bench config check`` and ``bench run --dry-run`` check a profile segment by
segment (``common.profiles.analyse``): the cost is the profile's commands, not the
session's length. Printed: the check of each built-in one-axis profile for an hour,
a day and the 7-day limit, in seconds and in loops.
"""

from __future__ import annotations

import time

from common.config import load_config
from common.profiles import check_limits, resolve_profile


def main() -> None:
    from perf.__main__ import the_loop

    loop = the_loop()
    tt = load_config().turntable
    print(f"  (the loop {loop:.3f} s)")
    for spec in ("carousel", "flips", "sine", "stationary"):
        cells = []
        for label, dur in (("1 h", 3600.0), ("1 day", 86400.0), ("7 days", 604800.0)):
            t0 = time.perf_counter()
            d = check_limits(resolve_profile(spec), dur, tt, "perf")
            wall = time.perf_counter() - t0
            cells.append(f"{label} {wall:.3f} s ({wall / loop:.2f} loops, {d.commands} commands)")
        print(f"  {spec:10s} " + "; ".join(cells))
