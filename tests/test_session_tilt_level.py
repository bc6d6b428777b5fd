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
