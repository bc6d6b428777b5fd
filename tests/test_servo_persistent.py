"""The servo's persistent settings that change what commands mean.

Another program (Dynamixel Wizard, a previous project) may leave EEPROM settings
behind: Drive Mode's direction bit (Reverse mode: a positive goal turns the plate
clockwise), its time-based profile bit, a Secondary ID, a Velocity Limit below what
the profile asks, a Return Delay Time that makes the session's reads too slow. The
emulator honours them as the e-manual says; the driver reads them at connect and
refuses them, or sets them with the technician's consent; a session is refused before
anything moves.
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
DRIVE_MODE, SECONDARY_ID, RETURN_DELAY = 10, 12, 9
VELOCITY_LIMIT = 44


def _left_by_another_program(port, address: int, value: int, size: int = 1) -> None:
    """What Dynamixel Wizard would do: a WRITE over the wire (torque off)."""
    ph = PacketHandler(2.0)
    port.setBaudRate(1_000_000)
    write = ph.write1ByteTxRx if size == 1 else ph.write4ByteTxRx
    result, error = write(port, 1, address, value)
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


def _session(tmp_path, fix: bool, left=(DRIVE_MODE, 0x01, 1), profile="constant:rate_rpm=6"):
    cfg = load_config()
    plan = plan_session(
        cfg,
        profile=profile,
        duration_s=5.0,
        out=tmp_path / f"s{int(fix)}-{len(list(tmp_path.iterdir()))}.mcap",
        seed=None,
        sim=True,
        realtime=False,
        force=False,
    )
    plan.fix_servo_settings = fix
    dev = open_bench(cfg, sim=True)
    _left_by_another_program(dev.turntable.port, *left)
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


# -- Return Delay Time and Velocity Limit ------------------------------------------------
def _read_window_ns(tt: Turntable) -> int:
    st = tt.read_state()
    return st.t_after_ns - st.t_before_ns


def test_the_emulator_delays_each_reply_by_its_return_delay_time():
    clock, plant, port = _bench()
    tt = Turntable(port, 1, "XM430-W350", clock=clock)
    _left_by_another_program(port, RETURN_DELAY, 0)
    tt.connect(1_000_000)
    fast = _read_window_ns(tt)
    tt.close()
    _left_by_another_program(port, RETURN_DELAY, 200)
    tt.connect(1_000_000)
    slow = _read_window_ns(tt)
    tt.close()
    # 2 us a unit (e-manual, address 9): 200 units is 400 us more per reply
    assert slow - fast == pytest.approx(400_000, abs=2_000)


def test_a_return_delay_time_too_long_for_the_reads_is_refused_and_set_with_consent():
    from drivers.turntable.driver import state_read_wire_s

    clock, plant, port = _bench()
    tt = Turntable(port, 1, "XM430-W350", clock=clock)
    assert port.emulator.register("Return Delay Time") == 250  # the factory 500 us
    # at 115200 baud a state read is 4.51 ms on the wire; with 500 us more it no longer
    # fits a 5 ms budget (half of a 100 Hz session's tick)
    wire = state_read_wire_s(115200)
    assert 4.5e-3 < wire < 5e-3 < wire + 500e-6
    _left_by_another_program(port, 8, 2)  # Baud Rate: 2 = 115200
    port.setBaudRate(115200)
    with pytest.raises(PersistentSettingsError) as e:
        tt.connect(115200, read_budget_s=5e-3)
    for words in (
        "Return Delay Time = 250 (wanted 243)",
        "500 us per reply",
        "5.01 ms",
        "5.00 ms the session's reads allow",
        "--fix-servo-settings",
    ):
        assert words in str(e.value)
    assert not port.emulator.torque
    tt.connect(115200, read_budget_s=5e-3, fix_settings=True)
    assert port.emulator.register("Return Delay Time") == 243
    assert _read_window_ns(tt) <= 5_000_000
    tt.close()
    # a budget the wire alone cannot meet is the baud's doing, not the delay's: no refusal
    tt.connect(115200, read_budget_s=4e-3)
    tt.close()


def test_a_session_asking_more_than_the_velocity_limit_is_refused_before_anything_moves(
    tmp_path,
):
    lowered = (VELOCITY_LIMIT, 20, 4)  # 20 x 0.229 = 4.58 rpm, below the profile's 6
    result, dev = _session(tmp_path, fix=False, left=lowered)
    assert result.refused, result.stop_reason
    for words in (
        "Velocity Limit = 20 (wanted 27)",
        "4.58 rpm is below the 6.00 rpm",
        "--fix-servo-settings",
    ):
        assert words in result.refused
    assert dev.world.plate.state(dev.clock.now_ns() * 1e-9).angle[0] == 0.0
    assert not dev.turntable.port.emulator.torque
    # a profile within the servo's limit runs on it as it is
    result, dev = _session(tmp_path, fix=False, left=lowered, profile="constant:rate_rpm=4")
    assert result.ok, result.stop_reason
    assert dev.turntable.port.emulator.register("Velocity Limit") == 20
    # with consent the limit is raised to what the profile asks, and the session runs
    result, dev = _session(tmp_path, fix=True, left=lowered)
    assert result.ok, result.stop_reason
    assert dev.turntable.port.emulator.register("Velocity Limit") == 27
    assert result.final_angle_deg > 57.0 and not dev.turntable.port.emulator.torque


def test_consent_never_sets_a_velocity_limit_above_the_bench_s_max_rate():
    clock, plant, port = _bench()
    _left_by_another_program(port, VELOCITY_LIMIT, 20, 4)  # 4.58 rpm
    tt = Turntable(port, 1, "XM430-W350", clock=clock)
    with pytest.raises(PersistentSettingsError) as e:
        tt.connect(1_000_000, max_rate_rad_s=21 * RPM, rate_cap_rad_s=20 * RPM, fix_settings=True)
    said = str(e.value)
    assert "Velocity Limit = 20 (wanted 92, 21.07 rpm): not set" in said
    assert "above the bench's limit of 20.00 rpm (max_rate_rpm)" in said
    assert port.emulator.register("Velocity Limit") == 20 and not port.emulator.torque
    # up to the limit itself (rounded up to the 0.229 rpm unit: 88 x 0.229 = 20.15 rpm)
    tt.connect(1_000_000, max_rate_rad_s=20 * RPM, rate_cap_rad_s=20 * RPM, fix_settings=True)
    assert port.emulator.register("Velocity Limit") == 88
    assert tt.close().ok


def test_the_check_and_the_run_refuse_the_simulated_servo_s_return_delay_alike(tmp_path):
    from click.testing import CliRunner

    from bench.cli import main
    from common.config import DEFAULT_BENCH_TOML

    f = tmp_path / "bench.toml"
    f.write_text(DEFAULT_BENCH_TOML.replace("baud = 1000000", "baud = 115200", 1))
    out = tmp_path / "s.mcap"
    for args in (
        ["config", "check", str(f)],
        ["run", str(f), "--duration", "2", "--out", str(out)],
    ):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 2, r.output
        assert "factory Return Delay Time = 250 (wanted 243)" in r.output
        assert "--fix-servo-settings" in r.output and not out.exists()
    r = CliRunner().invoke(
        main,
        ["run", str(f), "--duration", "2", "--out", str(out), "--fix-servo-settings", "-q"],
    )
    assert r.exit_code == 0, r.output
    assert "stop: " in r.output and "torque off" in r.output
