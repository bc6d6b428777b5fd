"""Rotation profiles: built-ins, files, dry runs and limit checks."""

from __future__ import annotations

import math

import pytest

from common.config import ConfigError, load_config
from common.profiles import KINDS, RPM, check_limits, dry_run, resolve_profile

TT = load_config().turntable  # 20 rpm, 30 rpm/s, 3 turns of cable


def test_carousel_alternates_and_stays_inside_its_amplitude():
    p = resolve_profile("carousel")
    d = check_limits(p, 600, TT, "test")
    assert d.max_rate == pytest.approx(6 * RPM)
    assert d.max_turns == pytest.approx(1.5, abs=0.01) and d.min_turns == pytest.approx(
        -1.5, abs=0.02
    )
    cmds = p.commands(600, TT.max_accel)
    rates = [c.rate for c in cmds]
    assert all(a == -b for a, b in zip(rates[1:], rates[2:], strict=False))  # alternating
    # as much time spent turning each way: the rate averages to ~0 over whole swings
    assert abs(d.rate.mean()) < 0.02 * 6 * RPM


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
    d = check_limits(p, 100, TT, str(f))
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
