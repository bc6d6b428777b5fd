"""The servo's persistent settings that change what commands mean.

Another program (Dynamixel Wizard, a previous project) may leave EEPROM settings
behind: Drive Mode's direction bit (Reverse mode: a positive goal turns the plate
clockwise), its time-based profile bit, a Secondary ID. The emulator honours them
as the e-manual says; the driver reads them at connect and refuses them, or sets
them with the technician's consent; a session is refused before anything moves.
"""

from __future__ import annotations

import math

import pytest
from dynamixel_sdk import PacketHandler

from bench.devices import open_bench
from bench.run import plan_session, run_session
from common.clock import VirtualClock
from common.config import load_config
from common.plate import PlatePlant
from drivers.mock.servo_port import simulated_turntable_port
from drivers.turntable import Turntable
from drivers.turntable.errors import PersistentSettingsError

RPM = 2 * math.pi / 60
DRIVE_MODE, SECONDARY_ID = 10, 12


def _left_by_another_program(port, address: int, value: int) -> None:
    """What Dynamixel Wizard would do: a WRITE over the wire (torque off)."""
    ph = PacketHandler(2.0)
    port.setBaudRate(1_000_000)
    result, error = ph.write1ByteTxRx(port, 1, address, value)
    assert result == 0 and error == 0


def _bench():
    clock, plant = VirtualClock(), PlatePlant()
    port = simulated_turntable_port(plant, clock, model="XM430-W350", baud=1_000_000)
    return clock, plant, port


def test_the_emulator_honours_reverse_mode():
    clock, plant, port = _bench()
    _left_by_another_program(port, DRIVE_MODE, 0x01)
    ph = PacketHandler(2.0)
    assert ph.write1ByteTxRx(port, 1, 11, 1)[0] == 0  # Operating Mode: velocity
    assert ph.write1ByteTxRx(port, 1, 64, 1)[0] == 0  # torque on
    assert ph.write4ByteTxRx(port, 1, 104, 44)[0] == 0  # Goal Velocity +44 (about 10 rpm)
    clock.advance_ns(2_000_000_000)
    # the plate turns clockwise (negative about z), as the servo reports it positive
    assert plant.state(clock.now_ns() * 1e-9).rate[0] < -0.9
    present, result, _ = ph.read4ByteTxRx(port, 1, 128)  # Present Velocity
    assert result == 0 and present == 44


def test_the_driver_refuses_a_reversed_servo_and_sets_it_with_consent():
    clock, plant, port = _bench()
    _left_by_another_program(port, DRIVE_MODE, 0x01)
    tt = Turntable(port, 1, "XM430-W350", clock=clock)
    with pytest.raises(PersistentSettingsError, match="Drive Mode = 1 .*Reverse mode"):
        tt.connect(1_000_000)
    assert not port.emulator.torque
    tt.connect(1_000_000, fix_settings=True)
    assert port.emulator.register("Drive Mode") == 0
    tt.spin(6 * RPM, 30.0)
    for _ in tt.monitor(2.0, 0.05):  # (talking to it: its Bus Watchdog stays fed)
        pass
    assert plant.state(clock.now_ns() * 1e-9).rate[0] == pytest.approx(6 * RPM, rel=0.05)
    assert tt.read_state().velocity_rad_s > 0
    assert tt.close().ok


@pytest.mark.parametrize(
    ("address", "value", "words"),
    [
        (DRIVE_MODE, 0x04, "time-based profile"),
        (SECONDARY_ID, 7, "Secondary ID = 7"),
    ],
)
def test_other_persistent_settings_are_refused(address, value, words):
    clock, plant, port = _bench()
    _left_by_another_program(port, address, value)
    tt = Turntable(port, 1, "XM430-W350", clock=clock)
    with pytest.raises(PersistentSettingsError, match=words):
        tt.connect(1_000_000)
    tt.connect(1_000_000, fix_settings=True)
    assert port.emulator.register("Drive Mode") == 0
    assert port.emulator.register("Secondary ID") == 255
    tt.close()


def _session(tmp_path, fix: bool):
    cfg = load_config()
    plan = plan_session(
        cfg,
        profile="constant:rate_rpm=6",
        duration_s=5.0,
        out=tmp_path / f"s{int(fix)}.mcap",
        seed=None,
        sim=True,
        realtime=False,
        force=False,
    )
    plan.fix_servo_settings = fix
    dev = open_bench(cfg, sim=True)
    _left_by_another_program(dev.turntable.port, DRIVE_MODE, 0x01)
    result, _ = run_session(plan, devices=dev, estimate=False)
    return result, dev


def test_a_session_on_a_reversed_servo_is_refused_before_anything_moves(tmp_path):
    result, dev = _session(tmp_path, fix=False)
    assert (
        result.refused
        and "Drive Mode" in result.refused
        and "--fix-servo-settings" in (result.refused)
    )
    assert dev.world.plate.state(dev.clock.now_ns() * 1e-9).angle[0] == 0.0
    assert not dev.turntable.port.emulator.torque


def test_with_consent_the_session_sets_it_and_turns_the_right_way(tmp_path):
    result, dev = _session(tmp_path, fix=True)
    assert result.ok, result.stop_reason
    # +6 rpm for most of 5 s: the plate (the world's truth) turned counter-clockwise
    assert dev.world.plate.state(dev.clock.now_ns() * 1e-9).angle[0] > 1.0
    assert result.final_angle_deg > 57.0
    assert not dev.turntable.port.emulator.torque
