"""The encoder zero's direction on a horizontal-axis bench: a bench-file key with an
uncertainty, a state the accelerometers estimate from gravity, and a simulated world
whose true zero may differ from what the file says (docs/estimator-model.md)."""

from __future__ import annotations

import json
import math
import re
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from common.config import DEFAULT_BENCH_TOML, ConfigError, load_config
from common.site import rot_z
from drivers.mock.world import World, describe_truth_constants
from estimator.filter import BiasEstimator
from estimator.report import result_from
from estimator.truth import truth_of
from simbench.estimate import bias_nees, chi2_band, feed, final_biases

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_session import bench  # noqa: E402

HORIZONTAL = DEFAULT_BENCH_TOML.replace('axis = "up"', 'axis = "north"', 1)
#: the issue's case: the file says 0 (and trusts it to 5 deg), the bench's zero is 20
OFF_DEG = 20.0


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bench.toml"
    p.write_text(text)
    return p


def horizontal_cfg(seed: int, true_zero: float | None, zero=0.0, sigma=5.0):
    cfg = load_config()
    return replace(
        cfg,
        base=replace(cfg.base, axis="north", encoder_zero_deg=zero, encoder_zero_sigma_deg=sigma),
        simulation=replace(cfg.simulation, seed=seed, encoder_zero_deg=true_zero),
    )


# -- the bench file ------------------------------------------------------------------------
def test_the_keys_are_read_on_a_horizontal_axis(tmp_path):
    text = HORIZONTAL.replace(
        "heading_deg = 0.0",
        "heading_deg = 0.0\nencoder_zero_deg = 12.5\nencoder_zero_sigma_deg = 3",
    ).replace("seed = 1", "seed = 1\nencoder_zero_deg = 30.0")
    cfg = load_config(_write(tmp_path, text))
    assert (cfg.base.encoder_zero_deg, cfg.base.encoder_zero_sigma_deg) == (12.5, 3.0)
    assert cfg.simulation.encoder_zero_deg == 30.0
    # missing: unknown (180 deg), and the world's zero is the file's
    cfg = load_config(_write(tmp_path, HORIZONTAL))
    assert (cfg.base.encoder_zero_deg, cfg.base.encoder_zero_sigma_deg) == (0.0, 180.0)
    assert cfg.simulation.encoder_zero_deg is None
    assert not cfg.base.encoder_zero_known


def test_a_zero_given_without_its_sigma_is_said_to_be_given(tmp_path):
    """`encoder_zero_deg = 20` alone: the value is the estimator's starting point, its
    sigma 180 (unknown); `config check` says both, not "unknown"."""
    from click.testing import CliRunner

    from bench.cli import main

    text = HORIZONTAL.replace("heading_deg = 0.0", "heading_deg = 0.0\nencoder_zero_deg = 20")
    p = _write(tmp_path, text.replace('output_dir = "sessions"', f'output_dir = "{tmp_path}"'))
    cfg = load_config(p)
    assert (cfg.base.encoder_zero_deg, cfg.base.encoder_zero_known) == (20.0, False)
    r = CliRunner().invoke(main, ["config", "check", str(p)])
    assert r.exit_code == 0, r.output
    assert "encoder zero 20 deg, sigma 180 (unknown): found from gravity" in r.output
    assert "encoder zero unknown" not in r.output
    p.write_text(
        p.read_text().replace(
            "encoder_zero_deg = 20", "encoder_zero_deg = 20\nencoder_zero_sigma_deg = 179.5"
        )
    )
    assert load_config(p).base.encoder_zero_known
    r = CliRunner().invoke(main, ["config", "check", str(p)])
    assert "encoder zero 20 +- 179.5 deg from up" in r.output, r.output


