"""WHO_AM_I values of the InvenSense / TDK family, for probing and for error messages.

All of these keep WHO_AM_I at register 0x75 (bank 0 on the ICM-426xx parts). Only
the chips in :data:`drivers.imu.CHIPS` have drivers; the others are named so that an
error can say what was found instead of just a number.
"""

from __future__ import annotations

#: register holding the identity byte on every chip listed here
WHO_AM_I_REGISTER = 0x75

#: WHO_AM_I value -> chip name (MPU-6000 and MPU-9150 also answer 0x68)
KNOWN_WHO_AM_I: dict[int, str] = {
    0x47: "ICM-42688-P",
    0x68: "MPU-6050",
    0x70: "MPU-6500",
    0x71: "MPU-9250",
    0x73: "MPU-9255",
    0x12: "ICM-20602",
    0x98: "ICM-20689",
    0xAF: "ICM-20608-G",
    0x42: "ICM-42605",
    0x67: "ICM-42670-P",
}


def describe_who_am_i(value: int) -> str:
    """``"looks like MPU-6050"`` or a hint that the byte matches nothing known."""
    name = KNOWN_WHO_AM_I.get(value)
    if name is not None:
        return f"looks like {name}"
    return "matches no InvenSense/TDK IMU modbench knows; another device at this address?"
