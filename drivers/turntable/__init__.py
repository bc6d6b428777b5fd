"""Turntable driver: a Dynamixel X-series servo on dynamixel-sdk (Protocol 2.0).

from dynamixel_sdk import PortHandler
from drivers.turntable import Turntable

with Turntable(PortHandler("/dev/ttyUSB0"), 1, "XM430-W350") as tt:
    tt.connect(57600)
    tt.spin(2 * math.pi * 6 / 60, 3.0)     # 6 rpm, 3 rad/s^2
    state = tt.read_state()
# leaving the block stops the plate and turns torque off
"""

from drivers.turntable.control_table import (
    CONTROL_TABLES,
    TABLES_BY_NUMBER,
    ControlItem,
    ControlTable,
    OperatingMode,
    control_table,
    model_name,
)
from drivers.turntable.driver import Turntable
from drivers.turntable.errors import (
    CommCorruptError,
    CommError,
    CommTimeoutError,
    ModelMismatchError,
    NoServoError,
    PortError,
    PortLostError,
    ServoAlarm,
    ServoStatusError,
    TorqueOnError,
    TurntableError,
    TurntableLimitError,
)
from drivers.turntable.state import ServoInfo, StopReport, TurntableState

__all__ = [
    "CONTROL_TABLES",
    "TABLES_BY_NUMBER",
    "CommCorruptError",
    "CommError",
    "CommTimeoutError",
    "ControlItem",
    "ControlTable",
    "ModelMismatchError",
    "NoServoError",
    "OperatingMode",
    "PortError",
    "PortLostError",
    "ServoAlarm",
    "ServoInfo",
    "ServoStatusError",
    "StopReport",
    "TorqueOnError",
    "Turntable",
    "TurntableError",
    "TurntableLimitError",
    "TurntableState",
    "control_table",
    "model_name",
]
