"""Real IMUs on a real I2C bus: skipped unless a bus is named (``pytest --i2c-bus 1``).

Probes 0x68 and 0x69, connects every supported chip found, reads a FIFO block and
checks that a board lying still measures about one g and little rotation.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.imu import CHIPS, open_imu, probe

pytestmark = pytest.mark.hardware

G0 = 9.80665


@pytest.fixture
def smbus(i2c_bus_number: int):
    smbus2 = pytest.importorskip("smbus2")
    try:
        bus = smbus2.SMBus(i2c_bus_number)
    except OSError as exc:
        pytest.fail(
            f"cannot open /dev/i2c-{i2c_bus_number}: {exc}; enable I2C (raspi-config or "
            "dtparam=i2c_arm=on) and add the user to the i2c group"
        )
    yield bus
    bus.close()


def test_imus_on_the_bus_read_one_g(smbus, i2c_bus_number: int) -> None:
    found = {a: probe(smbus, a) for a in (0x68, 0x69)}
    supported = {a: name for a, name in found.items() if name in CHIPS}
    if not supported:
        pytest.fail(
            f"no supported IMU on /dev/i2c-{i2c_bus_number} (0x68: {found[0x68]}, "
            f"0x69: {found[0x69]}); check wiring and `i2cdetect -y {i2c_bus_number}`"
        )
    for address, name in supported.items():
        imu = open_imu(
            name,
            smbus,
            address,
            {"odr_hz": 1000, "accel_range_g": 4, "gyro_range_dps": 250},
            bus_name=f"/dev/i2c-{i2c_bus_number}",
        )
        try:
            imu.read_block()  # whatever gathered since connect
            time.sleep(0.05)
            block = imu.read_block()
        finally:
            imu.close()
        assert not block.overflow
        assert 20 <= block.n <= imu.fifo_capacity_samples, f"{name}: {block.n} samples in 50 ms"
        norm = np.linalg.norm(block.accel.mean(axis=0))
        assert abs(norm - G0) < 0.1 * G0, f"{name} at 0x{address:02X}: |a| = {norm:.3f} m/s^2"
        assert np.all(np.abs(block.gyro.mean(axis=0)) < np.deg2rad(10))  # board at rest
        assert np.all((block.temperature > -40) & (block.temperature < 85))
