"""Rotation profiles: built-ins, files, dry runs and limit checks."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.config import ConfigError, load_config
from common.profiles import KINDS, RPM, TILT_SETTLE_S, check_limits, dry_run, resolve_profile

TT = load_config().turntable  # 20 rpm, 30 rpm/s, 3 turns of cable


def test_carousel_alternates_and_stays_inside_its_amplitude():
    p = resolve_profile("carousel")
    d = check_limits(p, 600, TT, "test")
    sampled = dry_run(p, 600, TT.max_accel)
    assert d.max_rate == pytest.approx(6 * RPM)
    assert d.max_turns == pytest.approx(1.5, abs=0.01) and d.min_turns == pytest.approx(
        -1.5, abs=0.02
    )
    cmds = p.commands(600, TT.max_accel)
    rates = [c.rate for c in cmds]
    assert all(a == -b for a, b in zip(rates[1:], rates[2:], strict=False))  # alternating
    # as much time spent turning each way: the rate averages to ~0 over whole swings
    assert abs(sampled.rate.mean()) < 0.02 * 6 * RPM


def test_sine_and_flips_follow_their_parameters():
    d = dry_run(resolve_profile("sine:amplitude_deg=90,period_s=20"), 100, TT.max_accel)
    assert math.degrees(d.angle.max()) == pytest.approx(180, abs=2)
    assert math.degrees(d.angle.min()) == pytest.approx(0, abs=2)
    d = dry_run(resolve_profile("flips:angles_deg=0/180,dwell_s=10"), 40, TT.max_accel)
    at = lambda t: math.degrees(d.angle[int(round(t / 0.01))])  # noqa: E731
    assert at(9.9) == pytest.approx(0, abs=1e-6) and at(19.9) == pytest.approx(180, abs=1e-6)


def test_profile_beyond_the_limits_is_refused_before_anything_moves():
    with pytest.raises(ConfigError, match="max_rate_rpm = 20"):
        check_limits(resolve_profile("constant:rate_rpm=30"), 5, TT, "here")
    with pytest.raises(ConfigError, match="cable_wrap_turns = 3"):
        check_limits(resolve_profile("constant:rate_rpm=6"), 60, TT, "here")
    with pytest.raises(ConfigError, match="accel_rpm_s = 100 exceeds"):
        check_limits(resolve_profile("carousel:accel_rpm_s=100"), 60, TT, "here")


def test_a_profile_whose_goals_exceed_the_rate_limit_is_refused_though_the_plate_stays_below():
    """The sine's goals peak at amplitude x 2 pi / period (20.94 rpm here); the plate,
    lagging them at the acceleration limit, reaches only 19.2 rpm: refused all the same
    (the servo's Velocity Limit would have to allow the goals)."""
    p = resolve_profile("sine:period_s=2,amplitude_deg=40")
    assert np.abs(dry_run(p, 10, TT.max_accel).rate).max() < TT.max_rate
    with pytest.raises(ConfigError) as e:
        check_limits(p, 10, TT, "here")
    said = str(e.value)
    assert "\n" not in said and said.startswith("here: profile 'sine:period_s=2,amplitude_deg=40'")
    assert "commands 20.94 rpm" in said and "reaches 19.20 rpm" in said
    assert "max_rate_rpm = 20" in said
    # the tilt's commands are held to tilt.max_rate_rpm the same way (the profiles' tilt
    # moves ask exactly that today, so a dry run with more stands in for one)
    from common.profiles import _check_tilt, analyse

    cfg = load_config(two_axis=True)
    two = resolve_profile("two-axis")
    d, cmds = analyse(two, 600, cfg.turntable.max_accel, cfg.tilt)
    assert d.tilt_max_command_rate == pytest.approx(cfg.tilt.max_rate)
    _check_tilt(two, d, cmds, cfg.tilt, "here")
    with pytest.raises(ConfigError, match="commands the tilt at 5.50 rpm .*tilt.max_rate_rpm = 5"):
        _check_tilt(two, replace(d, tilt_max_command_rate=5.5 * RPM), cmds, cfg.tilt, "here")


@pytest.mark.parametrize("two_axis", [False, True])
def test_no_built_in_profile_commands_more_than_the_built_in_benches_allow(two_axis):
    cfg = load_config(two_axis=two_axis)
    for kind in KINDS:
        if kind == "two-axis" and not two_axis:
            continue
        dur = 20.0 if kind == "constant" else 600.0  # (constant winds the cable)
        d = check_limits(resolve_profile(kind), dur, cfg.turntable, "here", tilt=cfg.tilt)
        assert d.max_command_rate <= cfg.turntable.max_rate


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("spin", ["not a built-in", "carousel"]),
        ("carousel:speed=3", ["speed", "unknown parameter", "rate_rpm"]),
        ("carousel:rate_rpm=fast", ["not a number"]),
        ("carousel:rate_rpm=600", ["out of range", "0.1 to 60.0 rpm"]),
    ],
)
def test_bad_profile_specs_name_the_parameter(spec, words):
    with pytest.raises(ConfigError) as e:
        resolve_profile(spec)
    for w in words:
        assert w in str(e.value)


