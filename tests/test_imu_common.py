"""Both drivers through the fake bus: registry, probing, retries, ODR error, statistics."""

from __future__ import annotations

import errno

import numpy as np
import pytest

from common.clock import VirtualClock
from drivers.imu import CHIPS, ImuBusError, open_imu, probe
from drivers.imu.icm42688p import Icm42688p
from drivers.imu.mpu6050 import Mpu6050
from drivers.mock.fake_i2c import FakeSMBus
from drivers.mock.fake_i2c_chip import RegisterChip
from drivers.mock.fake_icm42688 import FakeIcm42688p
from drivers.mock.fake_mpu6050 import FakeMpu6050
from drivers.mock.imu_source import ImuReading, StaticSource

FAKES = {"ICM-42688-P": FakeIcm42688p, "MPU-6050": FakeMpu6050}
G0 = 9.80665


class GaussianSource:
    """White noise of known sigma around a known mean, per axis."""

    def __init__(self, accel, gyro, sigma_accel, sigma_gyro, odr_error=0.0, seed=7) -> None:
        self.accel, self.gyro = np.asarray(accel, float), np.asarray(gyro, float)
        self.sigma_accel, self.sigma_gyro = sigma_accel, sigma_gyro
        self.odr_error = odr_error
        self.rng = np.random.default_rng(seed)
        self.last_t = -np.inf

    def read(self, t_s: np.ndarray) -> ImuReading:
        t = np.asarray(t_s, float)
        assert t.size == 0 or t[0] >= self.last_t, "times must not go backwards"
        self.last_t = t[-1] if t.size else self.last_t
        n = t.size
        return ImuReading(
            t_s=t,
            accel=self.accel + self.sigma_accel * self.rng.standard_normal((n, 3)),
            gyro=self.gyro + self.sigma_gyro * self.rng.standard_normal((n, 3)),
            temperature=np.full(n, 31.0),
        )


def one_chip(chip: str, source=None, settings=None, address=0x68):
    clock = VirtualClock()
    bus = FakeSMBus(1, clock)
    fake = FAKES[chip](source or StaticSource(), clock)
    bus.attach(address, fake)
    imu = open_imu(chip, bus, address, settings, clock=clock)
    return imu, bus, fake, clock


def test_registry() -> None:
    assert {"ICM-42688-P": Icm42688p, "MPU-6050": Mpu6050} == CHIPS
    assert Icm42688p(FakeSMBus(1), 0x68).fifo_capacity_samples == 128
    assert Mpu6050(FakeSMBus(1), 0x69).fifo_capacity_samples == 85
    assert (Icm42688p.BYTES_PER_SAMPLE, Mpu6050.BYTES_PER_SAMPLE) == (16, 12)


def test_open_imu_takes_a_settings_dict_and_refuses_unknowns() -> None:
    imu, bus, fake, clock = one_chip("MPU-6050", settings={"odr_hz": 500, "accel_range_g": 8})
    assert imu.connected and imu.nominal_odr_hz == 500
    assert imu.accel_lsb == pytest.approx(G0 / 4096)
    clock.advance_ns(20_000_000)
    assert imu.read_block().n == 10
    with pytest.raises(ValueError, match=r"unknown setting\(s\) odr .*known: accel_range_g"):
        open_imu("MPU-6050", bus, 0x68, {"odr": 500}, clock=clock)
    with pytest.raises(ValueError, match="allowed: ICM-42688-P, MPU-6050"):
        open_imu("BMI270", bus, 0x68, None, clock=clock)


class Unknown(RegisterChip):
    def read_register(self, register: int) -> int:
        return 0x5A

    def write_register(self, register: int, value: int) -> None:
        pass


def test_probe_names_what_answers_and_writes_nothing() -> None:
    clock = VirtualClock()
    bus = FakeSMBus(1, clock, record=True)
    bus.attach(0x68, FakeIcm42688p(StaticSource(), clock))
    bus.attach(0x69, FakeMpu6050(StaticSource(), clock))
    bus.attach(0x6A, Unknown(clock))
    found = {a: probe(bus, a) for a in (0x68, 0x69, 0x6A, 0x6B)}
    assert found == {
        0x68: "ICM-42688-P",
        0x69: "MPU-6050",
        0x6A: "unknown (WHO_AM_I 0x5A)",
        0x6B: None,
    }
    assert all(op.kind == "read" and op.register == 0x75 for op in bus.log)


