"""The stock PortHandler on a pseudo-terminal served by the emulator (wall clock).

This is the path a real U2D2 takes: pyserial opens a tty, the SDK busy-polls it with
its real-time packet timeout. Kept short; these machines stall now and then, which
the driver's retries absorb.
"""

from __future__ import annotations

import math

import pytest
from dynamixel_sdk import PortHandler

from common.clock import WallClock
from common.plate import PlatePlant
from drivers.mock.servo_emulator import ServoEmulator
from drivers.mock.servo_pty import PtyServoServer
from drivers.turntable import NoServoError, Turntable


@pytest.fixture
def server():
    clock = WallClock()
    servo = ServoEmulator(PlatePlant(t0_s=clock.now_s()), clock, "XM430-W350", 1, 57600)
    with PtyServoServer(servo, clock) as srv:
        yield srv, servo, clock
    assert srv.error is None


def test_stock_port_handler_on_a_pty(server) -> None:
    srv, servo, clock = server
    port = PortHandler(srv.path)
    tt = Turntable(port, 1, "XM430-W350", clock=clock)
    try:
        info = tt.connect(57600)
        assert info.model_number == 1020 and info.port == srv.path
        assert srv.line_baud() == 57600
        state = tt.read_state()
        assert state.input_voltage_v == pytest.approx(12.0)
        assert 0 < state.window_ns < 200_000_000  # (a host stall can land inside it)
        tt.spin(2 * math.pi * 20 / 60, 20.0)
        for _ in tt.monitor(0.2, 0.02):
            pass
        assert tt.read_state().rpm > 10
    finally:
        report = tt.close()
    assert report.ok, report
    assert not servo.torque


def test_nothing_answers_at_a_wrong_baud(server) -> None:
    srv, servo, clock = server
    tt = Turntable(PortHandler(srv.path), 1, "XM430-W350", clock=clock, retries=1)
    with pytest.raises(NoServoError, match="at 1000000 baud"):
        tt.connect(1_000_000)
    assert srv.line_baud() == 1_000_000
    assert servo.packets_received == 0
    tt.port.closePort()


def test_late_status_packets_on_a_tty_are_refused(server) -> None:
    srv, servo, clock = server
    tt = Turntable(PortHandler(srv.path), 1, "XM430-W350", clock=clock)
    try:
        tt.connect(57600)
        tt.spin(2 * math.pi * 20 / 60, 20.0)
        for _ in tt.monitor(0.2, 0.02):
            pass
        for _ in range(3):
            servo.inject_reply_fault("late")  # it misses the SDK's 34 ms timeout
            state = tt.read_state()
            truth = servo.plant.state(state.t_s).angle[0]
            rate = 2 * math.pi * 20 / 60
            assert (
                abs(state.angle_rad - truth)
                < 2 * 2 * math.pi / 4096 + rate * state.window_ns * 1e-9
            )
        assert tt.stale_replies >= 3
    finally:
        assert tt.close().ok
