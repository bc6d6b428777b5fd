"""The world model's speed: simulated minutes per wall second."""

from __future__ import annotations

import time

import numpy as np


def main() -> None:
    """Wall time to generate 10 simulated minutes of two IMUs at 1 kHz, plate at 100 Hz."""
    from common.config import load_config
    from drivers.mock.world import World

    world = World(load_config())
    world.plate.command_velocity(0.0, 2 * np.pi * 6 / 60, 3.0)
    minutes, drain_s = 10, 0.05
    n = round(1000 * drain_s)
    t0 = time.perf_counter()
    for k in range(round(minutes * 60 / drain_s)):
        for imu in world.imus.values():
            t = (k * n + np.arange(n)) / (1000.0 * (1 + imu.odr_error))
            imu.read(t)
            imu.pop_truth()
        world.plate.state(np.array([k * drain_s + 0.01 * j for j in range(5)]))
    wall = time.perf_counter() - t0
    sim = minutes * 60
    print(f"  {minutes} simulated minutes, 2 IMUs at 1 kHz in {drain_s * 1e3:.0f} ms blocks,")
    print(f"  plate at 100 Hz: {wall:.2f} s wall, {sim / wall:,.0f}x real time")
    print(f"  ({2 * sim * 1000 / wall:,.0f} samples/s with truth)")
