"""Two servos on one bus: the group's SYNC READ / SYNC WRITE, byte for byte and emulated.

The first half lists the bytes (expected_protocol style): the instruction packets
are built by ``drivers.mock.servo_protocol`` from the e-manual's Sync Read / Sync
Write layout (checked here against the e-manual's own examples), the status packets
are what two servos answer. The second half runs the group through the real
dynamixel-sdk against two emulated servos on one ServoBus (virtual time), with the
emulator's fault injection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from common.clock import VirtualClock
from common.plate import PlatePlant
from drivers.mock import servo_protocol as sp
from drivers.mock.fake_serial import expected_protocol
from drivers.mock.servo_emulator import ServoBus, ServoEmulator
from drivers.mock.servo_port import EmulatedPortHandler
from drivers.turntable import (
    CommTimeoutError,
    OperatingMode,
    ServoStatusError,
    Turntable,
    TurntableError,
    control_table,
)
from drivers.turntable.control_table import ACCELERATION_RAD_S2, POSITION_RAD, VELOCITY_RAD_S
from drivers.turntable.driver import stop_servos
from drivers.turntable.group import TurntableGroup

H = sp.fromhex
MODEL = "XM430-W210"


# -- the e-manual's examples: the layout our helper writes -------------------------------
def test_the_helper_writes_the_e_manuals_sync_read_and_sync_write() -> None:
    # Sync Read of Present Position (132, 4 bytes) from ids 1 and 2
    assert sp.instruction_packet(0xFE, sp.SYNC_READ, [0x84, 0, 4, 0, 1, 2]) == H(
        "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA"
    )
    # Sync Write of Goal Position (116, 4 bytes): id 1 -> 150, id 2 -> 170
    params = [0x74, 0, 4, 0, 1, 0x96, 0, 0, 0, 2, 0xAA, 0, 0, 0]
    assert sp.instruction_packet(0xFE, sp.SYNC_WRITE, params) == H(
        "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87"
    )


# -- bytes -------------------------------------------------------------------------------------
def state_block(tick: int, position: int = 0, velocity: int = 0, volts: int = 120) -> bytes:
    """Addresses 120..146 of a servo: Realtime Tick, velocity, position, 12.0 V, 28 degC."""
    table = control_table(MODEL)
    values = {
        "Realtime Tick": tick,
        "Present Velocity": velocity,
        "Present Position": position,
        "Position Trajectory": position,
        "Present Input Voltage": volts,
        "Present Temperature": 28,
    }
    block = bytearray(27)
    for item in table.items_in(120, 147):
        if item.name in values:
            block[item.address - 120 : item.end - 120] = item.encode(values[item.name])
    return bytes(block)


def status(servo_id: int, data: bytes, error: int = 0) -> bytes:
    return sp.status_packet(servo_id, error, data)


def sync_read(address: int, length: int, ids: list[int]) -> bytes:
    return sp.instruction_packet(
        0xFE, sp.SYNC_READ, [address & 0xFF, address >> 8, length, 0, *ids]
    )


def read(servo_id: int, address: int, length: int) -> bytes:
    return sp.instruction_packet(servo_id, sp.READ, [address & 0xFF, address >> 8, length, 0])


SYNC_STATE = sync_read(120, 27, [1, 2])


def two_on(port) -> tuple[Turntable, Turntable, TurntableGroup]:
    port.setBaudRate(57600)
    one = Turntable(port, 1, MODEL, clock=port.clock)
    two = Turntable(port, 2, MODEL, clock=port.clock)
    return one, two, TurntableGroup([one, two])


def test_both_states_come_from_one_sync_read() -> None:
    answer = status(1, state_block(5, 166)) + status(2, state_block(7, 2079, velocity=-3))
    with expected_protocol([(SYNC_STATE, answer)]) as port:
        one, two, group = two_on(port)
        s1, s2 = group.read_states()
    assert (s1.position_counts, s2.position_counts) == (166, 2079)
    assert s1.angle_rad == pytest.approx(166 * POSITION_RAD)
    assert s2.angle_rad == pytest.approx(2079 * POSITION_RAD)
    assert s2.velocity_rad_s == pytest.approx(-3 * VELOCITY_RAD_S)
    assert (s1.realtime_tick_ms, s2.realtime_tick_ms) == (5, 7)
    assert s1.input_voltage_v == pytest.approx(12.0) and s2.temperature_c == 28.0
    assert s1.t_before_ns == s2.t_before_ns  # one instruction for both
    assert group.transactions == 1 and group.fallbacks == 0
    assert one.comm_retries == two.comm_retries == 0


def test_the_id_list_is_in_the_groups_order() -> None:
    answer = status(2, state_block(7, 20)) + status(1, state_block(5, 10))
    with expected_protocol([(sync_read(120, 27, [2, 1]), answer)]) as port:
        one, two, _ = two_on(port)
        s2, s1 = TurntableGroup([two, one]).read_states()
    assert (s1.position_counts, s2.position_counts) == (10, 20)


def test_a_missing_reply_costs_that_servo_one_read_of_its_own() -> None:
    script = [
        (SYNC_STATE, status(1, state_block(5, 100))),  # id 2 is silent
        (read(2, 120, 27), status(2, state_block(40, 200))),
    ]
    with expected_protocol(script) as port:
        one, two, group = two_on(port)
        s1, s2 = group.read_states()
        t = port.clock.now_ns()
    assert (s1.position_counts, s2.position_counts) == (100, 200)
    assert (one.comm_retries, two.comm_retries, group.fallbacks) == (0, 1, 1)
    assert t > 34_000_000  # the SDK's packet timeout ran out (virtual time) first
    assert s2.t_before_ns > s1.t_after_ns  # its state is from its own READ


def test_a_damaged_reply_does_not_cost_the_other_servo_its_reading() -> None:
    spoiled = status(1, state_block(5, 100))
    spoiled = spoiled[:-1] + bytes([spoiled[-1] ^ 0x01])
    script = [
        (SYNC_STATE, spoiled + status(2, state_block(6, 200))),
        (read(1, 120, 27), status(1, state_block(30, 101))),
    ]
    with expected_protocol(script) as port:
        one, two, group = two_on(port)
        s1, s2 = group.read_states()
    assert (s1.position_counts, s2.position_counts) == (101, 200)
    assert (one.comm_retries, two.comm_retries) == (1, 0)


def now_tick(offset_ms: int):
    """A servo whose Realtime Tick runs ``offset_ms`` ahead of the host's clock."""
    return lambda now_ns: now_ns // 1_000_000 + offset_ms


