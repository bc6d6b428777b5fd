"""Property-based config fuzz: no tracebacks, no hangs, and check and run agree.

Documents are the built-in benches (one- and two-axis) with random edits (values
of every kind at existing and new keys, deleted keys and tables, raw text edits),
written to a file. For each one:

- ``bench config check FILE`` exits 0 or 2 with a one-line error, never a traceback;
- when it says ok, the run's own path accepts it too: ``plan_session`` (profile,
  limits, chips, estimator, output) and connecting the simulated bench (the servo's
  watchdog, modes, the chips' registers) succeed, and every servo ends stopped.

Session lengths up to the 7-day limit are in the edits (the limit check works
segment by segment: a week costs what its commands cost, not its samples).
``make test`` runs a few hundred examples; the ``slow`` marker runs 1,000 more.
"""

from __future__ import annotations

import os
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from toml_dump import dumps

from bench.cli import main
from bench.devices import open_bench
from bench.run import plan_session
from common.config import (
    CHIP_SPECS,
    ODRS_HZ,
    ConfigError,
    default_bench_toml,
    load_config,
    parse_config,
)
from common.profiles import KINDS

BASES = [tomllib.loads(default_bench_toml(False)), tomllib.loads(default_bench_toml(True))]

# values that are meaningful somewhere (so edits often pass and reach the run's checks)
MEANINGFUL: list[Any] = [
    0,
    1,
    2,
    -1,
    10,
    20,
    0x68,
    0x69,
    255,
    2540,
    2541,
    19,
    0.1,
    1.0,
    30.0,
    60.0,
    600.0,
    3600.0,
    86400.0,
    604800.0,  # the 7-day limit
    604800.1,
    "sim",
    "up",
    "down",
    "east",
    "still",
    "tilting",
    "vibrating",
    "identity",
    "diagonal-111",
    "upside-down",
    "realistic",
    "ideal",
    "noise-only",
    "stator",
    "rotor",
    *CHIP_SPECS,
    *ODRS_HZ,
    *KINDS,
    "carousel:rate_rpm=0.1",
    "carousel:rate_rpm=19",
    "constant:rate_rpm=-3",
    "sine:amplitude_deg=1,period_s=0.5",
    "flips:dwell_s=0.5",
    "two-axis:dwell_s=5",
    "profile.toml",
    [0.0, 0.0],
    [0.0, 0.0, 0.0],
    [-185.0, 185.0],
    [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
    [[0, 1, 0], [1, 0, 0], [0, 0, 1]],
    [[float("nan"), 0, 0], [0, 1, 0], [0, 0, 1]],
    [[10**400, 0, 0], [0, 1, 0], [0, 0, 1]],
]

scalars = st.one_of(
    st.sampled_from(MEANINGFUL),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.just(10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-3600, max_value=3600),
    st.floats(min_value=3600, max_value=7 * 86400),  # long sessions
    st.text(max_size=12),
    st.booleans(),
)
nested = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=10,
)
meaningful = st.sampled_from(MEANINGFUL)
# mostly meaningful values (they reach the run's own checks), often anything
values = st.one_of(meaningful, meaningful, meaningful, meaningful, scalars, nested)


def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out.append((*prefix, k))
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out.append((*prefix, i))
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def documents(draw) -> dict[str, Any]:
    import copy

    doc = copy.deepcopy(draw(st.sampled_from(BASES)))
    for _ in range(draw(st.sampled_from([1, 1, 1, 2, 3]))):
        paths = _paths(doc)
        path = draw(st.sampled_from(paths)) if paths else ("site",)
        action = draw(st.sampled_from(["set", "set", "set", "delete", "add"]))
        parent: Any = doc
        for p in path[:-1]:
            parent = parent[p]
        last = path[-1]
        if action == "delete":
            del parent[last]
            continue
        v = copy.deepcopy(draw(values))  # (the sampled values must stay as they are)
        if action == "add" and isinstance(parent, dict):
            parent[draw(st.sampled_from(["speed", "x", "imu", "tilt", last]))] = v
        else:
            parent[last] = v
    return doc


