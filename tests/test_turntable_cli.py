"""The technician's commands, run with CliRunner on --port sim (an emulated servo)."""

from __future__ import annotations

import os
import signal

import click
import numpy as np
import pytest
from click.testing import CliRunner, Result

from bench import turntable_cli
from drivers.mock.servo_port import EmulatedPortHandler
from drivers.turntable.control_table import VELOCITY_RAD_S


@pytest.fixture
def ports(monkeypatch: pytest.MonkeyPatch) -> list[EmulatedPortHandler]:
    """The emulated ports the commands create, to look at the plate afterwards."""
    made: list[EmulatedPortHandler] = []
    real = turntable_cli.make_port

    def recording(port, model, servo_id, baud):
        handler, clock = real(port, model, servo_id, baud)
        if isinstance(handler, EmulatedPortHandler):
            made.append(handler)
        return handler, clock

    monkeypatch.setattr(turntable_cli, "make_port", recording)
    return made


def run(*args: str) -> Result:
    command = turntable_cli.devices if args[0] == "devices" else turntable_cli.turntable
    return CliRunner().invoke(command, list(args[1:] if args[0] == "devices" else args))


def assert_one_line_error(result: Result) -> str:
    assert result.exit_code != 0
    assert "Traceback" not in result.output
    assert isinstance(result.exception, SystemExit)
    lines = [line for line in result.output.splitlines() if line.startswith("Error: ")]
    assert len(lines) == 1
    return lines[0]


def assert_plate_stopped(port: EmulatedPortHandler) -> None:
    servo = port.emulator
    assert not servo.torque
    t = servo.clock.now_s() + 0.5  # (the gearbox brakes a coasting plate within this)
    assert servo.plant.state(t).rate[0] == 0.0
    assert not port.is_open


@pytest.fixture
def fast(tmp_path) -> str:
    """A bench file whose turntable limits let the servo go as fast as it can."""
    from common.config import DEFAULT_BENCH_TOML

    text = DEFAULT_BENCH_TOML.replace("max_rate_rpm = 20.0", "max_rate_rpm = 60", 1)
    text = text.replace("max_accel_rpm_s = 30.0", "max_accel_rpm_s = 600", 1)
    config = tmp_path / "fast.toml"
    config.write_text(text)
    return str(config)


def test_status(ports) -> None:
    result = run("status", "--port", "sim")
    assert result.exit_code == 0, result.output
    # no bench file: the built-in bench's servo (1,000,000 baud, as its template says)
    assert "XM430-W350 (model 1020), firmware v46, id 1 on sim at 1000000 baud" in result.output
    assert "supply    12.0 V, temperature 28 degC" in result.output
    assert "errors    none" in result.output
    assert_plate_stopped(ports[0])


def test_status_of_an_xl430_at_another_id_and_baud(ports) -> None:
    result = run(
        "status", "--port", "sim", "--model", "XL430-W250", "--id", "3", "--baud", "1000000"
    )
    assert result.exit_code == 0, result.output
    assert "XL430-W250 (model 1060)" in result.output and "load 0.0 %" in result.output


def test_spin_always_stops_after(ports, fast) -> None:
    result = run("spin", "-c", fast, "--rpm", "30", "--seconds", "0.6", "--accel", "120")
    assert result.exit_code == 0, result.output
    assert "spinning at 30 rpm" in result.output
    assert "plate stopped, torque off" in result.output
    (port,) = ports
    now = port.emulator.clock.now_s()
    rates = port.emulator.plant.state(np.linspace(now - 3.0, now, 3000)).rate
    assert rates.max() == pytest.approx(round(30 / 0.229) * VELOCITY_RAD_S, rel=0.01)
    assert_plate_stopped(port)


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm", "sighup"])
def test_interrupted_spin_stops_the_plate(
    ports, fast, monkeypatch: pytest.MonkeyPatch, how
) -> None:
    from drivers.mock.servo_port import EmulatedSerial

    writes = {"n": 0}
    real_write = EmulatedSerial.write

    def interrupting_write(self, data):
        writes["n"] += 1
        if writes["n"] == 24:  # mid-spin (the 10th read), in the middle of a transaction
            if how == "ctrl-c":
                raise KeyboardInterrupt
            os.kill(os.getpid(), signal.SIGTERM if how == "sigterm" else signal.SIGHUP)
        return real_write(self, data)

    monkeypatch.setattr(EmulatedSerial, "write", interrupting_write)
    result = run("spin", "-c", fast, "--rpm", "30", "--seconds", "5")
    assert result.exit_code != 0
    assert "Traceback" not in result.output
    (port,) = ports
    now = port.emulator.clock.now_s()
    was_moving = port.emulator.plant.state(np.linspace(now - 2, now, 2000)).rate.max()
    assert was_moving > 1.0
    assert port.emulator.register("Goal Velocity") == 0
    assert_plate_stopped(port)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers put back
    assert signal.getsignal(signal.SIGHUP) is signal.SIG_DFL


