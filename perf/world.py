"""The world model's speed: simulated minutes per wall second."""

from __future__ import annotations

import time

import numpy as np


def _run(two_axis: bool, minutes: int, drain_s: float) -> float:
    """Wall time of ``minutes`` of both IMUs at 1 kHz in ``drain_s`` blocks, and the
    servos read at 100 Hz; a two-axis world tilts by 90 degrees every minute."""
    from common.config import load_config
    from drivers.mock.world import World

    world = World(load_config(None, two_axis=two_axis))
    world.plate.command_velocity(0.0, 2 * np.pi * 6 / 60, 3.0)
    servos = [world.plate] if world.tilt is None else [world.plate, world.tilt]
    n = round(1000 * drain_s)
    t0 = time.perf_counter()
    for k in range(round(minutes * 60 / drain_s)):
        t_k = k * drain_s
        if world.tilt is not None and k % round(60 / drain_s) == 0 and k:
            world.tilt.command_position(
                t_k, np.radians(90.0 * (k // round(60 / drain_s) % 2)), 0.5, 2.0
            )
        for imu in world.imus.values():
            t = (k * n + np.arange(n)) / (1000.0 * (1 + imu.odr_error))
            imu.read(t)
            imu.pop_truth()
        for plant in servos:
            plant.state(np.array([t_k + 0.01 * j for j in range(round(drain_s * 100))]))
    return time.perf_counter() - t0


def main() -> None:
    """Wall time to generate 10 simulated minutes of two IMUs at 1 kHz, plate at 100 Hz."""
    minutes, drain_s = 10, 0.05
    wall = _run(False, minutes, drain_s)
    sim = minutes * 60
    print(f"  {minutes} simulated minutes, 2 IMUs at 1 kHz in {drain_s * 1e3:.0f} ms blocks,")
    print(f"  plate at 100 Hz: {wall:.2f} s wall, {sim / wall:,.0f}x real time")
    print(f"  ({2 * sim * 1000 / wall:,.0f} samples/s with truth)")
    wall2 = _run(True, minutes, drain_s)
    print(
        f"  two-axis world (tilt moves every minute, both servos at 100 Hz): {wall2:.2f} s wall, "
        f"{sim / wall2:,.0f}x real time"
    )


if __name__ == "__main__":
    main()
