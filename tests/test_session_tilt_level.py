"""A two-axis session first brings the tilt to its level position (profiles start there)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import bench.run as run_module
from bench.run import plan_session, run_session
from bench.session import level_move
from common.config import load_config
from recordings.reader import read_recording


def _session_with_tilt_left_at(tmp_path, monkeypatch, deg: float):
    cfg = load_config(two_axis=True)
    plan = plan_session(
        cfg,
        profile=None,
        duration_s=40.0,
        out=tmp_path / "s.mcap",
        seed=None,
        sim=True,
        realtime=False,
        force=False,
    )
    opened = run_module.open_bench

    def left_elsewhere(*a, **k):
        dev = opened(*a, **k)
        w = dev.world
        # the last session (or a hand) left the tilt at `deg`: a fast move before this one
        w.tilt.command_position(w.t_start_s, math.radians(deg), 50.0, 500.0)
        dev.clock.advance_ns(int(0.5e9))
        return dev

    monkeypatch.setattr(run_module, "open_bench", left_elsewhere)
    return run_session(plan, estimate=False)[0], plan.out


def test_the_tilt_goes_to_level_before_the_profile(tmp_path, monkeypatch):
    result, out = _session_with_tilt_left_at(tmp_path, monkeypatch, 60.0)
    assert result.ok, result.stop_reason
    rec = read_recording(out)
    t = (rec.tilt.t_ns - rec.tilt.t_ns[0]) * 1e-9
    tilt = np.degrees(rec.tilt.angle)
    assert tilt[0] == pytest.approx(60.0, abs=0.1)
    _, t_move = level_move(load_config(two_axis=True).tilt, math.radians(60.0))
    level = np.abs(tilt) < 0.05
    assert level[: np.searchsorted(t, 5.0)].any(), "the tilt never came to level"
    at_level = t[np.argmax(level)]
    assert 0.5 * t_move < at_level < t_move + 0.2
    # the spin waits for the tilt: it starts turning only once the tilt is level
    spin = rec.turntable
    ts = (spin.t_ns - spin.t_ns[0]) * 1e-9
    first_turn = ts[np.argmax(np.abs(spin.angle - spin.angle[0]) > 0.01)]
    assert first_turn > at_level


def test_a_tilt_outside_its_range_is_refused():
    tilt = load_config(two_axis=True).tilt
    with pytest.raises(ValueError, match="outside \\[tilt\\] range_deg"):
        level_move(tilt, math.radians(200.0))
    assert level_move(tilt, tilt.level) == (None, 0.0)


def test_replay_refuses_a_two_axis_recording_without_tilt_reads(tmp_path):
    """A two-axis file whose tilt channel is gone: one line, exit 2 (not a traceback)."""
    from click.testing import CliRunner
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from bench.cli import main
    from recordings.schemas import TOPIC_TILT

    src, dst = tmp_path / "s.mcap", tmp_path / "no-tilt.mcap"
    cfg = load_config(two_axis=True)
    plan = plan_session(
        cfg,
        profile=None,
        duration_s=8.0,
        out=src,
        seed=None,
        sim=True,
        realtime=False,
        force=False,
    )
    assert run_session(plan, estimate=False)[0].ok
    with open(src, "rb") as f, open(dst, "wb") as g:
        r, w = make_reader(f), Writer(g)
        w.start(profile="", library="test")
        summary = r.get_summary()
        schemas = {
            i: w.register_schema(s.name, s.encoding, s.data) for i, s in summary.schemas.items()
        }
        chans = {
            i: w.register_channel(
                c.topic, c.message_encoding, schemas.get(c.schema_id, 0), c.metadata
            )
            for i, c in summary.channels.items()
        }
        for md in r.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        for _, c, m in r.iter_messages(log_time_order=False):
            if c.topic != TOPIC_TILT:
                w.add_message(chans[c.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    res = CliRunner().invoke(main, ["replay", str(dst)])
    assert res.exit_code == 2, res.output
    assert "without tilt reads" in res.output and "Traceback" not in res.output


def test_a_session_finding_the_tilt_outside_its_range_is_refused(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from bench.cli import main
    from common.config import default_bench_toml

    bench = tmp_path / "b2.toml"
    bench.write_text(default_bench_toml(two_axis=True))
    opened = run_module.open_bench

    def left_outside(*a, **k):
        dev = opened(*a, **k)
        w = dev.world
        w.tilt.command_position(w.t_start_s, math.radians(200.0), 50.0, 500.0)
        dev.clock.advance_ns(int(0.5e9))
        return dev

    monkeypatch.setattr(run_module, "open_bench", left_outside)
    out = tmp_path / "s.mcap"
    r = CliRunner().invoke(
        main, ["run", str(bench), "--sim", "--duration", "20s", "--out", str(out)]
    )
    assert r.exit_code == 2, r.output
    assert "outside [tilt] range_deg" in r.output and "Traceback" not in r.output
    rec = read_recording(out)
    assert any(e.get("kind") == "refused" for e in rec.events), rec.events


def test_the_tilt_s_velocity_limit_must_allow_the_move_to_level(tmp_path, monkeypatch):
    """``carousel`` never tilts, but the session first brings the tilt to level at
    ``[tilt] max_rate_rpm``: a tilt servo whose Velocity Limit is below that is refused
    at connect (exit 2, nothing moved), not a fault at the first command (exit 1); with
    consent its limit is set to that rate."""
    from click.testing import CliRunner
    from dynamixel_sdk import PacketHandler

    from bench.cli import main
    from common.config import default_bench_toml

    bench = tmp_path / "b2.toml"
    bench.write_text(default_bench_toml(two_axis=True))
    opened = run_module.open_bench
    devs = []

    def left_by_another_program(*a, **k):
        dev = opened(*a, **k)
        w = dev.world
        w.tilt.command_position(w.t_start_s, math.radians(60.0), 50.0, 500.0)
        dev.clock.advance_ns(int(0.5e9))
        # Dynamixel Wizard lowered the tilt servo's Velocity Limit to 20 x 0.229 rpm
        port = dev.tilt.port
        port.setBaudRate(dev.cfg.turntable.baud)
        assert PacketHandler(2.0).write4ByteTxRx(port, dev.tilt.servo_id, 44, 20)[:2] == (0, 0)
        devs.append((dev, w.tilt.state(dev.clock.now_ns() * 1e-9).angle[0]))
        return dev

    monkeypatch.setattr(run_module, "open_bench", left_by_another_program)
    args = ["run", str(bench), "--sim", "--profile", "carousel", "--duration", "20s"]
    r = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "a.mcap")])
    assert r.exit_code == 2, r.output
    assert "Velocity Limit = 20 (wanted 22)" in r.output, r.output
    assert "4.58 rpm is below the 5.00 rpm" in r.output and "Traceback" not in r.output
    dev, left_at = devs[-1]
    assert dev.world.tilt.state(dev.clock.now_ns() * 1e-9).angle[0] == left_at  # not moved
    r = CliRunner().invoke(
        main, [*args, "--out", str(tmp_path / "b.mcap"), "--fix-servo-settings", "-q"]
    )
    assert r.exit_code == 0, r.output
    dev, _ = devs[-1]
    assert abs(dev.world.tilt.state(dev.clock.now_ns() * 1e-9).angle[0]) < math.radians(0.1)
    (tilt,) = (s for s in dev.tilt.port.bus.servos if s.servo_id == dev.tilt.servo_id)
    assert tilt.register("Velocity Limit") == 22


def test_the_check_counts_the_move_to_level_against_the_simulated_tilt_servo(tmp_path):
    """The simulated tilt servo's factory Velocity Limit (XM430-W350: 45.8 rpm) against a
    [tilt] max_rate_rpm above it: refused by the check, even for a profile that never
    tilts (the session's move to level asks max_rate_rpm)."""
    from click.testing import CliRunner

    from bench.cli import main
    from common.config import default_bench_toml

    bench = tmp_path / "b2.toml"
    text = default_bench_toml(two_axis=True)
    assert "max_rate_rpm = 5.0 " in text
    text = text.replace("max_rate_rpm = 5.0 ", "max_rate_rpm = 50.0", 1)
    bench.write_text(text.replace('profile = "two-axis"', 'profile = "carousel"', 1))
    r = CliRunner().invoke(main, ["config", "check", str(bench)])
    assert r.exit_code == 2, r.output
    assert "[tilt] the simulated XM430-W350's factory Velocity Limit = 200" in r.output
    assert "45.80 rpm is below the 50.00 rpm" in r.output