def test_goto(ports, fast) -> None:
    result = run("goto", "45", "-c", fast, "--rpm", "40", "--accel", "200")
    assert result.exit_code == 0, result.output
    assert "at 45.00 deg" in result.output
    (port,) = ports
    angle = port.emulator.plant.state(port.emulator.clock.now_s()).angle[0]
    assert angle == pytest.approx(0.785398, abs=0.002)
    assert_plate_stopped(port)


def test_stop(ports) -> None:
    result = run("stop", "--port", "sim")
    assert result.exit_code == 0, result.output
    assert "torque off" in result.output


def test_a_missing_port_is_one_line() -> None:
    result = run("status", "--port", "/dev/ttyNONEXISTENT")
    line = assert_one_line_error(result)
    assert "serial port /dev/ttyNONEXISTENT does not exist" in line


def test_a_refused_rate_is_one_line_and_nothing_moves(ports, fast) -> None:
    # within the bench's 60 rpm, over the servo's own Velocity Limit
    result = run("spin", "-c", fast, "--rpm", "50", "--seconds", "1")
    line = assert_one_line_error(result)
    assert "exceeds the servo's Velocity Limit of 45.80 rpm" in line
    (port,) = ports
    assert port.emulator.plant.state(port.emulator.clock.now_s()).angle[0] == 0.0
    assert_plate_stopped(port)


def test_devices_on_the_simulated_port() -> None:
    result = run("devices", "--port", "sim")
    assert result.exit_code == 0, result.output
    assert "1000000 baud  id   1  XM430-W350 (model 1020), firmware v46" in result.output


def test_devices_with_the_built_in_bench() -> None:
    result = run("devices")
    assert result.exit_code == 0, result.output
    assert "<- the configured turntable" in result.output


def test_devices_on_a_missing_port_and_bus(tmp_path) -> None:
    from common.config import DEFAULT_BENCH_TOML

    text = DEFAULT_BENCH_TOML.replace('port = "sim"', 'port = "/dev/ttyNONEXISTENT"')
    text = text.replace("bus = 1", "bus = 97")
    config = tmp_path / "bench.toml"
    config.write_text(text)
    result = run("devices", str(config))
    line = assert_one_line_error(result)
    assert "serial port /dev/ttyNONEXISTENT does not exist" in line
    assert "cannot open /dev/i2c-97" in line


def test_registered_in_the_bench_command() -> None:
    cli = pytest.importorskip("bench.cli")
    result = CliRunner().invoke(cli.main, ["turntable", "--help"])
    assert result.exit_code == 0
    for name in ("status", "spin", "goto", "stop"):
        assert name in result.output
    assert CliRunner().invoke(cli.main, ["devices", "--help"]).exit_code == 0


# -- two servos on one bus -----------------------------------------------------------------
def test_id_2_reaches_the_second_servo_on_the_emulated_bus(ports, fast) -> None:
    result = run(
        "spin", "-c", fast, "--id", "2", "--rpm", "20", "--seconds", "0.6", "--accel", "200"
    )
    assert result.exit_code == 0, result.output
    (port,) = ports
    one, two = port.bus.servo(1), port.bus.servo(2)
    now = two.clock.now_s()
    times = np.linspace(now - 3.0, now, 3000)
    assert two.plant.state(times).rate.max() == pytest.approx(
        round(20 / 0.229) * VELOCITY_RAD_S, rel=0.01
    )
    assert one.plant.state(times).rate.max() == 0.0 and one.packets_received == 0
    assert not two.torque and two.plant.state(now + 0.5).rate[0] == 0.0
    result = run("status", "--port", "sim", "--id", "2")
    assert result.exit_code == 0, result.output
    assert "id 2 on sim at 1000000 baud" in result.output