def _check_and_run(text: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "bench.toml"
        p.write_text(text, encoding="utf-8", errors="surrogatepass")
        (Path(d) / "profile.toml").write_text(
            '[[segment]]\nkind = "constant"\nrate_rpm = 2.0\n', encoding="utf-8"
        )
        cwd = os.getcwd()
        os.chdir(d)  # relative output folders and profile files resolve here
        try:
            r = CliRunner().invoke(main, ["config", "check", str(p)])
            assert r.exception is None or isinstance(r.exception, SystemExit), (
                text,
                r.exc_info,
            )
            assert r.exit_code in (0, 2), (text, r.output)
            event("config check: refused" if r.exit_code else "config check: ok")
            if r.exit_code == 2:
                assert r.output.startswith("Error: ") and r.output.count("\n") == 1, r.output
                return
            cfg = load_config(p)
            try:
                plan = plan_session(
                    cfg,
                    profile=None,
                    duration_s=None,
                    out=Path(d) / "out.mcap",
                    seed=None,
                    sim=True,
                    realtime=False,
                    force=False,
                    create_folder=False,
                )
            except ConfigError as e:  # pragma: no cover - what the fuzz looks for
                pytest.fail(f"config check said ok, the run refused: {e}\n{text}")
            devices = open_bench(plan.cfg, sim=True)
            try:
                devices.connect()
            finally:
                stopped, said, problems = devices.stop_and_close()
            assert stopped, (said, problems, text)
        finally:
            os.chdir(cwd)


def fuzz(n: int, *, derandomize: bool = True) -> settings:
    return settings(
        max_examples=n,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
        derandomize=derandomize,
        database=None,
    )


@fuzz(250)
@given(documents())
def test_config_check_and_run_agree(doc):
    _check_and_run(dumps(doc))


@fuzz(60)
@given(documents(), st.data())
def test_raw_text_edits_are_refused_cleanly(doc, data):
    text = dumps(doc)
    at = data.draw(st.integers(0, len(text)))
    cut = data.draw(st.integers(0, 8))
    junk = data.draw(st.sampled_from(["", "[", "]", "=", '"', "\n[x]\n", "\x00", "\ud800", "é"]))
    _check_and_run(text[:at] + junk + text[at + cut :])


@pytest.mark.long
@fuzz(1000, derandomize=False)
@given(documents())
def test_config_fuzz_long(doc):
    _check_and_run(dumps(doc))


def test_a_key_with_a_newline_is_named_on_one_line(tmp_path):
    """The long fuzz's find: `[base]` with the quoted key "\\n" gave a two-line error."""
    text = default_bench_toml().replace("[base]\n", '[base]\n"\\n" = 1\n', 1)
    assert tomllib.loads(text)["base"]["\n"] == 1
    p = tmp_path / "bench.toml"
    p.write_text(text)
    r = CliRunner().invoke(main, ["config", "check", str(p)])
    assert r.exit_code == 2 and r.output.startswith("Error: "), r.output
    assert r.output.count("\n") == 1, r.output
    with pytest.raises(ConfigError, match=r"base\.\\n: unknown key") as e:
        parse_config(tomllib.loads(text), "bench.toml")
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    "text",
    [
        "a = " + "[" * 100_000 + "]" * 100_000,  # RecursionError in tomllib
        "[site]\nlatitude_deg = 10" + "0" * 5000,
        "x = {" * 3000 + "}" * 3000,
    ],
)
def test_pathological_toml_is_a_config_error(tmp_path, text):
    p = tmp_path / "bench.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match="bench.toml"):
        load_config(p)


def test_special_files_are_refused_without_hanging(tmp_path):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (2 << 20))
    for path, words in [
        (fifo, "FIFO"),
        (Path("/dev/zero"), "character device"),
        (tmp_path, "folder"),
        (big, "too large"),
        (tmp_path / ("x" * 300), "cannot read"),
    ]:
        with pytest.raises(ConfigError, match=words):
            load_config(path)
        r = CliRunner().invoke(main, ["run", str(path), "--sim", "--dry-run"])
        assert r.exit_code == 2 and words in r.output, r.output
        r = CliRunner().invoke(main, ["run", "--sim", "--dry-run", "--profile", str(fifo)])
        assert r.exit_code == 2 and "FIFO" in r.output, r.output


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ("watchdog_ms = 500", "watchdog_ms = 0", "switch the servo's watchdog off"),
        ("watchdog_ms = 500", "watchdog_ms = 10", "allowed: 20 to 2540"),
        ('profile = "carousel"', 'profile = "nonsense"', "not a built-in profile"),
        ("max_rate_rpm = 20.0", "max_rate_rpm = 3.0", "reaches 6.00 rpm"),
        (
            'chip = "ICM-42688-P"\nbus = 1\naddress = 0x68\nodr_hz = 1000',
            'chip = "MPU-6050"\nbus = 1\naddress = 0x68\nodr_hz = 2000',
            "imu[0] (MPU-6050): odr_hz=2000 is not supported",
        ),
        ("tilt_deg = [0.0, 0.0]", "tilt_deg = [nan, 0.0]", "finite"),
        ("lever_arm_m = [0.02, 0.0, 0.0]", "lever_arm_m = [1e400, 0.0, 0.0]", "finite"),
        (
            'mount = "identity"',
            "mount = [[nan, 0, 0], [0, 1, 0], [0, 0, 1]]",
            "finite",
        ),
        (
            'mount = "identity"',
            f"mount = [[{10**400}, 0, 0], [0, 1, 0], [0, 0, 1]]",
            "finite",
        ),
    ],
)
def test_check_refuses_what_run_refuses(tmp_path, old, new, words):
    text = default_bench_toml(False)
    assert old in text
    p = tmp_path / "bench.toml"
    p.write_text(text.replace(old, new, 1))
    for args in (["config", "check", str(p)], ["run", str(p), "--sim", "--dry-run"]):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 2, r.output
        assert words in r.output and "Traceback" not in r.output, r.output
