"""The driver through the real dynamixel-sdk against the emulated servo.

Virtual time: every transaction costs its wire time at the baud plus the servo's
Return Delay Time, SDK timeouts expire in virtual time, and the plate moves as
PlatePlant says. Nothing of the driver is mocked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
from dynamixel_sdk import PacketHandler

from common.clock import VirtualClock
from common.plate import PlatePlant
from drivers.mock.servo_emulator import ServoEmulator
from drivers.mock.servo_port import EmulatedPortHandler, simulated_turntable_port
from drivers.turntable import (
    CommCorruptError,
    ModelMismatchError,
    NoServoError,
    OperatingMode,
    PortError,
    ServoAlarm,
    ServoStatusError,
    TorqueOnError,
    Turntable,
    TurntableError,
    TurntableLimitError,
)
from drivers.turntable.control_table import POSITION_RAD, VELOCITY_RAD_S

RPM = 2 * math.pi / 60
COUNT = POSITION_RAD


@dataclass
class Bench:
    tt: Turntable
    servo: ServoEmulator
    plant: PlatePlant
    clock: VirtualClock
    port: EmulatedPortHandler

    def truth_rate(self) -> float:
        return float(self.plant.state(self.clock.now_s()).rate[0])


def make_bench(
    baud: int = 1_000_000, model: str = "XM430-W350", ripple: float = 0.005, **connect: object
) -> Bench:
    clock = VirtualClock()
    plant = PlatePlant(ripple_fraction=ripple)
    port = simulated_turntable_port(plant, clock, model=model, baud=baud)
    tt = Turntable(port, 1, model, clock=clock)
    tt.connect(baud, **connect)  # type: ignore[arg-type]
    return Bench(tt, port.emulator, plant, clock, port)


@pytest.fixture
def bench() -> Bench:
    return make_bench()


def assert_at_rest_torque_off(b: Bench) -> None:
    b.clock.advance_ns(50_000_000)  # (at rest means it stays at rest)
    assert b.truth_rate() == 0.0
    assert not b.servo.torque


# -- connect ---------------------------------------------------------------------------------
def test_connect_reads_who_answers(bench: Bench) -> None:
    info = bench.tt.info
    assert info is not None
    assert (info.model, info.model_number, info.firmware, info.servo_id) == (
        "XM430-W350",
        1020,
        46,
        1,
    )
    assert bench.servo.register("Bus Watchdog") == 25  # armed: 0.5 s
    assert bench.tt.operating_mode == OperatingMode.POSITION  # the factory default
    assert bench.tt.velocity_limit_rad_s == pytest.approx(200 * VELOCITY_RAD_S)


def test_connect_to_the_wrong_model() -> None:
    clock = VirtualClock()
    port = simulated_turntable_port(PlatePlant(), clock, model="XL430-W250")
    with pytest.raises(ModelMismatchError, match=r"found model 1060 \(XL430-W250\)"):
        Turntable(port, 1, "XM430-W350", clock=clock).connect(57600)


@pytest.mark.parametrize(("servo_id", "baud"), [(2, 57600), (1, 1_000_000)])
def test_connect_with_the_wrong_id_or_baud(servo_id: int, baud: int) -> None:
    clock = VirtualClock()
    port = simulated_turntable_port(PlatePlant(), clock, baud=57600)
    tt = Turntable(port, servo_id, "XM430-W350", clock=clock)
    with pytest.raises(NoServoError, match="--scan-bauds"):
        tt.connect(baud)
    assert port.emulator.packets_received == 0


def test_connect_restores_status_return_level() -> None:
    clock = VirtualClock()
    port = simulated_turntable_port(PlatePlant(), clock)
    port.emulator.set_register("Status Return Level", 1)  # another program lowered it
    tt = Turntable(port, 1, "XM430-W350", clock=clock)
    tt.connect(57600)  # its writes would go unanswered otherwise
    assert port.emulator.register("Status Return Level") == 2
    assert port.emulator.register("Bus Watchdog") == 25
    assert tt.comm_retries == 0


def test_a_missing_port() -> None:
    port = simulated_turntable_port()
    port.unplug()
    with pytest.raises(PortError, match="does not exist: is the U2D2 plugged in"):
        Turntable(port).connect(57600)


def test_nothing_before_connect() -> None:
    port = simulated_turntable_port()
    tt = Turntable(port, 1, "XM430-W350")  # no I/O in the constructor
    assert port.ser is None
    with pytest.raises(PortError, match="not open; call connect"):
        tt.read_state()


# -- state -----------------------------------------------------------------------------------
def test_read_state_is_one_transaction_stamped_around_it(bench: Bench) -> None:
    n0 = bench.servo.packets_received
    state = bench.tt.read_state()
    assert bench.servo.packets_received == n0 + 1
    # 14 + 38 bytes at 1 Mbps = 520 us, plus the 500 us default Return Delay Time
    assert state.t_after_ns - state.t_before_ns == 1_020_000
    assert state.t_ns == (state.t_before_ns + state.t_after_ns) // 2
    assert state.input_voltage_v == pytest.approx(12.0)
    assert state.temperature_c == 28.0
    assert state.hardware_errors == ()
    assert state.current_a == 0.0 and state.load_percent is None
    assert not state.moving


def test_xl430_reports_load_not_current() -> None:
    b = make_bench(model="XL430-W250")
    state = b.tt.read_state()
    assert state.current_a is None and state.load_percent == 0.0


# -- refusals --------------------------------------------------------------------------------
def test_mode_change_refused_with_torque_on(bench: Bench) -> None:
    bench.tt.goto(1.0, 5 * RPM, 2.0)
    n0 = bench.servo.packets_received
    with pytest.raises(TorqueOnError, match="torque is on and Operating Mode is in EEPROM"):
        bench.tt.set_mode(OperatingMode.VELOCITY)
    assert bench.servo.mode == OperatingMode.EXTENDED_POSITION
    assert bench.servo.packets_received == n0 + 2  # it read mode and torque, wrote nothing
    with pytest.raises(TorqueOnError):
        bench.tt.spin(6 * RPM, 3.0)


def test_forced_mode_change_stops_first(bench: Bench) -> None:
    bench.tt.spin(10 * RPM, 5.0)
    bench.clock.advance_ns(1_000_000_000)
    bench.tt.set_mode(OperatingMode.EXTENDED_POSITION, force=True)
    assert bench.servo.mode == OperatingMode.EXTENDED_POSITION
    assert_at_rest_torque_off(bench)


def test_servo_refuses_eeprom_writes_with_torque_on(bench: Bench) -> None:
    bench.tt.set_torque(True)
    with pytest.raises(ServoStatusError, match="access error 7.*turn torque off first") as err:
        bench.tt.write_item("Velocity Limit", 100)
    assert err.value.code == 7
    assert bench.servo.register("Velocity Limit") == 200
    bench.tt.set_torque(False)
    bench.tt.write_item("Velocity Limit", 100)
    assert bench.servo.register("Velocity Limit") == 100


def test_velocity_is_converted_and_checked_against_the_limit(bench: Bench) -> None:
    bench.tt.spin(6 * RPM, 3.0)
    assert bench.servo.register("Goal Velocity") == round(6 / 0.229)  # 26
    assert bench.servo.register("Profile Acceleration") == round(3.0 / 0.37450)  # 8
    with pytest.raises(TurntableLimitError, match="exceeds the servo's Velocity Limit of 45.80"):
        bench.tt.set_goal_velocity(50 * RPM)
    with pytest.raises(TurntableLimitError, match="below the servo's resolution"):
        bench.tt.set_goal_velocity(0.05 * RPM)
    with pytest.raises(TurntableLimitError, match="profile acceleration"):
        bench.tt.spin(6 * RPM, 1e6)
    assert bench.servo.register("Goal Velocity") == 26  # nothing was sent


def test_the_servo_itself_refuses_a_goal_above_its_limit(bench: Bench) -> None:
    bench.tt.spin(6 * RPM, 3.0)
    with pytest.raises(ServoStatusError, match="data limit error 6") as err:
        bench.tt.write_item("Goal Velocity", 201)
    assert err.value.code == 6


def test_position_mode_conversions(bench: Bench) -> None:
    bench.tt.goto(math.radians(90), 10 * RPM, 2.0)
    assert bench.servo.register("Goal Position") == 1024
    assert bench.servo.register("Profile Velocity") == round(10 / 0.229)
    with pytest.raises(TurntableLimitError, match=r"outside -1048575..1048575"):
        bench.tt.set_goal_position(300 * 2 * math.pi)
    with pytest.raises(TurntableError, match="needs velocity mode"):
        bench.tt.set_goal_velocity(1.0)


def test_goal_bytes_that_need_stuffing_reach_the_servo(bench: Bench) -> None:
    # -131073 counts is FF FF FD FF on the wire; dynamixel-sdk 4.1 does not stuff
    # instruction packets (txPacket drops addStuffing's result), the servo still
    # frames it by its length field
    bench.tt.set_mode(OperatingMode.EXTENDED_POSITION)
    bench.tt.set_torque(True)
    bench.tt.write_item("Goal Position", -131073)
    assert bench.servo.register("Goal Position") == -131073


def test_present_position_that_needs_stuffing_is_read_back(bench: Bench) -> None:
    bench.servo.set_register("Homing Offset", -131073)
    assert bench.tt.read_state().position_counts == -131073


# -- the watchdog ----------------------------------------------------------------------------
def test_watchdog_stops_a_silent_host(bench: Bench) -> None:
    tt, clock = bench.tt, bench.clock
    tt.spin(6 * RPM, 3.0)
    for _ in tt.monitor(2.0, 0.05):  # a host that keeps talking
        pass
    assert bench.truth_rate() == pytest.approx(26 * VELOCITY_RAD_S, rel=0.01)
    t_silent = clock.now_s()
    clock.advance_ns(2_000_000_000)  # the host stalls for 2 s
    state = tt.read_state()  # (the emulator applies the trip at its exact time, lazily)
    assert state.velocity_rad_s == 0.0 and not state.moving
    truth = bench.plant.state([t_silent + 0.45, t_silent + 0.6])
    assert truth.rate[0] > 0.5 and truth.rate[1] == 0.0
    assert tt.watchdog_tripped()
    with pytest.raises(ServoStatusError, match="data range error 4.*Bus Watchdog trip") as err:
        tt.set_goal_velocity(6 * RPM)
    assert err.value.code == 4
    tt.clear_watchdog()
    tt.set_goal_velocity(6 * RPM)
    clock.advance_ns(100_000_000)
    tt.read_state()
    assert bench.truth_rate() > 0
    assert bench.servo.register("Bus Watchdog") == 25


# -- stop from every state -------------------------------------------------------------------
def test_stop_when_idle(bench: Bench) -> None:
    report = bench.tt.stop()
    assert report.ok, report
    assert_at_rest_torque_off(bench)


def test_stop_while_spinning(bench: Bench) -> None:
    bench.tt.spin(20 * RPM, 5.0)
    for _ in bench.tt.monitor(3.0, 0.05):
        pass
    report = bench.tt.stop()
    assert report.ok, report
    assert report.actions[0] == "goal velocity 0"
    assert report.final_state is not None and report.final_state.velocity_rad_s == 0.0
    assert_at_rest_torque_off(bench)


def test_stop_mid_move_in_position_mode(bench: Bench) -> None:
    bench.tt.goto(4 * math.pi, 20 * RPM, 3.0)
    for _ in bench.tt.monitor(1.5, 0.05):
        pass
    assert bench.truth_rate() > 1.0
    report = bench.tt.stop()
    assert report.ok, report
    assert report.actions[0].startswith("hold at")
    angle = bench.plant.state(bench.clock.now_s()).angle[0]
    assert angle < 4 * math.pi - 1.0  # it stopped short of the goal, without reversing
    assert_at_rest_torque_off(bench)


def test_stop_with_torque_already_off_while_coasting(bench: Bench) -> None:
    bench.tt.spin(20 * RPM, 5.0)
    bench.clock.advance_ns(400_000_000)
    bench.tt.set_torque(False)  # the plate brakes on the gearbox
    report = bench.tt.stop()
    assert report.ok, report
    assert_at_rest_torque_off(bench)


def test_stop_in_pwm_mode(bench: Bench) -> None:
    bench.tt.set_mode(OperatingMode.PWM)
    bench.tt.set_torque(True)
    report = bench.tt.stop()
    assert report.ok, report
    assert report.actions[0] == "pwm mode: torque off first"
    assert_at_rest_torque_off(bench)


def test_stop_twice(bench: Bench) -> None:
    bench.tt.spin(6 * RPM, 3.0)
    assert bench.tt.stop().ok
    assert bench.tt.stop().ok
    assert_at_rest_torque_off(bench)


def test_stop_after_the_port_was_closed(bench: Bench) -> None:
    bench.tt.spin(6 * RPM, 3.0)
    bench.port.closePort()
    report = bench.tt.stop()  # does not raise
    assert not report.ok and "not open" in report.failures[0]
    # the servo's own watchdog is what stops it now
    bench.clock.advance_ns(1_000_000_000)
    bench.servo.update()
    assert bench.truth_rate() == 0.0


def test_stop_after_the_port_was_lost(bench: Bench) -> None:
    bench.tt.spin(6 * RPM, 3.0)
    bench.port.unplug()
    report = bench.tt.stop()  # does not raise
    assert not report.ok
    assert "unplugged or reset" in report.failures[0]
    assert bench.port.is_using is False  # the SDK's busy flag is not left stuck
    assert bench.tt.close().failures  # closing a dead port does not raise either
    bench.clock.advance_ns(1_000_000_000)
    bench.servo.update()
    assert bench.truth_rate() == 0.0


def test_stop_with_a_silent_servo(bench: Bench) -> None:
    bench.tt.spin(6 * RPM, 3.0)
    bench.servo.inject_reply_fault("drop", 100)
    report = bench.tt.stop()
    assert not report.ok
    assert any("no status packet" in f for f in report.failures)
    assert not bench.servo.torque  # the torque-off write got through, its reply did not


def test_close_stops_and_closes(bench: Bench) -> None:
    bench.tt.spin(6 * RPM, 3.0)
    with bench.tt:
        pass
    assert not bench.port.is_open
    assert_at_rest_torque_off(bench)


# -- hardware errors -------------------------------------------------------------------------
def test_overheating_is_reported_then_cleared_by_reboot(bench: Bench) -> None:
    tt = bench.tt
    tt.spin(6 * RPM, 3.0)
    for _ in tt.monitor(1.0, 0.05):
        pass
    bench.servo.inject_hardware_error("overheating")
    state = tt.read_state()
    assert state.hardware_errors == ("overheating",)
    assert state.temperature_c > 80
    assert not bench.servo.torque  # shut down
    with pytest.raises(ServoAlarm, match="overheating.*let the servo cool") as err:
        tt.spin(6 * RPM, 3.0)
    assert err.value.errors == ("overheating",)
    before = tt.wait_until_stopped().angle_rad  # (torque off: the gearbox brakes it)
    bench.servo.ambient_c = 30.0
    tt.reboot()
    after = tt.read_state()
    assert after.hardware_errors == ()
    assert after.angle_rad == pytest.approx(before, abs=2 * COUNT)  # continuous
    assert bench.servo.register("Bus Watchdog") == 25  # re-armed
    tt.spin(6 * RPM, 3.0)


def test_angle_stays_continuous_when_the_servo_resets_its_turn_count(bench: Bench) -> None:
    tt = bench.tt
    tt.spin(40 * RPM, 10.0)
    for _ in tt.monitor(4.0, 0.05):
        pass
    tt.stop()
    before = tt.read_state()
    assert before.position_counts > 4096  # more than a turn
    # someone else reboots the servo behind the driver's back
    PacketHandler(2.0).reboot(bench.port, 1)
    bench.clock.advance_ns(200_000_000)
    after = tt.read_state()
    assert 0 <= after.position_counts < 4096
    assert after.angle_rad == pytest.approx(before.angle_rad, abs=2 * COUNT)


# -- transient faults ------------------------------------------------------------------------
def test_dropped_replies_are_retried_and_counted(bench: Bench) -> None:
    bench.servo.inject_reply_fault("drop", 2)
    bench.tt.read_state()
    assert bench.tt.comm_retries == 2


def test_corrupt_replies_give_up_after_the_retries(bench: Bench) -> None:
    bench.servo.inject_reply_fault("corrupt", 4)
    with pytest.raises(CommCorruptError, match="Incorrect status packet"):
        bench.tt.read_state()
    assert bench.tt.comm_retries == 3
    bench.tt.read_state()  # and it recovers


def test_a_late_status_packet_is_not_taken_as_the_reply(bench: Bench) -> None:
    tt = bench.tt
    tt.spin(20 * RPM, 10.0)
    for _ in tt.monitor(1.0, 0.02):
        pass
    bench.servo.inject_reply_fault("late")
    state = tt.read_state()
    # 1: no reply in time; 2: the late reply to 1 arrives first and is refused; 3: fresh
    assert tt.comm_retries == 2
    assert tt.stale_replies == 1
    truth = bench.plant.state(state.t_s).angle[0]
    rate = bench.truth_rate()
    assert abs(state.angle_rad - truth) <= COUNT + rate * state.window_ns * 0.5e-9


# -- closed loop -----------------------------------------------------------------------------
def test_a_rotation_profile_moves_the_plate_as_the_plant_says() -> None:
    b = make_bench(ripple=0.005)
    tt, plant = b.tt, b.plant
    errors = []

    def check(state) -> None:
        truth = plant.state(state.t_s)
        # one count of quantisation, plus how far the plate turns in half the window
        # (the servo samples somewhere inside it)
        tolerance = COUNT + abs(truth.rate[0]) * state.window_ns * 0.5e-9
        errors.append(abs(state.angle_rad - truth.angle[0]) / tolerance)
        assert abs(state.velocity_rad_s - truth.rate[0]) <= 1.01 * VELOCITY_RAD_S + 0.01 * abs(
            truth.rate[0]
        )

    tt.spin(6 * RPM, 3.0)
    states = list(tt.monitor(10.0, 0.02))
    for state in states:
        check(state)
    cruise = [s for s in states if s.t_s > 1.0]
    assert all(abs(s.rpm - 26 * 0.229) < 0.25 for s in cruise)
    # 26 x 0.229 rpm reached at 8 x 214.577 rev/min^2: the trapezoid's area
    v, a = 26 * VELOCITY_RAD_S, 8 * 214.577 * 2 * math.pi / 3600
    duration = states[-1].t_s - states[0].t_s
    turned = states[-1].angle_rad - states[0].angle_rad
    assert turned == pytest.approx(v * duration - v * v / (2 * a), abs=0.01)
    report = tt.stop()
    assert report.ok
    tt.goto(math.pi, 10 * RPM, 3.0)
    while True:
        state = tt.read_state()
        check(state)
        if state.in_position and not state.moving:
            break
        b.clock.sleep(0.02)
    assert state.angle_rad == pytest.approx(math.pi, abs=COUNT)
    assert plant.state(b.clock.now_s()).angle[0] == pytest.approx(math.pi, abs=COUNT)
    assert len(errors) > 600 and max(errors) <= 1.0
    assert tt.stop().ok
    assert tt.comm_retries == 0
