"""`make bench`: speed figures, measured and printed (never asserted).

Each section is a module with a ``main()``; a section whose module is not there yet
says so and the others still run.
"""

from __future__ import annotations

import importlib
import time

SECTIONS = [
    ("world model", "perf.world", "main"),
    ("IMU drivers", "perf.imu", "main"),
    ("turntable driver", "perf.turntable", "main"),
    ("profile limit check (config check, --dry-run)", "perf.profiles", "main"),
    ("sessions", "perf.session", "main"),
    ("estimator", "perf.estimator", "main"),
    ("two-axis bench", "perf.two_axis", "main"),
    ("passive modulation", "perf.passive", "main"),
    ("moving base: dead reckoning on a cart", "perf.navigation", "main"),
    ("noise (Allan terms, 3-hour stationary records)", "perf.noise", "main"),
    ("encoder zero on a horizontal axis, 20 deg off", "perf.encoder_zero", "main"),
]


#: the reference loop of DEVELOPERS.md, run as written: at module level (globals)
LOOP_CODE = compile("s = 0\nfor i in range(10_000_000):\n    s += i\n", "<the loop>", "exec")


def the_loop() -> float:
    """Best of three runs of the reference loop (DEVELOPERS.md), seconds."""
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        exec(LOOP_CODE, {})
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    loop = the_loop()
    print(f"== the loop (s = 0; for i in range(10_000_000): s += i, best of 3): {loop:.3f} s")
    print("   every wall time below is also given in loops (wall / loop) measured in this run")
    for title, module, func in SECTIONS:
        print(f"== {title}")
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            print(f"  not built yet ({e.name} missing)")
            continue
        getattr(mod, func)()
    loop_end = the_loop()
    print(f"== the loop again at the end: {loop_end:.3f} s (the machine's speed drifts)")


if __name__ == "__main__":
    main()
