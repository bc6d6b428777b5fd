"""On a real servo: pytest --dxl-port /dev/ttyUSB0 [--dxl-baud 57600] [--dxl-id 1].

Moves the plate a few degrees at low speed; keep hands and cables clear.
The model is taken from what answers (XM430-W350 or XL430-W250).
"""

from __future__ import annotations

import math

import pytest
from dynamixel_sdk import PacketHandler, PortHandler

from common.clock import WallClock
from drivers.turntable import Turntable, model_name

pytestmark = pytest.mark.hardware


@pytest.fixture
def turntable(dxl_port):
    port_name, baud, servo_id = dxl_port
    port = PortHandler(port_name)
    assert port.setBaudRate(baud), f"cannot set {baud} baud on {port_name}"
    model_number, result, _ = PacketHandler(2.0).ping(port, servo_id)
    port.closePort()
    assert result == 0, f"no answer from id {servo_id} on {port_name} at {baud} baud"
    tt = Turntable(PortHandler(port_name), servo_id, model_name(model_number), WallClock())
    tt.connect(baud)
    yield tt
    report = tt.close()
    assert report.ok, report.summary()


def test_ping_and_read_state(turntable: Turntable) -> None:
    assert turntable.ping() == turntable.table.model_number
    state = turntable.read_state()
    assert 9.0 < state.input_voltage_v < 15.0
    assert 0.0 < state.temperature_c < 80.0
    assert state.window_ns > 0
    assert state.hardware_errors == (), state.hardware_errors


def test_tiny_move_and_stop(turntable: Turntable) -> None:
    start = turntable.read_state().angle_rad
    turntable.goto(start + math.radians(5), 2 * math.pi * 5 / 60, 2.0)
    arrived = turntable.wait_until_arrived(timeout_s=5.0)
    assert arrived.angle_rad == pytest.approx(start + math.radians(5), abs=math.radians(0.5))
    report = turntable.stop()
    assert report.ok, report.summary()
    assert not turntable.torque_enabled()


def test_spin_slowly_then_stop(turntable: Turntable) -> None:
    turntable.spin(2 * math.pi * 2 / 60, 1.0)
    states = list(turntable.monitor(1.5, 0.05))
    assert states[-1].rpm == pytest.approx(2.0, abs=0.3)
    report = turntable.stop()
    assert report.ok, report.summary()
    assert abs(turntable.read_state().velocity_rad_s) < 0.05
