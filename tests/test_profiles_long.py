"""Long profiles: the limit check works segment by segment, exactly, at any length.

``check_limits`` (through ``common.profiles.analyse``) reduces the plate model's
segments to their extremes as the timeline is played, and a sine segment's 50 Hz
steps in closed form; these tests hold it to the sampled dry run (every 0.5 ms) on
short profiles of every kind, across the sine's chunk boundaries, and run the 7-day
limit on the built-in profiles through ``bench config check`` (the fuzz covers the
lengths in between).
"""

from __future__ import annotations

import math

import pytest
from click.testing import CliRunner

import common.profiles as profiles
from bench.cli import main
from common.config import ConfigError, default_bench_toml, load_config
from common.profiles import analyse, check_limits, dry_run, resolve_profile

BENCH = load_config()
BENCH2 = load_config(None, two_axis=True)
FIELDS = ("max_rate", "max_accel", "min_turns", "max_turns")
TILT_FIELDS = ("tilt_max_rate", "tilt_max_accel", "tilt_min_angle", "tilt_max_angle")

PROFILE_FILE = """
[[segment]]
kind = "constant"
duration_s = 7.3
rate_rpm = 15
[[segment]]
kind = "sine"
duration_s = 41.1
amplitude_deg = 30
period_s = 7.3
[[segment]]
kind = "flips"
duration_s = 20
angles_deg = [0, -270]
[[segment]]
kind = "sine"
duration_s = 12
amplitude_deg = 400
period_s = 3
{tilt}
[[segment]]
kind = "carousel"
rate_rpm = 9
amplitude_turns = 0.4
"""


def _close(exact: float, sampled: float, scale: float) -> None:
    # the sampled run can only miss a peak between its samples, never exceed the exact one
    assert exact >= sampled - 1e-9 * scale
    assert exact == pytest.approx(sampled, abs=2e-4 * scale)


@pytest.mark.parametrize(
    "spec",
    [
        "carousel",
        "sine",
        "sine:amplitude_deg=1,period_s=0.5",
        "sine:amplitude_deg=400,period_s=3",  # faster than the plate can follow
        "flips",
        "constant:rate_rpm=-3",
        "stationary",
        "file",
    ],
)
@pytest.mark.parametrize("two_axis", [False, True])
def test_the_exact_check_matches_the_sampled_dry_run(tmp_path, monkeypatch, spec, two_axis):
    monkeypatch.setattr(profiles, "_CHUNK", 97)  # many chunk boundaries inside each sine
    bench = BENCH2 if two_axis else BENCH
    if spec == "file":
        f = tmp_path / "p.toml"
        f.write_text(PROFILE_FILE.format(tilt="tilt_deg = 60" if two_axis else ""))
        spec = str(f)
    p = resolve_profile(spec)
    acc = bench.turntable.max_accel
    for dur in (97.3, 33.0):  # the session cuts the profile anywhere
        exact, cmds = analyse(p, dur, acc, bench.tilt)
        sampled = dry_run(p, dur, acc, dt=0.0005, tilt=bench.tilt)
        assert exact.commands == sampled.commands == len(p.commands(dur, acc, bench.tilt))
        assert all(not isinstance(c, profiles.SineBlock) for c in cmds)
        for name in FIELDS:
            _close(getattr(exact, name), getattr(sampled, name), 1.0 + abs(getattr(sampled, name)))
        if two_axis:
            assert exact.tilt_moves == sampled.tilt_moves
            for name in TILT_FIELDS:
                _close(getattr(exact, name), getattr(sampled, name), 4.0)
        else:
            assert exact.tilt_max_rate is None


def test_a_sine_between_other_segments_continues_their_motion_exactly():
    # a sine that starts while the plate is turning: its first steps are played on the
    # plant until it follows, then in closed form; the next segment starts where it ends
    p = resolve_profile("sine:amplitude_deg=45,period_s=6")
    exact, _ = analyse(p, 50.0, BENCH.turntable.max_accel)
    sampled = dry_run(p, 50.0, BENCH.turntable.max_accel, dt=0.0005)
    plant_end = sampled.angle[-1]
    assert exact.max_turns == pytest.approx(sampled.max_turns, abs=1e-5)
    assert abs(plant_end) < exact.max_turns * 2 * math.pi + 1e-9