@pytest.mark.parametrize(
    ("text", "words"),
    [
        # a vertical axis: the zero's direction is heading_deg there
        (
            DEFAULT_BENCH_TOML.replace(
                "heading_deg = 0.0", "heading_deg = 0.0\nencoder_zero_deg = 5"
            ),
            ["base.encoder_zero_deg", "horizontal axis", "north, south, east, west", "heading_deg"],
        ),
        (
            DEFAULT_BENCH_TOML.replace("seed = 1", "seed = 1\nencoder_zero_deg = 5"),
            ["simulation.encoder_zero_deg", "horizontal axis"],
        ),
        (
            HORIZONTAL.replace(
                "heading_deg = 0.0", "heading_deg = 0.0\nencoder_zero_sigma_deg = 0"
            ),
            ["base.encoder_zero_sigma_deg", "out of range", "0.01 to 180"],
        ),
        (
            HORIZONTAL.replace("heading_deg = 0.0", 'heading_deg = 0.0\nencoder_zero_deg = "up"'),
            ["base.encoder_zero_deg", "expected a number"],
        ),
        (
            HORIZONTAL.replace("seed = 1", "seed = 1\nencoder_zero_deg = 400"),
            ["simulation.encoder_zero_deg", "out of range", "-360 to 360"],
        ),
    ],
)
def test_bad_values_are_refused_naming_file_key_and_what_is_allowed(tmp_path, text, words):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(p) in str(e.value)
    for w in words:
        assert w in str(e.value)


def test_a_two_axis_bench_refuses_the_key(tmp_path):
    from common.config import default_bench_toml

    text = (
        default_bench_toml(two_axis=True)
        .replace('axis = "up"', 'axis = "north"', 1)
        .replace("heading_deg = 0.0", "heading_deg = 0.0\nencoder_zero_deg = 5")
    )
    with pytest.raises(ConfigError, match=r"base\.encoder_zero_deg: is for one-axis benches"):
        load_config(_write(tmp_path, text))


# -- the world -----------------------------------------------------------------------------
def test_the_worlds_rotor_sees_gravity_turned_by_the_true_zero():
    cfg = replace(
        horizontal_cfg(1, OFF_DEG),
        simulation=replace(horizontal_cfg(1, OFF_DEG).simulation, error_model="ideal"),
    )
    world = World(cfg)
    world.plate.command_velocity(0.0, 1.0, 10.0)
    t = np.linspace(1.0, 5.0, 50)
    tr = world.imu("rotor").truth(t)
    f_b, _w = world.base.state(t)
    m = world.imu("rotor").mount_true
    for k in (0, 17, 49):
        want = m.T @ rot_z(tr.plate_angle[k] + math.radians(OFF_DEG)).T @ f_b[k]
        # (the lever arm's own acceleration lies in the plate plane: compare the axis
        # component exactly and the in-plane direction to the lever's few mm/s^2)
        np.testing.assert_allclose(tr.specific_force[k], want, atol=0.05)
    assert describe_truth_constants(world)["encoder_zero_rad"] == pytest.approx(
        math.radians(OFF_DEG)
    )
    # the stator is on the base: the zero does not turn what it sees
    st = world.imu("stator").truth(t)
    np.testing.assert_allclose(st.specific_force, f_b @ world.imu("stator").mount_true, atol=1e-9)


# -- the estimate, as a statistic over seeds --------------------------------------------------
SEEDS = range(40, 46)  # 6 seeds of 2-minute carousels
DURATION_S = 120.0


def _session(seed: int, true_zero: float | None, **kw):
    cfg = horizontal_cfg(seed, true_zero, **kw)
    world = World(cfg)
    est = BiasEstimator(cfg)
    last = feed(cfg, [est], "carousel", DURATION_S, drain_s=0.5, world=world)
    est.finish()
    biases = final_biases(cfg, last)
    res = result_from(est, truth_of(est, describe_truth_constants(world), biases))
    return est, res


@pytest.fixture(scope="module")
def off_sessions():
    return [_session(seed, OFF_DEG) for seed in SEEDS]


