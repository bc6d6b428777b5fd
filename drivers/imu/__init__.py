"""I2C IMU drivers on smbus2: register maps as data, FIFO burst reads, SI units out.

    from smbus2 import SMBus
    from drivers.imu import open_imu

    with SMBus(1) as bus:
        imu = open_imu("ICM-42688-P", bus, 0x68, {"odr_hz": 1000, "accel_range_g": 4},
                       bus_name="/dev/i2c-1")
        block = imu.read_block()      # ImuBlock: accel m/s^2, gyro rad/s, temperature degC
        imu.close()

The same classes run on ``drivers.mock.fake_i2c.FakeSMBus`` in simulation.
"""

from __future__ import annotations

from typing import Any

from drivers.imu.base import FifoImu, settings_from
from drivers.imu.block import ImuBlock
from drivers.imu.errors import (
    ImuBusError,
    ImuError,
    ImuIdentityError,
    ImuNotFoundError,
    ImuStateError,
)
from drivers.imu.icm42688p import Icm42688p, Icm42688pSettings
from drivers.imu.identity import KNOWN_WHO_AM_I, WHO_AM_I_REGISTER
from drivers.imu.mpu6050 import Mpu6050, Mpu6050Settings

#: chip name -> driver class
CHIPS: dict[str, type[FifoImu]] = {"ICM-42688-P": Icm42688p, "MPU-6050": Mpu6050}


def open_imu(
    chip_name: str,
    bus: Any,
    address: int,
    settings: Any = None,
    clock: Any = None,
    **kwargs: Any,
) -> FifoImu:
    """Build the driver for ``chip_name`` and :meth:`~FifoImu.connect` it.

    ``settings`` is the chip's settings dataclass, a dict of its fields (e.g. a table
    from the bench config) or None for the defaults. Extra keyword arguments
    (``bus_name``, ``retries``, ``max_burst_bytes``) go to the driver.
    """
    try:
        cls = CHIPS[chip_name]
    except KeyError:
        raise ValueError(
            f"chip_name={chip_name!r} is not supported; allowed: {', '.join(CHIPS)}"
        ) from None
    driver = cls(bus, address, settings_from(cls.SETTINGS, settings), clock=clock, **kwargs)
    driver.connect()
    return driver


def probe(bus: Any, address: int) -> str | None:
    """Name of the chip answering at ``address``, or None if nothing answers.

    Reads WHO_AM_I (0x75) once, writes nothing. Returns a key of :data:`CHIPS` for
    supported chips, another family name for a known but unsupported one (e.g.
    "MPU-9250"), or ``"unknown (WHO_AM_I 0x5A)"``.
    """
    try:
        who = bus.read_byte_data(address, WHO_AM_I_REGISTER)
    except OSError:
        return None
    return KNOWN_WHO_AM_I.get(who, f"unknown (WHO_AM_I 0x{who:02X})")


__all__ = [
    "CHIPS",
    "FifoImu",
    "Icm42688p",
    "Icm42688pSettings",
    "ImuBlock",
    "ImuBusError",
    "ImuError",
    "ImuIdentityError",
    "ImuNotFoundError",
    "ImuStateError",
    "Mpu6050",
    "Mpu6050Settings",
    "open_imu",
    "probe",
    "settings_from",
]
