"""`make bench`: speed figures, measured and printed (never asserted).

Each section is a module with a ``main()``; a section whose module is not there yet
says so and the others still run.
"""

from __future__ import annotations

import importlib

SECTIONS = [
    ("world model", "perf.world", "main"),
    ("IMU drivers", "perf.imu", "main"),
    ("turntable driver", "perf.turntable", "main"),
    ("sessions", "perf.session", "main"),
    ("estimator", "perf.estimator", "main"),
]


def main() -> None:
    for title, module, func in SECTIONS:
        print(f"== {title}")
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            print(f"  not built yet ({e.name} missing)")
            continue
        getattr(mod, func)()


if __name__ == "__main__":
    main()