def test_a_stale_reply_of_one_servo_is_refused_and_read_again() -> None:
    first = status(1, state_block(5, 100)) + status(2, state_block(5, 200))
    # 50 ms later servo 2's answer is the one it gave before: sampled before this request
    second = status(1, state_block(55, 101)) + status(2, state_block(5, 200))
    tick = now_tick(5)
    script = [
        (SYNC_STATE, first),
        (SYNC_STATE, second),
        (read(2, 120, 27), lambda now: status(2, state_block(tick(now), 201))),
    ]
    with expected_protocol(script) as port:
        one, two, group = two_on(port)
        group.read_states()
        port.clock.advance_ns(50_000_000)
        s1, s2 = group.read_states()
    assert (s1.position_counts, s2.position_counts) == (101, 201)
    assert (two.stale_replies, two.comm_retries) == (1, 1)
    assert (one.stale_replies, one.comm_retries) == (0, 0)


def test_a_late_reply_ahead_of_the_fresh_one_is_passed_over() -> None:
    first = status(1, state_block(5, 100)) + status(2, state_block(5, 200))
    # a status packet that missed its timeout lands ahead of this request's replies
    second = (
        status(2, state_block(5, 200))
        + status(1, state_block(55, 101))
        + status(2, state_block(55, 202))
    )
    with expected_protocol([(SYNC_STATE, first), (SYNC_STATE, second)]) as port:
        one, two, group = two_on(port)
        group.read_states()
        port.clock.advance_ns(50_000_000)
        s1, s2 = group.read_states()
    assert (s1.position_counts, s2.position_counts) == (101, 202)
    assert two.stale_replies == 1 and two.comm_retries == 0 and group.fallbacks == 0


def test_a_position_no_plate_can_reach_is_not_taken() -> None:
    first = status(1, state_block(5, 100)) + status(2, state_block(5, 200))
    # 10 ms later servo 1 says it is 100 turns away; its own READ says where it is
    second = status(1, state_block(15, 100 + 409_600)) + status(2, state_block(15, 201))
    tick = now_tick(5)
    script = [
        (SYNC_STATE, first),
        (SYNC_STATE, second),
        (read(1, 120, 27), lambda now: status(1, state_block(tick(now), 102))),
    ]
    with expected_protocol(script) as port:
        one, _, group = two_on(port)
        group.read_states()
        port.clock.advance_ns(10_000_000)
        s1, s2 = group.read_states()
    assert (s1.position_counts, s2.position_counts) == (102, 201)
    assert one.comm_retries == 1