def test_a_zero_20_degrees_off_is_found_and_the_biases_stay_honest(off_sessions):
    """Per seed every bias within 4 sigma (12 components x 6 seeds: a 4-sigma excursion
    has a 0.5 % chance in the lot, 3 sigma about 20 %), the NEES of all the biases and
    of the zero over the seeds inside chi-square's two-sided 99 % band, each zero within
    3 sigma of the truth, and the discrepancy in the report."""
    nees_bias, nees_zero, dof = 0.0, 0.0, 0
    for est, res in off_sessions:
        assert est.passes >= 3  # pass 1 was linearised 20 deg off: more passes followed
        for role, s in res.sensors.items():
            for kind in ("accel", "gyro"):
                e = s.bias(kind) - res.truth[role][f"{kind}_bias"]
                assert np.all(np.abs(e) < 4 * s.sigma(kind)), (role, kind, e / s.sigma(kind))
                dof += 3
        nees_bias += bias_nees(res, "accel") + bias_nees(res, "gyro")
        q = res.bench_geometry["encoder_zero"]
        err = float(q.value[0] - q.truth[0])
        assert abs(err) < 3 * q.sigma[0], math.degrees(err)
        assert q.sigma[0] < math.radians(1.0)  # the rotor's mount prior about the axis
        nees_zero += (err / float(q.sigma[0])) ** 2
        note = next(n for n in res.notes if n.startswith("the encoder's zero"))
        said = re.search(r"([+-][0-9.]+) deg from the bench file's 0 \+- 5 deg", note)
        assert said and float(said.group(1)) == pytest.approx(math.degrees(q.value[0]), abs=0.01)
        assert "set [base] encoder_zero_deg = " in note
    lo, hi = chi2_band(dof)
    assert lo < nees_bias < hi, (nees_bias, dof)
    lo, hi = chi2_band(len(SEEDS))
    assert lo < nees_zero < hi, nees_zero


def test_the_zero_goes_into_the_json_and_the_calibration_file(off_sessions):
    _est, res = off_sessions[0]
    j = res.to_json()["geometry"]["encoder_zero"]
    assert j["unit"] == "rad" and j["configured"] == 0.0
    assert j["configured_sigma"] == pytest.approx(math.radians(5.0))
    assert abs(j["value"][0] - math.radians(OFF_DEG)) < 3 * j["sigma"][0]
    assert j["truth"] == [pytest.approx(math.radians(OFF_DEG))]
    toml = res.calibration_toml()
    assert "[geometry]" in toml and "encoder_zero_rad = [" in toml
    assert "encoder_zero_sigma_rad = [" in toml


def test_a_right_zero_is_not_reported_as_a_discrepancy_and_takes_one_pass():
    est, res = _session(SEEDS[0], None, zero=0.0, sigma=5.0)
    assert est.passes == 2
    assert not any(n.startswith("the encoder's zero") for n in res.notes)
    q = res.bench_geometry["encoder_zero"]
    assert abs(float(q.value[0] - q.truth[0])) < 3 * q.sigma[0]


def test_a_wrong_zero_the_file_trusts_too_much_is_named_not_hidden():
    """The file says 0 +- 0.01 deg, the zero is 20: the filter holds to the file, the
    stator's biases take the difference up (far outside their sigmas: what the zero
    state saves them from when the file is honest about it), and the report says so."""
    est, res = _session(SEEDS[0], OFF_DEG, zero=0.0, sigma=0.01)
    s = res.sensors["stator"]
    e = s.accel_bias - res.truth["stator"]["accel_bias"]
    assert np.max(np.abs(e) / s.sigma("accel")) > 5
    note = next(n for n in res.notes if "disagrees with gravity" in n)
    assert "0 +- 0.01 deg" in note and "not to be trusted" in note
    assert abs(est.coarse_zero - math.radians(OFF_DEG)) < math.radians(1.0)


def test_a_vertical_axis_has_no_zero_state():
    cfg = load_config()
    est = BiasEstimator(cfg)
    assert "zero" not in est.accel.L and est.gyro.zero_rad == 0.0


# -- through the wire ------------------------------------------------------------------------
def test_a_session_on_the_emulated_bench_reports_the_zero(tmp_path):
    """`bench run` on a horizontal axis whose true zero is 20 deg from the file's
    (which does not give it): the text report names it, the JSON carries it."""
    text = HORIZONTAL.replace("seed = 1", f"seed = 1\nencoder_zero_deg = {OFF_DEG}")
    p = _write(tmp_path, text)
    r = bench("run", str(p), "--duration", "40", "--out", "h.mcap", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "note: the encoder's zero is " in r.stdout
    assert "found from gravity (the bench file gives 0 deg, sigma 180 (unknown)" in r.stdout
    assert "(bench file 0, sigma 180 (unknown): found from gravity) deg" in r.stdout
    assert "not given" not in r.stdout and "does not give" not in r.stdout
    r = bench("replay", "h.mcap", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    z = json.loads(r.stdout)["geometry"]["encoder_zero"]
    assert abs(z["value"][0] - math.radians(OFF_DEG)) < 3 * z["sigma"][0]
    assert z["truth"] == [pytest.approx(math.radians(OFF_DEG))]
