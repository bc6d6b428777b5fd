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