def test_a_servo_that_never_answers_raises_after_its_retries() -> None:
    lone = status(1, state_block(5, 100))
    script = [(SYNC_STATE, lone)] + [(read(2, 120, 27), None)] * 3
    with expected_protocol(script) as port:
        _, two, group = two_on(port)
        with pytest.raises(CommTimeoutError, match=r"id 2 .*There is no status packet"):
            group.read_states()
    assert two.comm_retries == 3  # one in the group, two more on its own: retries=3


def test_the_alert_bit_reads_hardware_error_status_into_the_state() -> None:
    answer = status(1, state_block(5, 100)) + status(2, state_block(5, 200), sp.ERR_ALERT)
    script = [(SYNC_STATE, answer), (read(2, 70, 1), status(2, b"\x20", sp.ERR_ALERT))]
    with expected_protocol(script) as port:
        _, _, group = two_on(port)
        s1, s2 = group.read_states()
    assert s1.hardware_errors == ()
    assert s2.hardware_errors == ("overload",) and s2.hardware_error_bits == 0x20


def test_a_servo_side_crc_error_in_a_group_read_is_retried_on_its_own() -> None:
    answer = status(1, b"", sp.ERR_CRC) + status(2, state_block(5, 200))
    script = [(SYNC_STATE, answer), (read(1, 120, 27), status(1, state_block(9, 100)))]
    with expected_protocol(script) as port:
        one, two, group = two_on(port)
        s1, s2 = group.read_states()
    assert (s1.position_counts, s2.position_counts) == (100, 200)
    assert (one.comm_retries, two.comm_retries) == (1, 0)


def goal_bytes(velocity: int, accel: int, profile_velocity: int, position: int) -> bytes:
    return b"".join(
        v.to_bytes(4, "little", signed=True) for v in (velocity, accel, profile_velocity, position)
    )


def test_goals_of_both_servos_in_one_sync_write_then_confirmed() -> None:
    spin = goal_bytes(26, 8, 0, 1234)  # velocity mode: 26 x 0.229 rpm
    tilt = goal_bytes(0, 6, 22, 1024)  # position mode: to 1024 counts (90 deg)
    sync_write = sp.instruction_packet(
        0xFE, sp.SYNC_WRITE, bytes([104, 0, 16, 0, 1]) + spin + bytes([2]) + tilt
    )
    script = [
        (sync_write, None),  # a SYNC WRITE has no status packet
        (sync_read(104, 16, [1, 2]), status(1, spin) + status(2, tilt)),
    ]
    with expected_protocol(script) as port:
        one, two, group = two_on(port)
        group.set_goals([(one, (26, 8, 0, 1234)), (two, (0, 6, 22, 1024))])
    assert group.transactions == 2


def test_a_goal_a_servo_did_not_take_is_raised() -> None:
    spin = goal_bytes(26, 8, 0, 0)
    tilt = goal_bytes(0, 6, 22, 1024)
    script = [
        (
            sp.instruction_packet(
                0xFE, sp.SYNC_WRITE, bytes([104, 0, 16, 0, 1]) + spin + bytes([2]) + tilt
            ),
            None,
        ),
        # servo 2 still holds its old goals: its Bus Watchdog had tripped
        (sync_read(104, 16, [1, 2]), status(1, spin) + status(2, goal_bytes(0, 0, 0, 0))),
        (read(2, 98, 1), status(2, b"\xff")),
    ]
    with expected_protocol(script) as port:
        one, two, group = two_on(port)
        with pytest.raises(ServoStatusError, match="id 2 .*data range error 4") as err:
            group.set_goals([(one, (26, 8, 0, 0)), (two, (0, 6, 22, 1024))])
    assert err.value.code == 4


def test_a_group_refuses_servos_of_different_ports_and_repeated_ids() -> None:
    a, b = (
        EmulatedPortHandler(ServoBus([emulated(1)])),
        EmulatedPortHandler(ServoBus([emulated(2)])),
    )
    with pytest.raises(ValueError, match="one PortHandler"):
        TurntableGroup([Turntable(a, 1), Turntable(b, 2)])
    with pytest.raises(ValueError, match="repeat"):
        TurntableGroup([Turntable(a, 1), Turntable(a, 1)])


# -- two emulated servos -------------------------------------------------------------------
def emulated(servo_id: int, clock: VirtualClock | None = None, angle: float = 0.0) -> ServoEmulator:
    clock = clock if clock is not None else VirtualClock()
    plant = PlatePlant(angle0=angle, ripple_fraction=0.0)
    servo = ServoEmulator(plant, clock, "XM430-W350", servo_id, 1_000_000)
    plant.watchers.append(servo.update)  # its watchdog acts while nobody talks to it
    return servo


