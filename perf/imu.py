"""IMU path speed: driver + fake I2C bus + chip emulation, and the wire's own budget.

Prints, for each chip and drain interval at 1 kHz:

- samples/s the host moves through driver + fake bus + emulated chip (wall clock,
  time spent inside read_block only; the simulated clock is virtual);
- I2C bytes per sample (address bytes and per-drain status/count reads included);
- how busy the 400 kHz wire is at that ODR, and the most samples/s the wire could
  carry with drains of that size (the physical limit, host latency not included).

No asserts: these are figures to read (``make bench`` / ``python -m perf.imu``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from common.clock import VirtualClock
from drivers.imu import CHIPS, open_imu
from drivers.mock.fake_i2c import FakeSMBus
from drivers.mock.fake_icm42688 import FakeIcm42688p
from drivers.mock.fake_mpu6050 import FakeMpu6050
from drivers.mock.imu_source import StaticSource

FAKES = {"ICM-42688-P": FakeIcm42688p, "MPU-6050": FakeMpu6050}
SCL_HZ = 400_000.0


@dataclass
class Run:
    chip: str
    odr_hz: float
    drain_ms: float
    samples: int
    drains: int
    overflows: int
    wall_s: float
    bus_bytes: int
    wire_s: float
    sim_s: float

    @property
    def host_rate(self) -> float:
        return self.samples / self.wall_s if self.wall_s else float("inf")

    @property
    def bytes_per_sample(self) -> float:
        return self.bus_bytes / self.samples if self.samples else float("nan")

    @property
    def wire_busy(self) -> float:
        return self.wire_s / self.sim_s

    @property
    def wire_max_rate(self) -> float:
        return self.samples / self.wire_s if self.wire_s else float("nan")


def run(chip: str, drain_ms: float, odr_hz: float = 1000.0, sim_s: float = 20.0) -> Run:
    clock = VirtualClock()
    bus = FakeSMBus(1, clock, scl_hz=SCL_HZ)
    bus.attach(0x68, FAKES[chip](StaticSource(), clock))
    imu = open_imu(chip, bus, 0x68, {"odr_hz": odr_hz}, clock=clock)
    imu.read_block()
    start = clock.now_ns()
    bytes0, wire0 = bus.bytes_transferred, bus.wire_time_ns
    period = round(drain_ms * 1e6)
    samples = overflows = 0
    wall = 0.0
    drains = int(sim_s * 1000 / drain_ms)
    for k in range(1, drains + 1):
        clock.advance_ns(max(0, start + k * period - clock.now_ns()))
        t = time.perf_counter()
        block = imu.read_block()
        wall += time.perf_counter() - t
        samples += block.n
        overflows += block.overflow
    imu.close()
    return Run(
        chip,
        odr_hz,
        drain_ms,
        samples,
        drains,
        overflows,
        wall,
        bus.bytes_transferred - bytes0,
        (bus.wire_time_ns - wire0) * 1e-9,
        (clock.now_ns() - start) * 1e-9,
    )


def main() -> None:
    print("IMU drivers through the fake I2C bus (400 kHz fast mode, 1 kHz ODR)")
    print(
        f"{'chip':12} {'drain':>7} {'samples/drain':>13} {'host samples/s':>15} "
        f"{'bytes/sample':>12} {'wire busy':>9} {'wire max samples/s':>18} {'overflows':>9}"
    )
    scenarios = [
        ("ICM-42688-P", 20.0),
        ("ICM-42688-P", 100.0),
        ("MPU-6050", 20.0),
        ("MPU-6050", 50.0),
        ("MPU-6050", 100.0),
    ]
    for chip, drain_ms in scenarios:
        r = run(chip, drain_ms)
        per_drain = r.samples / r.drains
        if r.samples == 0:
            print(
                f"{chip:12} {drain_ms:5.0f}ms {'(every drain found the FIFO overflowed)':>58} "
                f"{r.overflows:>4}/{r.drains}"
            )
            continue
        print(
            f"{chip:12} {drain_ms:5.0f}ms {per_drain:13.1f} {r.host_rate:15,.0f} "
            f"{r.bytes_per_sample:12.2f} {r.wire_busy:8.1%} {r.wire_max_rate:18,.0f} "
            f"{r.overflows:>4}/{r.drains}"
        )
    print()
    print("Physical budget of the wire at 400 kHz (9 bits per byte, FIFO bytes only):")
    for name, cls in CHIPS.items():
        per_sample = cls.BYTES_PER_SAMPLE
        print(
            f"  {name:12} {per_sample:2d} FIFO bytes/sample -> at most "
            f"{SCL_HZ / (9 * per_sample):,.0f} samples/s; FIFO holds "
            f"{cls.FIFO_BYTES // per_sample} samples = "
            f"{cls.FIFO_BYTES // per_sample} ms at 1 kHz"
        )
    print(
        "  MPU-6050: a drain every 100 ms at 1 kHz overflows its 85-sample FIFO; "
        "drain at least every 80 ms."
    )


if __name__ == "__main__":
    main()
