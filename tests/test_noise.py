"""`bench noise`: the Allan terms of simulated chips whose noise is known (tests both
the analysis and the simulator), the still stretches it uses, and the command line."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from bench.cli import main
from common.config import load_config
from common.profiles import resolve_profile
from drivers.mock.streams import simulate_blocks
from drivers.mock.world import World, allan_truth
from estimator.allan import allan_curve, fit_terms
from estimator.noise import analyse_sensor, fit_line, still_intervals
from recordings.blocks import ImuSamples, TurntableSamples, concat_imu

CORE = ("white_noise_density", "bias_instability", "rate_random_walk")


def flicker_cfg(chip="ICM-42688-P", seed=1, overrides=None):
    cfg = load_config()
    cfg = replace(cfg, imus=tuple(replace(i, chip=chip) for i in cfg.imus))
    ov = {"warmup_delta_c": 0.0, **(overrides or {})}  # no warm-up: drift is noise alone
    sim = replace(
        cfg.simulation, seed=seed, bias_drift="flicker", overrides={i.name: ov for i in cfg.imus}
    )
    return replace(cfg, simulation=sim)


def simulate(cfg, profile: str, duration: float):
    world = World(cfg)
    imu: dict[str, list] = {}
    spin = []
    for b in simulate_blocks(
        cfg, resolve_profile(profile), duration, 1.0, truth_every=0, world=world
    ):
        if isinstance(b, ImuSamples):
            imu.setdefault(b.name, []).append(b)
        elif isinstance(b, TurntableSamples):
            spin.append(b)
    return world, {k: concat_imu(v) for k, v in imu.items()}, spin


@pytest.mark.parametrize("chip", ["ICM-42688-P", "MPU-6050"])
def test_stationary_record_recovers_the_configured_terms(chip):
    # a short record (5 minutes): white noise is pinned down to a few percent
    # on every axis; flicker and random walk only as far as 5 minutes allow, and every
    # configured term lies inside its interval (99 %: 36 intervals per chip)
    cfg = flicker_cfg(chip)
    world, imus, _ = simulate(cfg, "stationary", 300.0)
    for imu_cfg in cfg.imus:
        s = analyse_sensor(imu_cfg.role, imu_cfg.name, chip, [(imus[imu_cfg.name], None)], 0.99)
        truth = allan_truth(world.imu(imu_cfg.name))
        assert s.samples == imus[imu_cfg.name].n  # a stationary record is still throughout
        for kind in ("accel", "gyro"):
            for ax, fit in enumerate(s.fits[kind]):
                for term in CORE:
                    lo, hi = fit.ci[term]
                    want = truth[kind][term][ax]
                    assert lo <= want <= hi, (imu_cfg.role, kind, ax, term, want, lo, hi)
                lo, hi = fit.ci["white_noise_density"]
                assert fit.resolved["white_noise_density"] and hi / lo < 1.25


def test_terms_the_record_does_not_hold_are_not_claimed():
    # white noise plus a strong random walk, no flicker: the random walk is resolved,
    # the bias instability is not (its interval reaches 0)
    rng = np.random.default_rng(4)
    fs, n = 100.0, 200_000
    wn, k = 1e-3, 2e-4
    x = wn * math.sqrt(fs) * rng.standard_normal(n)
    x += np.cumsum(k / math.sqrt(fs) * rng.standard_normal(n))
    fit = fit_terms(allan_curve([x], fs), fs)
    assert fit.resolved["white_noise_density"] and fit.resolved["rate_random_walk"]
    assert fit.ci["white_noise_density"][0] <= wn <= fit.ci["white_noise_density"][1]
    assert fit.ci["rate_random_walk"][0] <= k <= fit.ci["rate_random_walk"][1]
    assert not fit.resolved["bias_instability"]
    assert fit.ci["bias_instability"][0] == 0.0


def test_stretches_pool_to_the_same_curve():
    rng = np.random.default_rng(2)
    x = rng.standard_normal(40_000)
    whole = allan_curve([x], 50.0)
    parts = allan_curve([x[:20_000], x[20_000:]], 50.0)
    k = min(parts.tau_s.size, 8)
    assert np.allclose(parts.tau_s[:k], whole.tau_s[:k])
    assert np.allclose(parts.adev[:k], whole.adev[:k], rtol=0.03)


def test_rotor_uses_only_its_still_stretches():
    cfg = flicker_cfg()
    _, imus, spin = simulate(cfg, "flips:angles_deg=0/180,dwell_s=60", 240.0)
    tt = TurntableSamples(
        **{
            f: np.concatenate([getattr(b, f) for b in spin])
            for f in TurntableSamples.__dataclass_fields__
            if f != "axis"
        }
    )
    windows = still_intervals(tt)
    # four dwells of 60 s, each less its move and the settling margins
    assert 3 <= len(windows) <= 4
    rotor = imus["rotor"]
    s = analyse_sensor("rotor", "rotor", "ICM-42688-P", [(rotor, windows)])
    assert 0.5 * rotor.n < s.samples < 0.95 * rotor.n
    for t0, t1 in s.stretches:
        i0, i1 = np.searchsorted(tt.t_ns, [t0, t1])
        assert np.ptp(tt.position[i0:i1]) <= 2  # the plate did not move in a stretch
    # the stretches' gyro is the still gyro: white noise as on a stationary record
    n = s.fits["gyro"][2].coeffs["white_noise_density"]
    assert n == pytest.approx(2.8e-3 * math.pi / 180 / math.sqrt(2), rel=0.05)
    # the plot's fitted line spans the points it shows (those with an interval), not
    # the shorter taus the curve also holds
    for kind in ("accel", "gyro"):
        for c, fit in zip(s.curves[kind], s.fits[kind], strict=True):
            shown = c.tau_s[np.isfinite(c.edf)]
            tau, adev = fit_line(c, fit)
            assert c.tau_s.min() < shown.min()
            assert tau[0] == pytest.approx(shown.min()) and tau[-1] == pytest.approx(shown.max())
            assert np.all(np.isfinite(adev) & (adev > 0))


@pytest.fixture(scope="module")
def short_recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("noise")
    cfg = d / "b.toml"
    r = CliRunner().invoke(main, ["config", "default", "--out", str(cfg)])
    assert r.exit_code == 0, r.output
    text = cfg.read_text().replace('bias_drift = "gauss-markov"', 'bias_drift = "flicker"')
    cfg.write_text(text)
    out = d / "st.mcap"
    args = ["run", str(cfg), "--sim", "--profile", "stationary", "--duration", "40s"]
    r = CliRunner().invoke(main, [*args, "--out", str(out), "-q", "--no-estimate"])
    assert r.exit_code == 0, r.output
    return out


def test_cli_json_layout_and_truth(short_recording, tmp_path):
    png = tmp_path / "a.png"
    r = CliRunner().invoke(main, ["noise", str(short_recording), "--json", "--plot", str(png)])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert png.stat().st_size > 1000
    for role in ("rotor", "stator"):
        s = d["sensors"][role]
        assert s["samples_used"] > 0 and s["stretches_ns"]
        for kind in ("accel", "gyro"):
            for term in CORE:
                assert len(s[kind][term]) == 3
                assert np.array(s[kind][f"{term}_ci"]).shape == (3, 2)
                assert set(d["truth"][role][kind]) >= set(CORE)
            assert len(s[kind]["allan"]["tau_s"]) == 3
    assert any("need hours" in w for w in d["warnings"])
    # the human table says the units and the truth
    r = CliRunner().invoke(main, ["noise", str(short_recording)])
    assert r.exit_code == 0
    assert "deg/sqrt(h)" in r.output and "ug/sqrt(Hz)" in r.output and "truth" in r.output


def test_cli_refuses_bad_input_in_one_line(short_recording, tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not a recording")
    for args in (
        ["noise", str(bad)],
        ["noise", str(short_recording), str(short_recording)],
        ["noise", str(short_recording), "--plot", str(tmp_path / "a.txt")],
        ["noise", str(short_recording), "--plot", str(short_recording)],
    ):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 2, (args, r.output)
        assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1


def test_noise_profile_feeds_replay_and_bad_profiles_are_refused(short_recording, tmp_path):
    r = CliRunner().invoke(main, ["noise", str(short_recording), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    good = tmp_path / "noise.json"
    good.write_text(json.dumps(doc))
    r = CliRunner().invoke(main, ["replay", str(short_recording), "--json", "--noise", str(good)])
    assert r.exit_code == 0, r.output
    with_profile = json.loads(r.stdout)
    # 40 s of still data resolve no drift term: each is said (stderr and the JSON), by
    # sensor, kind, term and axis, and is not taken as no drift
    said = with_profile["noise_profile_warnings"]
    assert any("sensors.rotor.gyro.bias_instability: not resolved on axis" in w for w in said)
    assert all("not taken as no drift" in w for w in said)
    assert [ln.removeprefix("warning: ") for ln in r.stderr.splitlines()] == said
    r = CliRunner().invoke(main, ["replay", str(short_recording), "--json"])
    datasheet = json.loads(r.output)
    # the profile changes the filter's noise model, so its sigmas
    assert with_profile != datasheet

    def refused(d, words):
        p = tmp_path / "bad.json"
        p.write_text(d if isinstance(d, str) else json.dumps(d))
        r = CliRunner().invoke(main, ["replay", str(short_recording), "--noise", str(p)])
        assert r.exit_code == 2, r.output
        assert len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output
        for w in words:
            assert w in r.output, (w, r.output)

    refused("{not json", ["bad.json", "not JSON"])
    refused({"format": "x"}, ["format"])
    other = json.loads(json.dumps(doc))
    other["sensors"]["rotor"]["chip"] = "MPU-6050"
    refused(other, ["sensors.rotor.chip", "another chip"])
    nan = json.loads(json.dumps(doc))
    nan["sensors"]["stator"]["gyro"]["rate_random_walk"] = [1e-6, -1.0, 0.0]
    nan["sensors"]["stator"]["gyro"].pop("rate_random_walk_resolved")
    refused(nan, ["sensors.stator.gyro.rate_random_walk", "finite numbers >= 0"])
    ghost = json.loads(json.dumps(doc))
    ghost["sensors"]["tilt"] = ghost["sensors"]["rotor"]
    refused(ghost, ["sensors.tilt", "allowed: "])


def test_progress_goes_from_reading_to_the_analysis_of_each_sensor(short_recording):
    from estimator.noise import analyse_recordings

    seen: list[tuple[str, float]] = []
    analyse_recordings([short_recording], progress=lambda what, f: seen.append((what, f)))
    fracs = [f for _, f in seen]
    assert fracs == sorted(fracs) and fracs[0] == 0.0 and fracs[-1] == 1.0
    whats = [w for w, _ in seen]
    assert whats[0].startswith("reading st.mcap")
    assert any("rotor" in w for w in whats) and any("stator" in w for w in whats)
    # off a terminal (CliRunner's output is not one) the command prints the result only
    r = CliRunner().invoke(main, ["noise", str(short_recording)])
    assert r.exit_code == 0 and "noise:" not in r.output and "\r" not in r.output