@dataclass
class TwoServos:
    clock: VirtualClock
    bus: ServoBus
    port: EmulatedPortHandler
    spin: Turntable
    tilt: Turntable
    group: TurntableGroup

    def servo(self, servo_id: int) -> ServoEmulator:
        return next(s for s in self.bus.servos + self.bus.disconnected if s.servo_id == servo_id)

    def rate(self, servo_id: int) -> float:
        return float(self.servo(servo_id).plant.state(self.clock.now_s()).rate[0])


@pytest.fixture
def two() -> TwoServos:
    clock = VirtualClock()
    bus = ServoBus([emulated(1, clock), emulated(2, clock, angle=0.25)])
    port = EmulatedPortHandler(bus, "sim", clock)
    spin = Turntable(port, 1, "XM430-W350", clock=clock)
    tilt = Turntable(port, 2, "XM430-W350", clock=clock)
    spin.connect(1_000_000)
    tilt.connect(1_000_000)
    return TwoServos(clock, bus, port, spin, tilt, TurntableGroup([spin, tilt]))


def moving(two: TwoServos) -> None:
    """Spin at 10 rpm (velocity mode), tilt towards 2.5 rad (extended position mode),
    reading both every 20 ms for a second (which keeps both watchdogs fed)."""
    two.spin.spin(10 * 2 * math.pi / 60, 5.0)
    two.tilt.goto(2.5, 0.5, 2.0)
    for _ in range(50):
        two.clock.sleep(0.02)
        two.group.read_states()


def test_emulated_servos_answer_one_sync_read_as_their_own_reads(two: TwoServos) -> None:
    moving(two)
    s1, s2 = two.group.read_states()
    # as the plates are (each servo sampled at the instruction: inside its window)
    for s, sid in ((s1, 1), (s2, 2)):
        truth = two.servo(sid).plant.state(s.t_before_ns * 1e-9 + 0.2e-3).angle[0]
        assert s.angle_rad == pytest.approx(truth, abs=POSITION_RAD)
    own1, own2 = two.spin.read_state(), two.tilt.read_state()  # and as their own READs
    assert abs(own1.angle_rad - s1.angle_rad) <= 1.05 * (own1.t_ns - s1.t_ns) * 1e-9 + 0.002
    assert abs(own2.angle_rad - s2.angle_rad) <= 0.51 * (own2.t_ns - s2.t_ns) * 1e-9 + 0.002
    assert s1.velocity_rad_s == pytest.approx(10 * 2 * math.pi / 60, abs=0.03)
    assert 0.25 < s2.angle_rad < 1.0 and s2.moving  # on its way
    assert s1.window_ns < s2.window_ns or s1.window_ns == s2.window_ns
    # one instruction packet reached each servo for the group read
    before = [s.packets_received for s in two.bus.servos]
    two.group.read_states()
    assert [s.packets_received - b for s, b in zip(two.bus.servos, before, strict=True)] == [1, 1]


@pytest.mark.parametrize("fault", ["drop", "corrupt", "late"])
@pytest.mark.parametrize("victim", [1, 2])
def test_a_spoiled_reply_of_one_servo_still_gives_both_true_states(
    two: TwoServos, fault: str, victim: int
) -> None:
    moving(two)
    two.group.read_states()
    two.clock.advance_ns(10_000_000)
    two.servo(victim).inject_reply_fault(fault)
    s1, s2 = two.group.read_states()
    t1, t2 = s1.t_ns * 1e-9, s2.t_ns * 1e-9
    truth1 = two.servo(1).plant.state(t1).angle[0]
    truth2 = two.servo(2).plant.state(t2).angle[0]
    assert s1.angle_rad == pytest.approx(truth1, abs=3 * POSITION_RAD + 0.003)
    assert s2.angle_rad == pytest.approx(truth2, abs=3 * POSITION_RAD + 0.001)
    victim_tt, other = (two.spin, two.tilt) if victim == 1 else (two.tilt, two.spin)
    assert victim_tt.comm_retries >= 1 and other.comm_retries == 0
    assert two.group.fallbacks == 1