@pytest.mark.parametrize("two_axis", [False, True])
def test_seven_days_of_each_built_in_profile_are_checked(tmp_path, two_axis):
    bench = BENCH2 if two_axis else BENCH
    week = 7 * 86400.0
    # (the sine's 30 million steps once: they take a few seconds)
    specs = ("carousel", "two-axis", "flips") if two_axis else ("carousel", "sine", "stationary")
    for spec in specs:
        d = check_limits(resolve_profile(spec), week, bench.turntable, "test", tilt=bench.tilt)
        assert d.duration_s == week and d.t_s is None  # no samples: segment by segment
        if spec == "carousel":  # +-1.5 turns all week long, ~20,000 legs
            assert d.commands == 20161
            assert d.max_turns == pytest.approx(1.5, abs=0.01)
            assert d.min_turns == pytest.approx(-1.5, abs=0.03)
        if spec == "sine":  # 30 million steps; the angle never drifts off 0..180 deg
            assert d.commands == int(week * profiles.SINE_UPDATE_HZ)
            assert 360 * d.min_turns == pytest.approx(0.0, abs=0.5)
            assert 360 * d.max_turns == pytest.approx(180.0, abs=0.5)
    # what only the last hour of the week does is seen: refused, with the week's turns
    f = tmp_path / "late.toml"
    f.write_text(
        '[[segment]]\nkind = "stationary"\nduration_s = 600000\n'
        '[[segment]]\nkind = "constant"\nrate_rpm = 6\nduration_s = 4800\n'
    )
    with pytest.raises(ConfigError, match=r"winds the cable 479\.99 turns from the start"):
        check_limits(resolve_profile(str(f)), week, bench.turntable, "t", tilt=bench.tilt)
    check_limits(resolve_profile(str(f)), 600000, bench.turntable, "t", tilt=bench.tilt)


def test_config_check_and_dry_run_of_a_week_long_session(tmp_path):
    f = tmp_path / "bench.toml"
    f.write_text(default_bench_toml(False).replace("duration_s = 600.0", "duration_s = 604800"))
    r = CliRunner().invoke(main, ["config", "check", str(f)])
    assert r.exit_code == 0 and "carousel for 604800 s" in r.output, r.output
    r = CliRunner().invoke(main, ["run", str(f), "--dry-run", "--no-estimate"])
    assert r.exit_code == 0, r.output
    assert "20161 commands" in r.output and "turns from the start -1.48 to +1.50" in r.output


@pytest.mark.parametrize(
    ("spec", "two_axis"),
    [("sine", False), ("carousel", False), ("file", False), ("file", True), ("two-axis", True)],
)
def test_the_session_s_command_stream_is_the_profile_s_commands(tmp_path, spec, two_axis):
    # made as needed (a week of sine is 30 million commands), in the order a stable
    # sort of all of them would give, the settling time later
    from dataclasses import replace

    from bench.session import command_stream
    from common.profiles import Command

    bench = BENCH2 if two_axis else BENCH
    if spec == "file":
        f = tmp_path / "p.toml"
        f.write_text(PROFILE_FILE.format(tilt="tilt_deg = 60" if two_axis else ""))
        spec = str(f)
    p = resolve_profile(spec)
    acc = bench.turntable.max_accel
    first = [Command(0.0, "position", 1.0, angle=0.5, accel=1.0, axis="tilt")] if two_axis else []
    got = list(command_stream(first, p.timeline(200.0, acc, bench.tilt), 1.5))
    want = first + sorted(
        (replace(c, t_s=c.t_s + 1.5) for c in p.commands(200.0, acc, bench.tilt)),
        key=lambda c: c.t_s,
    )
    assert got == want
    # and a week of sine is a stream, not a list: its first commands come at once
    week = command_stream([], resolve_profile("sine").timeline(7 * 86400.0, acc), 0.0)
    assert [next(week).t_s for _ in range(3)] == pytest.approx([0.0, 0.02, 0.04])


def test_a_sine_block_s_commands_are_made_in_one_place_on_its_axis():
    # SineBlock.iter_commands makes them for expand(), the session's stream and the
    # plate model's play_sine alike; a block on the tilt axis gives tilt commands
    from dataclasses import replace

    import numpy as np

    from bench.session import command_stream

    b = profiles.SineBlock(1.0, 300, 0.3, 2.0, 5.0, segment=2, axis="tilt")
    cmds = b.expand()
    assert len(cmds) == 300
    assert all(c.axis == "tilt" and c.segment == 2 and c.kind == "velocity" for c in cmds)
    assert all(c.accel == 5.0 for c in cmds)
    assert [c.t_s for c in cmds] == pytest.approx(1.0 + np.arange(300) / 50.0)
    assert [c.rate for c in cmds] == list(b.rates())
    assert list(b.iter_commands(chunk=7)) == cmds
    part = list(b.iter_commands(10, 20, shift_s=0.5))
    assert part == [replace(c, t_s=c.t_s + 0.5) for c in cmds[10:20]]
    assert list(command_stream([], [b], 1.5)) == [replace(c, t_s=c.t_s + 1.5) for c in cmds]