def test_profile_file_sequence_and_errors(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text(
        'name = "warm then swing"\n[[segment]]\nkind = "stationary"\nduration_s = 10\n'
        '[[segment]]\nkind = "carousel"\nrate_rpm = 3\namplitude_turns = 0.5\n'
    )
    p = resolve_profile(str(f))
    assert p.name == "warm then swing" and [s.kind for s in p.segments] == [
        "stationary",
        "carousel",
    ]
    check_limits(p, 100, TT, str(f))
    d = dry_run(p, 100, TT.max_accel)
    assert abs(d.angle[d.t_s < 10]).max() == 0.0 and d.max_rate == pytest.approx(3 * RPM)
    f.write_text('[[segment]]\nkind = "carousel"\nrpm = 3\n')
    with pytest.raises(ConfigError, match=r"p.toml: segment\[0\].rpm: unknown parameter"):
        resolve_profile(str(f))
    f.write_text("[[segment]]\nkind = 'wobble'\n")
    with pytest.raises(ConfigError, match="kind: 'wobble' is not a profile kind"):
        resolve_profile(str(f))


def test_every_kind_has_documented_parameters():
    for kind, params in KINDS.items():
        resolve_profile(kind)
        for key, (_default, lo, hi, unit, meaning) in params.items():
            assert lo < hi and unit and meaning, (kind, key)


# -- tilt: profiles for a two-axis bench ------------------------------------------------
BENCH2 = load_config(None, two_axis=True)
TILT = BENCH2.tilt  # 5 rpm, 20 rpm/s, range -185..185 deg, level 0


def test_two_axis_profile_passes_the_two_axis_bench_limits():
    p = resolve_profile(BENCH2.session.profile)
    assert p.name == "two-axis" and p.tilts
    check_limits(p, 600, BENCH2.turntable, BENCH2.source, tilt=TILT)
    d = dry_run(p, 600, BENCH2.turntable.max_accel, tilt=TILT)
    assert math.degrees(d.tilt_min_angle) == pytest.approx(-90)
    assert math.degrees(d.tilt_max_angle) == pytest.approx(180)
    assert d.tilt_max_rate == pytest.approx(TILT.max_rate)
    assert d.tilt_max_accel == pytest.approx(TILT.max_accel)
    # +-1 turn, plus what the spin turns (0.1 turn/s) through a 90-degree tilt move (3.25 s at
    # the [tilt] limits) and its settling (0.5 s): it keeps turning through the moves
    assert d.max_rate == pytest.approx(6 * RPM) and max(-d.min_turns, d.max_turns) < 1.0 + 0.1 * 3.8
    cmds = p.commands(600, BENCH2.turntable.max_accel, TILT)
    moves = [c for c in cmds if c.axis == "tilt"]
    assert d.tilt_moves == len(moves) == 6  # a move every 90 s after the first dwell
    goals = [round(math.degrees(c.angle)) for c in moves]
    assert goals == [90, 180, 90, 0, -90, 0]
    spin_during_move = []
    for c in moves:
        k = int(round(c.t_s / 0.01))
        # the spin keeps turning through the move (at the carousel's rate), so the tilt
        # turns the rotor about an axis that sweeps the plate's plane
        k_end = k + int(round(3.25 / 0.01))
        assert np.abs(d.rate[k:k_end]).mean() > 0.5 * 6 * RPM
        spin_during_move.append(np.ptp(d.angle[k:k_end]))
    assert min(spin_during_move) > 1.5  # rad: the axis sweeps well over a quadrant
    # with the spin stopped first (spin_through_moves = 0) it rests through the move
    p0 = resolve_profile("two-axis:spin_through_moves=0")
    check_limits(p0, 600, BENCH2.turntable, BENCH2.source, tilt=TILT)
    d0 = dry_run(p0, 600, BENCH2.turntable.max_accel, tilt=TILT)
    cmds0 = p0.commands(600, BENCH2.turntable.max_accel, TILT)
    spin_at_move = []
    for c in (c for c in cmds0 if c.axis == "tilt"):
        k = int(round(c.t_s / 0.01))
        assert d0.rate[k] == pytest.approx(0.0, abs=1e-12)  # the spin is at rest first
        nxt = next(x for x in cmds0 if x.axis == "spin" and x.t_s > c.t_s)
        assert nxt.t_s > c.t_s + 0.5
        assert np.abs(d0.rate[k : int(round(nxt.t_s / 0.01))]).max() == 0.0
        spin_at_move.append(d0.angle[k])
    assert np.ptp(np.mod(spin_at_move, 2 * math.pi)) > 1.0


def test_tilt_move_timing_follows_the_plant():
    p = resolve_profile("two-axis:tilts_deg=0/90,dwell_s=20,rate_rpm=3,spin_through_moves=0")
    cmds = p.commands(40, BENCH2.turntable.max_accel, TILT)
    stop = next(c for c in cmds if c.axis == "spin" and c.t_s == 20.0)
    assert stop.rate == 0.0 and stop.accel == BENCH2.turntable.max_accel
    tilt = next(c for c in cmds if c.axis == "tilt")
    assert tilt.t_s == pytest.approx(20.0 + 3 * RPM / BENCH2.turntable.max_accel)
    assert (tilt.kind, tilt.rate, tilt.accel) == ("position", TILT.max_rate, TILT.max_accel)
    # 90 degrees at 5 rpm and 20 rpm/s: 0.25 s ramps and 2.75 s of cruise
    resume = next(c for c in cmds if c.axis == "spin" and c.t_s > tilt.t_s)
    assert resume.t_s == pytest.approx(tilt.t_s + 3.25 + TILT_SETTLE_S)


def test_tilting_profiles_are_refused_without_a_tilt_servo_or_beyond_its_range():
    with pytest.raises(ConfigError, match=r"this profile tilts; the bench has no \[tilt\] servo"):
        check_limits(resolve_profile("two-axis"), 600, TT, "bench.toml")
    with pytest.raises(ConfigError, match=r"segment\[0\] \(carousel\): this profile tilts"):
        resolve_profile("carousel:tilt_deg=90").commands(60, TT.max_accel)
    with pytest.raises(ConfigError) as e:
        check_limits(
            resolve_profile("two-axis:tilts_deg=0/90/200"), 600, BENCH2.turntable, "b.toml", TILT
        )
    for w in ("b.toml", "segment[0] (two-axis)", "200 deg", "tilt.range_deg = [-185, 185]"):
        assert w in str(e.value)
    wrap = replace(TILT, continuous=True, cable_wrap_turns=0.5)
    with pytest.raises(ConfigError, match="tilt.cable_wrap_turns = 0.5"):
        check_limits(resolve_profile("carousel:tilt_deg=270"), 60, BENCH2.turntable, "b", wrap)
    assert check_limits(resolve_profile("carousel:tilt_deg=170"), 60, BENCH2.turntable, "b", wrap)
    with pytest.raises(ConfigError, match="two-axis.tilt_deg: not a parameter of two-axis"):
        resolve_profile("two-axis:tilt_deg=90")


def test_tilt_segments_from_a_file(tmp_path):
    f = tmp_path / "tilt.toml"
    f.write_text(
        '[[segment]]\nkind = "stationary"\nduration_s = 10\n'
        '[[segment]]\nkind = "carousel"\nduration_s = 30\ntilt_deg = 90\namplitude_turns = 0.5\n'
        '[[segment]]\nkind = "constant"\nduration_s = 10\nrate_rpm = 2\n'
    )
    p = resolve_profile(str(f))
    assert p.segments[1].tilt_deg == 90 and p.segments[2].tilt_deg is None
    assert "at tilt 90 deg" in p.describe()
    check_limits(p, 50, BENCH2.turntable, str(f), tilt=TILT)
    d = dry_run(p, 50, BENCH2.turntable.max_accel, tilt=TILT)
    phi = np.degrees(d.tilt_angle)
    assert phi[d.t_s < 10].max() == 0.0
    assert np.all(phi[(d.t_s > 14) & (d.t_s <= 50)] == pytest.approx(90))  # stays at 90
    assert np.abs(d.rate[(d.t_s > 10) & (d.t_s < 13.75)]).max() == 0.0  # still while tilting
    assert d.max_rate == pytest.approx(6 * RPM)
    # a segment too short to hold its move is refused, naming it and the time it needs
    f.write_text(
        '[[segment]]\nkind = "carousel"\nduration_s = 10\n'
        '[[segment]]\nkind = "flips"\nduration_s = 3\ntilt_deg = -90\n'
    )
    with pytest.raises(ConfigError) as e:
        check_limits(resolve_profile(str(f)), 50, BENCH2.turntable, str(f), tilt=TILT)
    for w in (str(f), "segment[1] (flips)", "duration_s = 3", "too short", "3.95 s"):
        assert w in str(e.value)
    with pytest.raises(ConfigError, match=r"dwell_s = 3 \(the move to 90 deg\) is too short"):
        resolve_profile("two-axis:dwell_s=3").commands(60, TT.max_accel, TILT)


def test_one_axis_profiles_are_unchanged_by_the_tilt():
    for spec in ("carousel", "sine", "flips", "stationary", "constant:rate_rpm=2"):
        p = resolve_profile(spec)
        assert not p.tilts
        assert p.commands(120, TT.max_accel) == p.commands(120, TT.max_accel, TILT)
        d = dry_run(p, 30, TT.max_accel)
        assert d.tilt_max_rate is None and d.tilt_angle is None and d.tilt_moves == 0
        d2 = dry_run(p, 30, TT.max_accel, tilt=TILT)
        assert d2.tilt_max_rate == 0.0 and d2.tilt_min_angle == d2.tilt_max_angle == TILT.level
        np.testing.assert_array_equal(d.angle, d2.angle)


def test_dry_run_prints_the_tilt_check_on_a_two_axis_bench(tmp_path):
    from click.testing import CliRunner

    from bench.cli import main

    cli = CliRunner()
    bench_file = tmp_path / "two.toml"
    assert (
        cli.invoke(main, ["config", "default", "--two-axis", "--out", str(bench_file)]).exit_code
        == 0
    )
    r = cli.invoke(main, ["run", str(bench_file), "--dry-run", "--out", str(tmp_path / "x.mcap")])
    assert r.exit_code == 0, r.output
    assert "tilt: 6 moves, servo angle -90.0 to +180.0 deg (range -185 to 185 deg)" in r.output
    # the observability plan: what the scheme would calibrate, before anything moves
    assert "observability plan (600 s" in r.output
    rows = [ln for ln in r.output.splitlines() if "bias (" in ln]
    assert len(rows) == 4  # both sensors, accelerometers and gyros
    assert "rotor  accel scale factors (ppm)" in r.output and "all 9 terms" in r.output
    assert "3 of 9 terms of (I + E) not resolved" in r.output  # the stator's, along y
    assert "peak rate 5.00 rpm (limit 5)" in r.output and "nothing moved" in r.output
    r = cli.invoke(main, ["run", "--sim", "--dry-run", "--profile", "two-axis"])
    assert r.exit_code == 2 and "the bench has no [tilt] servo" in r.output
    r = cli.invoke(main, ["run", "--sim", "--dry-run"])
    assert r.exit_code == 0 and "tilt:" not in r.output
    assert not (tmp_path / "x.mcap").exists()