def test_goals_written_together_start_together_with_their_profiles(two: TwoServos) -> None:
    two.spin.set_mode(OperatingMode.VELOCITY)
    two.spin.set_torque(True)
    two.tilt.set_mode(OperatingMode.EXTENDED_POSITION)
    two.tilt.set_torque(True)
    spin_raw = two.spin.goal_raw(velocity_rad_s=1.0, acceleration_rad_s2=2.0)
    tilt_raw = two.tilt.goal_raw(angle_rad=1.25, rate_rad_s=0.5, acceleration_rad_s2=1.0)
    assert spin_raw is not None and tilt_raw is not None
    two.clock.sleep(0.1)  # (torque-on's hold of the tilt settles: both at rest)
    two.group.read_states()
    t0 = two.clock.now_s()
    two.group.set_goals([(two.spin, spin_raw), (two.tilt, tilt_raw)])
    # both ramp from rest at the acceleration written in the same packet (not the
    # profile from before): rate / accel is the time since each started, the same
    two.clock.advance_ns(250_000_000)
    a1 = round(2.0 / ACCELERATION_RAD_S2) * ACCELERATION_RAD_S2
    a2 = round(1.0 / ACCELERATION_RAD_S2) * ACCELERATION_RAD_S2
    since1, since2 = two.rate(1) / a1, two.rate(2) / a2
    assert since1 == pytest.approx(since2, abs=1e-9)
    assert 0.24 < since1 <= two.clock.now_s() - t0
    for _ in range(250):  # 5 s, read every 20 ms
        two.clock.sleep(0.02)
        s1, s2 = two.group.read_states()
    assert s1.velocity_rad_s == pytest.approx(round(1.0 / VELOCITY_RAD_S) * VELOCITY_RAD_S)
    assert s2.angle_rad == pytest.approx(1.25, abs=POSITION_RAD)
    for s in two.bus.servos:
        assert s.register("Bus Watchdog") == 25  # armed on both


def test_goals_refused_after_a_watchdog_trip_raise(two: TwoServos) -> None:
    moving(two)
    two.clock.advance_ns(600_000_000)  # the host silent longer than the 0.5 s watchdog
    two.bus.update()
    assert two.servo(2).register("Bus Watchdog") == -1
    raw1 = two.spin.goal_raw(velocity_rad_s=0.5, acceleration_rad_s2=2.0)
    raw2 = two.tilt.goal_raw(angle_rad=0.5, rate_rad_s=0.5, acceleration_rad_s2=1.0)
    with pytest.raises(ServoStatusError, match="data range error 4"):
        two.group.set_goals([(two.spin, raw1), (two.tilt, raw2)])


def test_goal_values_are_checked_before_anything_is_sent(two: TwoServos) -> None:
    two.spin.set_mode(OperatingMode.VELOCITY)
    with pytest.raises(TurntableError, match="Velocity Limit"):
        two.spin.goal_raw(velocity_rad_s=100.0, acceleration_rad_s2=2.0)
    with pytest.raises(TurntableError, match="position mode"):
        two.spin.goal_raw(angle_rad=1.0, rate_rad_s=0.5, acceleration_rad_s2=2.0)


def test_stop_brings_both_to_rest_and_torque_off(two: TwoServos) -> None:
    moving(two)
    reports = two.group.stop()
    assert [r.ok for r in reports] == [True, True], [r.summary() for r in reports]
    two.clock.advance_ns(100_000_000)
    for sid in (1, 2):
        assert not two.servo(sid).torque
        assert two.rate(sid) == 0.0


def test_a_lost_servo_does_not_keep_the_other_from_stopping(two: TwoServos) -> None:
    moving(two)
    two.bus.disconnect(2)  # the tilt servo's cable is cut
    spin_report, tilt_report = stop_servos([two.spin, two.tilt])
    assert spin_report.ok
    assert not tilt_report.ok and "no status packet" in tilt_report.summary()
    assert not two.servo(1).torque and two.rate(1) == 0.0
    # nobody reaches the tilt servo: its own Bus Watchdog stopped it, short of its goal
    two.clock.advance_ns(1_000_000_000)
    assert two.rate(2) == 0.0
    assert two.servo(2).plant.state(two.clock.now_s()).angle[0] < 2.0
    assert two.servo(2).register("Bus Watchdog") == -1


def test_a_servo_stopped_by_its_watchdog_mid_move_is_found_at_rest(two: TwoServos) -> None:
    moving(two)  # the tilt on its way to 2.5 rad
    two.clock.advance_ns(600_000_000)  # the host silent: both watchdogs trip
    reports = two.group.stop(timeout_s=1.0)
    assert [r.ok for r in reports] == [True, True], [r.summary() for r in reports]
    assert two.servo(2).plant.state(two.clock.now_s()).angle[0] < 2.0