def _bench_file(tmp_path, baud: int, servo_id: int = 1):
    from common.config import DEFAULT_BENCH_TOML

    assert "baud = 1000000" in DEFAULT_BENCH_TOML and "servo_id = 1" in DEFAULT_BENCH_TOML
    text = DEFAULT_BENCH_TOML.replace("baud = 1000000", f"baud = {baud}", 1)
    text = text.replace("servo_id = 1", f"servo_id = {servo_id}", 1)
    config = tmp_path / "bench.toml"
    config.write_text(text)
    return config


def test_the_turntable_commands_take_port_baud_and_id_from_the_bench_file(tmp_path, ports) -> None:
    config = _bench_file(tmp_path, 115200, servo_id=3)
    result = run("status", "--config", str(config))
    assert result.exit_code == 0, result.output
    assert "id 3 on sim at 115200 baud" in result.output
    (port,) = ports
    assert port.getBaudRate() == 115200 and port.bus.servo(3).packets_received > 0
    # flags override the file, one by one
    result = run("status", "-c", str(config), "--baud", "57600")
    assert result.exit_code == 0, result.output
    assert "id 3 on sim at 57600 baud" in result.output
    result = run("spin", "-c", str(config), "--id", "2", "--rpm", "5", "--seconds", "0.2")
    assert result.exit_code == 0, result.output
    assert ports[-1].getBaudRate() == 115200
    assert ports[-1].bus.servo(2).packets_received > 0 and not ports[-1].bus.servo(2).torque
    for port in ports:
        assert not port.is_open


def test_a_bad_bench_file_for_the_turntable_commands_is_one_line(tmp_path, ports) -> None:
    config = _bench_file(tmp_path, 12345)
    for args in (["status", "-c", str(config)], ["devices", str(config)]):
        line = assert_one_line_error(run(*args))
        assert "bench.toml" in line and "baud" in line and "12345" in line, line
    assert ports == []  # refused before any port was opened


def test_devices_with_a_bench_file_pings_at_its_baud(tmp_path) -> None:
    config = _bench_file(tmp_path, 115200)
    result = run("devices", str(config))
    assert result.exit_code == 0, result.output
    assert "115200 baud  id   1  XM430-W350" in result.output
    assert "<- the configured turntable" in result.output


def test_devices_checks_both_servos_of_a_two_axis_bench(tmp_path) -> None:
    from common.config import default_bench_toml

    config = tmp_path / "two.toml"
    config.write_text(default_bench_toml(two_axis=True))
    result = run("devices", str(config))
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert any("id   1  XM430-W350" in ln and "<- the configured turntable" in ln for ln in lines)
    assert any("id   2  XM430-W350" in ln and "<- the configured tilt servo" in ln for ln in lines)
    # the tilt servo at another id: what answers is what the file says
    config.write_text(default_bench_toml(two_axis=True).replace("servo_id = 2", "servo_id = 7"))
    result = run("devices", str(config))
    assert result.exit_code == 0, result.output
    assert "id   7  XM430-W350 (model 1020), firmware v46  <- the configured tilt servo" in (
        result.output
    )


@pytest.mark.parametrize(
    "cmd", [["stop"], ["status"], ["spin", "--rpm", "5", "--seconds", "1"], ["goto", "90"]]
)
def test_a_turntable_command_names_its_servo(cmd) -> None:
    """With neither --config nor --port a command is refused: a hurried `stop` must not
    "succeed" on the emulated servo while the real plate turns."""
    result = run(*cmd)
    assert result.exit_code == 2, result.output
    line = assert_one_line_error(result)
    assert line.startswith("Error: which servo? give --config BENCH.toml") and "--port" in line
    assert "stopped" not in result.output


# -- the bench's limits ----------------------------------------------------------------------
def _plate_never_moved(port: EmulatedPortHandler) -> None:
    servo = port.emulator
    now = servo.clock.now_s()
    assert servo.plant.state(np.linspace(now - 2.0, now, 500)).rate.max() == 0.0
    assert servo.register("Goal Velocity") == 0
    assert_plate_stopped(port)


