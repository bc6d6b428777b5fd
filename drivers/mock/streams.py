"""Sample blocks straight from the world, without the device stack.

For estimator tests and benchmarks that need many seeded sessions quickly: the
world's sensing elements sampled at their true ODR, quantised like the chip's ADC,
an encoder of 4096 counts per turn read at 100 Hz, and the profile's commands
played on the world's plate. On a two-axis bench the tilt commands are played on
the world's tilt servo, and its encoder (4096 counts per turn too, the servo's own
angle) is read at the same instants as the spin's: ``TurntableSamples(axis="tilt")``,
yielded after the spin's block. Timestamps are the true sample instants (the device
stack's reconstruction error is measured separately, in the session tests).
Sessions on the real driver stack go through ``bench.session`` instead.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from common.config import BenchConfig
from common.plate import PlatePlant
from common.profiles import Profile
from common.specs import DEG, G0
from drivers.mock.world import World
from recordings.blocks import ImuSamples, TruthSamples, TurntableSamples

COUNTS_PER_TURN = 4096


def simulate_blocks(
    cfg: BenchConfig,
    profile: Profile,
    duration_s: float,
    drain_s: float = 0.05,
    encoder_hz: float = 100.0,
    truth_every: int = 10,
    world: World | None = None,
) -> Iterator[object]:
    """Yield ImuSamples, TurntableSamples and TruthSamples in time order."""
    world = world if world is not None else World(cfg)
    for c in profile.commands(duration_s, cfg.turntable.max_accel, cfg.tilt):
        if world.passive_plate and c.axis != "tilt":
            continue  # the servo holds torque off: a spring or a hand turns the plate
        plate = world.plate
        assert isinstance(plate, PlatePlant)
        plant = world.tilt if c.axis == "tilt" else plate
        assert plant is not None  # commands() refuses a tilting profile on one axis
        if c.kind == "velocity":
            plant.command_velocity(c.t_s, c.rate, c.accel)
        else:
            plant.command_position(c.t_s, c.angle, c.rate, c.accel)
    imus = list(world.imus.values())
    lsb = {
        imu.cfg.name: (
            imu.cfg.accel_range_g * G0 / 32768.0,
            imu.cfg.gyro_range_dps * DEG / 32768.0,
        )
        for imu in imus
    }
    taken = {imu.cfg.name: 0 for imu in imus}
    enc_k = 0
    n_drains = int(math.ceil(duration_s / drain_s))
    for d in range(1, n_drains + 1):
        t_end = min(d * drain_s, duration_s)
        for imu in imus:
            name = imu.cfg.name
            period = 1.0 / (imu.cfg.odr_hz * (1 + imu.odr_error))
            k_end = int(math.floor(t_end / period))
            ks = np.arange(taken[name], k_end + 1)
            taken[name] = k_end + 1
            if ks.size == 0:
                continue
            t = ks * period
            r = imu.read(t)
            al, gl = lsb[name]
            ra = np.clip(np.round(r.accel / al), -32768, 32767).astype(np.int16)
            rg = np.clip(np.round(r.gyro / gl), -32768, 32767).astype(np.int16)
            t_ns = np.round(t * 1e9).astype(np.int64)
            yield ImuSamples(
                name=name,
                t_ns=t_ns,
                raw_accel=ra,
                raw_gyro=rg,
                accel_lsb=al,
                gyro_lsb=gl,
                temperature=r.temperature.astype(np.float32),
                drain_t_ns=int(t_ns[-1]),
                overflow=False,
            )
            tr = imu.pop_truth()
            if tr is not None and truth_every:
                idx = np.nonzero(ks % truth_every == 0)[0]
                yield TruthSamples(
                    name=name,
                    t_ns=t_ns[idx],
                    specific_force=tr.specific_force[idx],
                    rate=tr.rate[idx],
                    accel_bias=tr.accel_bias[idx],
                    gyro_bias=tr.gyro_bias[idx],
                    temperature=tr.temperature[idx].astype(np.float32),
                    plate_angle=tr.plate_angle[idx],
                    tilt_angle=tr.tilt_angle[idx] if world.tilt is not None else None,
                )
        k_end = int(math.floor(t_end * encoder_hz))
        ke = np.arange(enc_k, k_end + 1)
        enc_k = k_end + 1
        if ke.size:
            t = ke / encoder_hz
            yield _encoder(world.plate, t, "spin")
            if world.tilt is not None:
                yield _encoder(world.tilt, t, "tilt")


def _encoder(plant, t: np.ndarray, axis: str) -> TurntableSamples:
    """One servo's reads at times t: its horn's angle, quantised to encoder counts."""
    st = plant.state(t)
    counts = np.round(st.angle * COUNTS_PER_TURN / (2 * math.pi)).astype(np.int32)
    n = t.size
    return TurntableSamples(
        t_ns=np.round(t * 1e9).astype(np.int64),
        latency_ns=np.zeros(n, np.int32),
        position=counts,
        angle=counts * (2 * math.pi / COUNTS_PER_TURN),
        velocity=st.rate.astype(np.float32),
        current=np.zeros(n, np.float32),
        voltage=np.full(n, 12.0, np.float32),
        temperature=np.full(n, 30.0, np.float32),
        hardware_error=np.zeros(n, np.uint8),
        axis=axis,
    )