@pytest.mark.parametrize("chip", CHIPS)
def test_transient_bus_errors_are_retried_and_counted(chip: str) -> None:
    imu, bus, fake, clock = one_chip(chip)
    clock.advance_ns(10_000_000)
    bus.fail_next(2, errno.EIO, address=0x68)
    t0 = clock.now_ns()
    block = imu.read_block()
    # the two retries waited 1 ms, then 2 ms (the back-off), and the failed transfers
    # took their time too: the samples of those 13 ms or so came as well
    assert imu.bus_retries == 2 and 13 <= block.n <= 14
    assert clock.now_ns() - t0 >= 3_000_000


@pytest.mark.parametrize("chip", CHIPS)
def test_a_persistent_bus_error_is_raised_clearly(chip: str) -> None:
    imu, bus, fake, clock = one_chip(chip)
    bus.fail_next(10, errno.ETIMEDOUT)
    with pytest.raises(ImuBusError) as exc:
        imu.read_block()
    assert exc.value.errno == errno.ETIMEDOUT and imu.bus_retries == 5
    msg = str(exc.value)
    assert f"{chip} at 0x68 on /dev/i2c-1 (simulated)" in msg and "failed 6 time(s)" in msg
    assert "wiring" in msg


def test_errors_that_are_not_transient_are_not_retried() -> None:
    imu, bus, fake, clock = one_chip("ICM-42688-P")
    bus.fail_next(1, errno.EBADF)
    with pytest.raises(ImuBusError, match="failed 1 time"):
        imu.read_block()
    assert imu.bus_retries == 0


@pytest.mark.parametrize("chip", CHIPS)
@pytest.mark.parametrize("odr_error", [0.02, -0.03])
def test_sample_count_follows_the_true_odr(chip: str, odr_error: float) -> None:
    imu, bus, fake, clock = one_chip(chip, StaticSource(odr_error=odr_error))
    start = imu.read_block().t_ns  # everything up to here is discarded
    total = 0
    for k in range(1, 501):  # drain every 20 ms for 10 s
        target = start + k * 20_000_000
        clock.advance_ns(max(0, target - clock.now_ns()))
        block = imu.read_block()
        assert not block.overflow
        total += block.n
    assert abs(total - 10 * 1000 * (1 + odr_error)) <= 1


@pytest.mark.parametrize("chip", CHIPS)
def test_noise_statistics_survive_the_whole_path(chip: str) -> None:
    mean_a, mean_g = np.array([0.3, -0.5, 9.79]), np.array([0.01, -0.02, 0.005])
    sigma_a, sigma_g = 0.02, 0.002
    source = GaussianSource(mean_a, mean_g, sigma_a, sigma_g)
    imu, bus, fake, clock = one_chip(chip, source)
    blocks = []
    while sum(b.n for b in blocks) < 4000:
        clock.advance_ns(50_000_000)
        blocks.append(imu.read_block())
    accel = np.concatenate([b.accel for b in blocks])
    gyro = np.concatenate([b.gyro for b in blocks])
    n = accel.shape[0]
    # the MPU-6050 low-pass filters its samples (the DLPF the driver sets, 184/188 Hz at
    # 1 kHz): its white noise comes out by the filter's noise gain, correlated over a
    # few samples (fewer independent ones for the spread's check)
    gains, n_eff = (1.0, 1.0), n
    if chip == "MPU-6050":
        gains = tuple(_noise_gain(bw, d) for bw, d in ((184.0, 2.0e-3), (188.0, 1.9e-3)))
        n_eff = n / 4
    for x, mean, sigma, lsb, gain in (
        (accel, mean_a, sigma_a, imu.accel_lsb, gains[0]),
        (gyro, mean_g, sigma_g, imu.gyro_lsb, gains[1]),
    ):
        sigma_q = np.sqrt((gain * sigma) ** 2 + lsb**2 / 12)  # (filtered) noise plus rounding
        stderr = np.sqrt(sigma**2 + lsb**2 / 12) / np.sqrt(n)  # (the DC gain is 1)
        assert np.all(np.abs(x.mean(axis=0) - mean) < 4 * stderr)
        assert np.all(np.abs(x.std(axis=0, ddof=1) / sigma_q - 1) < 4 / np.sqrt(2 * n_eff))


def _noise_gain(bandwidth_hz: float, delay_s: float) -> float:
    """sqrt(sum h^2) of the fake's DLPF model at 1 kHz (drivers.mock.dlpf)."""
    from drivers.mock.dlpf import LowPassDelay

    f = LowPassDelay(bandwidth_hz, delay_s, 1000.0)
    f.process(np.zeros((1, 1)))
    impulse = np.zeros((5000, 1))
    impulse[0] = 1.0
    return float(np.sqrt(np.sum(f.process(impulse) ** 2)))


