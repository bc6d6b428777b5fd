"""How honest `bench noise`'s 95 % intervals are: their coverage over seeds.

``perf/noise.py`` checks one seed's 3-hour records (36 terms a chip: N, B and K of
three axes, two kinds, two sensors); whether the one or two terms outside their 95 %
interval mean anything depends on how often the truth falls outside over many
seeds. This runs the same 3-hour simulation for several seeds and counts, per chip,
kind and term, the intervals that hold the truth. ``python -m perf.noise_coverage
[SEEDS] [HOURS] [FIRST_SEED]`` (not part of `make bench`: 12 three-hour records take about half
an hour here; docs/estimator-model.md has the figures).
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict

from perf.noise import CORE, run_chip

CHIPS = ("ICM-42688-P", "MPU-6050")


def coverage(seeds: range, duration_s: float) -> dict:
    """(chip, kind, term) -> [inside, total]; and the rows outside."""
    counts: dict[tuple[str, str, str], list[int]] = defaultdict(lambda: [0, 0])
    outside = []
    for seed in seeds:
        for chip in CHIPS:
            t0 = time.perf_counter()
            r = run_chip(chip, duration_s, seed)
            n_out = 0
            for row in r["rows"]:
                lo, hi = row["ci95"]
                ok = lo <= row["truth"] <= hi
                c = counts[(chip, row["kind"], row["term"])]
                c[0] += ok
                c[1] += 1
                if not ok:
                    outside.append((seed, chip, row))
                    n_out += 1
            print(
                f"  seed {seed} {chip}: {n_out} of {len(r['rows'])} outside "
                f"({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
            for row in r["rows"]:
                lo, hi = row["ci95"]
                if not lo <= row["truth"] <= hi:
                    print("    " + _describe(seed, chip, row), flush=True)
    return {"counts": dict(counts), "outside": outside}


def main(argv: list[str]) -> None:
    n = int(argv[0]) if argv else 6
    hours = float(argv[1]) if len(argv) > 1 else 3.0
    first = int(argv[2]) if len(argv) > 2 else 1
    res = coverage(range(first, first + n), hours * 3600.0)
    total_in = total = 0
    for chip in CHIPS:
        for kind in ("accel", "gyro"):
            for term in CORE:
                i, t = res["counts"][(chip, kind, term)]
                total_in += i
                total += t
                print(f"  {chip:11s} {kind:5s} {term:20s} inside {i:3d} of {t:3d} ({i / t:.0%})")
    print(
        f"  all: inside {total_in} of {total} ({total_in / total:.1%}); outside "
        f"{total - total_in}, expected {0.05 * total:.1f} at 95 %"
    )
    for seed, chip, row in res["outside"]:
        print("    " + _describe(seed, chip, row))


def _describe(seed: int, chip: str, row: dict) -> str:
    lo, hi = row["ci95"]
    side = "below" if row["truth"] < lo else "above"
    edge = lo if row["truth"] < lo else hi
    return (
        f"outside: seed {seed} {chip} {row['role']} {row['kind']} {row['term']} "
        f"{row['axis']}: fit {row['value']:.4g} [{lo:.4g}, {hi:.4g}], truth "
        f"{row['truth']:.4g} ({side} the interval by {abs(row['truth'] / edge - 1):.1%})"
    )


if __name__ == "__main__":
    main(sys.argv[1:])