def test_a_goto_past_the_cable_wrap_or_over_the_rate_is_refused(tmp_path, ports) -> None:
    config = str(_bench_file(tmp_path, 1000000))  # max_rate_rpm = 20, cable_wrap_turns = 3
    result = run("goto", "-c", config, "5000", "--rpm", "10")
    assert result.exit_code == 2
    line = assert_one_line_error(result)
    assert "goto 5000 deg ends at 5000.0 deg, 13.89 turns from 0 deg" in line, line
    assert "turntable.cable_wrap_turns = 3" in line and "bench.toml" in line, line
    result = run("goto", "-c", config, "-1100")
    assert "turntable.cable_wrap_turns = 3" in assert_one_line_error(result)
    result = run("goto", "-c", config, "45", "--rpm", "40")
    assert result.exit_code == 2
    line = assert_one_line_error(result)
    assert "--rpm 40: over the bench's limit turntable.max_rate_rpm = 20" in line, line
    result = run("goto", "-c", config, "45", "--accel", "31")
    assert "turntable.max_accel_rpm_s = 30" in assert_one_line_error(result)
    assert ports == []  # refused before the port was opened


def test_a_spin_past_the_cable_wrap_is_refused_and_nothing_moves(tmp_path, ports) -> None:
    config = str(_bench_file(tmp_path, 1000000))
    result = run("spin", "-c", config, "--rpm", "20", "--seconds", "30")
    assert result.exit_code == 2
    line = assert_one_line_error(result)
    assert "spin at 20 rpm for 30 s from 0.0 deg ends at 3600.0 deg, 10.00 turns" in line, line
    assert "turntable.cable_wrap_turns = 3" in line, line
    (port,) = ports  # connected to read where the plate is, then let go
    _plate_never_moved(port)


def test_a_spin_counts_from_where_the_plate_is(ports, monkeypatch: pytest.MonkeyPatch) -> None:
    import functools

    from common.plate import PlatePlant

    # the servo reads 300 deg (within a turn: the reading at power-up); 2.33 turns more
    # is within the built-in bench's 3 from there, not from 0
    monkeypatch.setattr(
        turntable_cli, "PlatePlant", functools.partial(PlatePlant, angle0=np.radians(300.0))
    )
    result = run("spin", "--port", "sim", "--rpm", "20", "--seconds", "7")
    assert result.exit_code == 2
    line = assert_one_line_error(result)
    assert "from 300.0 deg ends at 1140.0 deg, 3.17 turns from 0 deg" in line, line
    assert "the built-in bench's, no --config given" in line, line
    _plate_never_moved(ports[0])


def test_without_a_bench_file_the_built_in_limits_hold(ports) -> None:
    result = run("spin", "--port", "sim", "--rpm", "30", "--seconds", "1")
    assert result.exit_code == 2
    line = assert_one_line_error(result)
    assert "turntable.max_rate_rpm = 20 (the built-in bench's, no --config given)" in line, line
    result = run("spin", "--port", "sim", "--rpm", "-5", "--seconds", "1", "--accel", "100")
    assert "turntable.max_accel_rpm_s = 30" in assert_one_line_error(result)
    assert ports == []


def test_the_tilt_servo_keeps_the_tilt_table(tmp_path, ports) -> None:
    from common.config import default_bench_toml

    config = tmp_path / "two.toml"
    config.write_text(default_bench_toml(two_axis=True))
    result = run("goto", "-c", str(config), "--id", "2", "200")
    assert result.exit_code == 2
    line = assert_one_line_error(result)
    assert "goto 200 deg ends at 200.0 deg" in line and "tilt.range_deg = [-185, 185]" in line
    result = run("spin", "-c", str(config), "--id", "2", "--rpm", "6", "--seconds", "1")
    assert "tilt.max_rate_rpm = 5" in assert_one_line_error(result)
    assert ports == []


def test_a_slip_ring_or_a_continuous_tilt_has_no_range() -> None:
    import dataclasses

    from common.config import load_config

    cfg = load_config(two_axis=True)
    ring = turntable_cli.AxisLimits(dataclasses.replace(cfg.turntable, slip_ring=True), "x")
    ring.check_angle("goto", np.radians(5000.0))  # no wrap limit
    assert cfg.tilt is not None
    tilt = turntable_cli.AxisLimits(dataclasses.replace(cfg.tilt, continuous=True), "x")
    tilt.check_angle("goto", np.radians(300.0))  # past range_deg, within a turn
    with pytest.raises(click.ClickException, match=r"1.03 turns from level.*tilt.cable_wrap_"):
        tilt.check_angle("goto", np.radians(370.0))