def test_two_chips_share_one_bus() -> None:
    clock = VirtualClock()
    bus = FakeSMBus(1, clock)
    bus.attach(0x68, FakeIcm42688p(StaticSource(accel=(0, 0, G0)), clock))
    bus.attach(0x69, FakeMpu6050(StaticSource(accel=(0, G0, 0)), clock))
    icm = open_imu("ICM-42688-P", bus, 0x68, clock=clock)
    mpu = open_imu("MPU-6050", bus, 0x69, clock=clock)
    assert icm.read_block().overflow  # the MPU-6050's 150 ms connect: the ICM's FIFO filled
    mpu.read_block()
    clock.advance_ns(20_000_000)
    a, b = icm.read_block(), mpu.read_block()
    assert a.n >= 20 and b.n >= 20 and not (a.overflow or b.overflow)
    assert np.allclose(a.accel, [0, 0, G0], atol=2e-3) and np.allclose(
        b.accel, [0, G0, 0], atol=2e-3
    )


@pytest.mark.parametrize("chip", CHIPS)
def test_context_manager_connects_and_puts_the_chip_to_sleep(chip: str) -> None:
    clock = VirtualClock()
    bus = FakeSMBus(1, clock)
    fake = FAKES[chip](StaticSource(), clock)
    bus.attach(0x68, fake)
    with CHIPS[chip](bus, 0x68, clock=clock) as imu:
        clock.advance_ns(5_000_000)
        assert imu.read_block().n == 5
    generated = fake.samples_generated
    clock.advance_ns(50_000_000)
    bus.read_byte_data(0x68, 0x75)
    assert fake.samples_generated == generated and not imu.connected


def test_world_model_through_driver_and_fake_bus_matches_its_truth() -> None:
    """The default simulated bench: what the drivers deliver is the world's truth,
    scaled and biased by the drawn sensor errors, plus noise and rounding only."""
    from common.config import load_config
    from drivers.mock.world import World

    cfg = load_config(None)
    clock = VirtualClock()
    world = World(cfg, clock)
    bus = FakeSMBus(1, clock)
    for c in cfg.imus:
        bus.attach(c.address, FAKES[c.chip](world.imu(c.name), clock))
    drivers = {
        c.name: open_imu(
            c.chip,
            bus,
            c.address,
            {
                "odr_hz": c.odr_hz,
                "accel_range_g": c.accel_range_g,
                "gyro_range_dps": c.gyro_range_dps,
            },
            clock=clock,
        )
        for c in cfg.imus
    }
    for d in drivers.values():
        d.read_block()  # discard what gathered while the other chip was connecting
    for name in drivers:
        world.imu(name).pop_truth()
    blocks: dict[str, list] = {name: [] for name in drivers}
    for _ in range(60):
        clock.advance_ns(20_000_000)
        for name, d in drivers.items():
            blocks[name].append(d.read_block())
    for name, d in drivers.items():
        sim = world.imu(name)
        truth = sim.pop_truth()
        p = sim.params
        accel = np.concatenate([b.accel for b in blocks[name]])
        gyro = np.concatenate([b.gyro for b in blocks[name]])
        temp = np.concatenate([b.temperature for b in blocks[name]])
        assert not any(b.overflow for b in blocks[name])
        assert abs(truth.t_s.size - accel.shape[0]) <= 3  # the last burst's stragglers
        want_a = (truth.specific_force @ p.accel_scale.T + truth.accel_bias).mean(axis=0)
        want_g = (truth.rate @ p.gyro_scale.T + truth.gyro_bias).mean(axis=0)
        n = accel.shape[0]
        se_a = np.hypot(p.accel_noise_sigma, d.accel_lsb / np.sqrt(12)) / np.sqrt(n)
        se_g = np.hypot(p.gyro_noise_sigma, d.gyro_lsb / np.sqrt(12)) / np.sqrt(n)
        assert np.all(np.abs(accel.mean(axis=0) - want_a) < 4 * se_a + 1e-9)
        assert np.all(np.abs(gyro.mean(axis=0) - want_g) < 4 * se_g + 1e-9)
        assert abs(np.linalg.norm(accel.mean(axis=0)) - world.gravity) < 0.05 * world.gravity
        assert abs(temp.mean() - truth.temperature.mean()) < 0.5 / 2.07 + 0.05
