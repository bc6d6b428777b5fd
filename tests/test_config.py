"""Bench configuration: strict validation with errors that name file and key."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from click.testing import CliRunner

from bench.cli import main
from common.config import DEFAULT_BENCH_TOML, ConfigError, load_config, named_mount


def write(tmp_path, text, name="bench.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_default_bench_is_the_documented_one():
    cfg = load_config()
    assert cfg.turntable.simulated
    assert [i.role for i in cfg.imus] == ["stator", "rotor"]
    assert all(i.chip == "ICM-42688-P" for i in cfg.imus)
    rotor = cfg.rotor
    # the rotor's (1,1,1) diagonal is along the turntable axis
    np.testing.assert_allclose(rotor.mount_matrix.T @ [0, 0, 1], np.ones(3) / np.sqrt(3))
    assert rotor.lever_arm_m == (0.02, 0.0, 0.0)
    assert cfg.base.axis == "up" and cfg.base.motion == "still"


@pytest.mark.parametrize("name", ["identity", "diagonal-111", "upside-down"])
def test_named_mounts_are_rotations(name):
    m = named_mount(name)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(m) == pytest.approx(1.0)


def test_a_copy_of_the_template_loads(tmp_path):
    cfg = load_config(write(tmp_path, DEFAULT_BENCH_TOML))
    assert cfg.source.endswith("bench.toml")
    assert cfg.imu("rotor").address == 0x69


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (
            ("[turntable]", "[turntable]\nspeed = 3"),
            ["turntable.speed", "unknown key", "max_rate_rpm"],
        ),
        (
            ("max_rate_rpm = 20.0", "max_rate_rpm = 600.0"),
            ["turntable.max_rate_rpm", "out of range"],
        ),
        (("max_rate_rpm = 20.0", 'max_rate_rpm = "fast"'), ["turntable.max_rate_rpm", "number"]),
        (('axis = "up"', 'axis = "sideways"'), ["base.axis", "allowed: up, down"]),
        (("odr_hz = 1000\n", "odr_hz = 1234\n"), ["imu[0].odr_hz", "allowed"]),
        (('chip = "ICM-42688-P"', 'chip = "BMI088"'), ["imu[0].chip", "ICM-42688-P", "MPU-6050"]),
        (("address = 0x69", "address = 0x68"), ["imu[1].address", "already"]),
        (
            ('mount = "identity"', "mount = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]"),
            ["imu[0].mount", "rotation"],
        ),
        (("baud = 1000000", "baud = 1000001"), ["turntable.baud", "allowed"]),
        (
            ("seed = 1", "seed = 1\n[simulation.imu.nobody]\nscale_error_pct = 1"),
            ["simulation.imu.nobody"],
        ),
        (
            ("seed = 1", "seed = 1\n[simulation.imu.rotor]\nbogus = 1"),
            ["simulation.imu.rotor.bogus"],
        ),
        (("latitude_deg = 52.2", "latitude_deg = 95"), ["site.latitude_deg", "-90 to 90"]),
    ],
)
def test_mistakes_are_refused_naming_file_and_key(tmp_path, edit, words):
    old, new = edit
    assert old in DEFAULT_BENCH_TOML
    p = write(tmp_path, DEFAULT_BENCH_TOML.replace(old, new, 1))
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert msg.startswith(str(p))
    for w in words:
        assert w in msg
    assert "\n" not in msg


def test_missing_required_key_and_no_imus(tmp_path):
    with pytest.raises(ConfigError, match=r"site.latitude_deg: missing"):
        load_config(write(tmp_path, "[site]\nname='x'\n"))
    with pytest.raises(ConfigError, match=r"imu: expected one or more"):
        load_config(write(tmp_path, "[site]\nlatitude_deg = 10\n"))


def test_malformed_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(write(tmp_path, "[site\n"))
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "absent.toml")


def test_overrides_reach_the_config(tmp_path):
    text = DEFAULT_BENCH_TOML + "\n[simulation.imu.rotor]\nscale_error_pct = 0.1\n"
    cfg = load_config(write(tmp_path, text))
    assert cfg.simulation.overrides == {"rotor": {"scale_error_pct": 0.1}}
    assert tomllib.loads(text)["simulation"]["seed"] == cfg.simulation.seed


def test_cli_reports_bad_config_in_one_line_exit_2(tmp_path):
    p = write(tmp_path, DEFAULT_BENCH_TOML.replace("[turntable]", "[turntable]\nspeed = 3"))
    r = CliRunner().invoke(main, ["config", "check", str(p)])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "turntable.speed" in lines[0] and str(p) in lines[0]
    assert "Traceback" not in r.output


def test_cli_config_check_and_default(tmp_path):
    r = CliRunner().invoke(main, ["config", "check"])
    assert r.exit_code == 0, r.output
    assert "ICM-42688-P" in r.output
    out = tmp_path / "mine.toml"
    r = CliRunner().invoke(main, ["config", "default", "--out", str(out)])
    assert r.exit_code == 0 and load_config(out).imus
    r = CliRunner().invoke(main, ["config", "default", "--out", str(out)])
    assert r.exit_code == 2 and "already exists" in r.output


def test_config_vocabulary_matches_the_driver_tables():
    """The config names what the turntable driver has tables for, no more, no less."""
    from common.config import BAUDS, TURNTABLE_MODELS
    from drivers.turntable.control_table import BAUD_CODES, CONTROL_TABLES

    assert set(TURNTABLE_MODELS) == set(CONTROL_TABLES)
    assert set(BAUDS) == set(BAUD_CODES)


@pytest.mark.parametrize(
    "table,key,value",
    [("tilt", "range_deg", "[nan, nan]"), ("base", "tilt_deg", "[nan, 0.0]")],
)
def test_non_finite_list_entries_are_refused(tmp_path, table, key, value):
    from common.config import default_bench_toml

    text = default_bench_toml(two_axis=True)
    lines = [
        f"{key} = {value}" if ln.split("=")[0].strip() == key else ln for ln in text.splitlines()
    ]
    p = tmp_path / "b.toml"
    p.write_text("\n".join(lines))
    with pytest.raises(ConfigError, match=f"{table}.{key}: .*finite"):
        load_config(p)
