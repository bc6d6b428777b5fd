"""`make demo`: the main job on the built-in simulated bench.

Until sessions are built (issue: sessions, scheduler, recording) this runs the world
model alone: it turns the simulated plate through a CW/CCW carousel and shows what
the rotor and stator sensors see against the truth.
"""

from __future__ import annotations

import math

import numpy as np

from bench.config import load_config
from drivers.mock.world import World


def world_demo() -> None:
    cfg = load_config()
    world = World(cfg)
    rate = 2 * math.pi * 6 / 60
    print("modbench demo: the simulated world (sessions are not built yet)")
    print(
        f"site {cfg.site.name}: latitude {cfg.site.latitude_deg} deg, g = {world.gravity:.6f} m/s^2"
    )
    for leg in range(4):
        world.plate.command_velocity(leg * 30.0, rate * (-1) ** leg, 3.0)
    t = np.arange(0, 120, 0.001)
    for name, imu in world.imus.items():
        r = imu.read(t)
        tr = imu.pop_truth()
        mean_bias_mg = (r.accel - tr.specific_force).mean(axis=0) / 9.80665e-3
        print(
            f"  {name:6s} ({imu.cfg.role}): mean accel - truth = {np.round(mean_bias_mg, 2)} mg, "
            f"true bias = {np.round(tr.accel_bias.mean(axis=0) / 9.80665e-3, 2)} mg"
        )
    print(
        "  a still sensor cannot tell those apart; turning the rotor does "
        "(estimator: not built yet)"
    )


if __name__ == "__main__":
    world_demo()
