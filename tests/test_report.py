"""The HTML report: self-contained, every figure present and a real PNG, pass/fail
against a tolerance file; opened in headless Chromium where the machine has it."""

from __future__ import annotations

import base64
import math
import shutil
import struct
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from cli_process import bench as run_bench

pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[1]
VOID = {"meta", "img", "br", "hr", "link", "input"}
#: what a one-axis simulated session's report holds (the residual against the truth
#: only in simulation; the tilt only on a two-axis bench)
FIGURES = {
    "fig-convergence-rotor-accel",
    "fig-convergence-rotor-gyro",
    "fig-convergence-stator-accel",
    "fig-convergence-stator-gyro",
    "fig-residual-truth",
    "fig-residual-stator",
    "fig-plate",
    "fig-temperature",
    "fig-allan",
}


def bench(*args: str, cwd: Path, report: bool = False) -> subprocess.CompletedProcess:
    return run_bench(*args, cwd=cwd, env_extra={"MODBENCH_NO_REPORT": "0" if report else "1"})


class Checker(HTMLParser):
    """Well-formed (every tag closed in order), and what the report holds."""

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.figures: dict[str, bytes] = {}
        self.ids: set[str] = set()
        self.external: list[str] = []
        self._figure: str | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        for key in ("src", "href"):
            v = a.get(key) or ""
            if v and not v.startswith(("data:", "#")):
                self.external.append(v)
        if tag == "figure":
            self._figure = a.get("id")
        if tag == "img" and self._figure:
            src = a.get("src", "")
            assert src.startswith("data:image/png;base64,"), src[:40]
            self.figures[self._figure] = base64.b64decode(src.split(",", 1)[1], validate=True)
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1:] or 'nothing'}")
        else:
            self.stack.pop()
        if tag == "figure":
            self._figure = None


def check_html(text: str) -> Checker:
    c = Checker()
    c.feed(text)
    c.close()
    assert text.startswith("<!DOCTYPE html>")
    assert not c.errors and not c.stack, (c.errors, c.stack)
    assert not c.external, c.external  # nothing fetched from anywhere: it can be mailed
    for fid, png in c.figures.items():
        assert png[:8] == b"\x89PNG\r\n\x1a\n", fid
        w, h = struct.unpack(">II", png[16:24])  # IHDR
        assert w > 200 and h > 100, (fid, w, h)
    return c


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("report")
    r = bench("run", "--sim", "--duration", "20", "--out", "s.mcap", "-q", cwd=d, report=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"report: {Path('s.html')}" in r.stdout
    return d


def test_bench_run_writes_a_self_contained_report_with_every_figure(session):
    text = (session / "s.html").read_text()
    c = check_html(text)
    assert set(c.figures) == FIGURES
    assert {"facts", "pass-fail", "result", "observability", "figures"} <= c.ids
    assert "prior-limited" in text and "s.mcap" in text and "simulated (seed 1)" in text


def test_bench_report_with_a_tolerance_file_says_pass_or_fail(session):
    d = session
    (d / "strict.toml").write_text(
        "[default]\ngyro_sigma_max_dph = 100\n[rotor]\nrequire_resolved = true\n"
    )
    r = bench("report", "s.mcap", "--spec", "strict.toml", "--out", "b.html", cwd=d)
    assert r.returncode == 0, r.stderr
    assert "FAIL rotor" in r.stdout  # the rotor's accelerometers are prior-limited
    text = (d / "b.html").read_text()
    check_html(text)
    assert 'class="fail">FAIL' in text and "prior-limited: accel x" in text
    assert 'class="pass">PASS' in text  # the stator: only the loose gyro limit
    # not a terminal: progress in plain lines, no carriage returns
    lines = r.stderr.splitlines()
    assert "\r" not in r.stderr and any("% (" in ln for ln in lines) and "done 100%" in lines[-1]


def test_tolerances_are_checked_per_sensor_and_axis(session):
    from bench.spec import Spec, evaluate
    from estimator.replay import replay

    res = replay(session / "s.mcap")
    sg = max(res.sensors["rotor"].resolution("gyro").sigma) / (math.pi / 180 / 3600)
    tight = Spec("t", {"default": {"gyro_sigma_max_dph": 0.9 * sg}})
    loose = Spec("l", {"default": {"gyro_sigma_max_dph": 1.1 * sg}, "stator": {}})
    rotor = [c for c in evaluate(tight, res) if c.sensor == "rotor"]
    assert [c.ok for c in rotor] == [False]
    assert all(c.ok for c in evaluate(loose, res) if c.sensor == "rotor")
    by_role = Spec("s", {"rotor": {"accel_bias_max_mg": 1e-3}})
    assert [c.ok for c in evaluate(by_role, res)] == [False]


@pytest.mark.parametrize(
    "spec, words",
    [
        ("[default]\ngyro_sigma_max = 3\n", "default.gyro_sigma_max: unknown key; allowed:"),
        ("[default]\ngyro_sigma_max_dph = -1\n", "expected a number above 0"),
        ("[rotor]\nrequire_resolved = 1\n", "rotor.require_resolved: expected true or false"),
        ("not toml = = ", "not a tolerance file"),
    ],
)
def test_bad_tolerance_files_are_refused_in_one_line(session, spec, words):
    (session / "bad.toml").write_text(spec)
    r = bench("report", "s.mcap", "--spec", "bad.toml", "--out", "c.html", cwd=session)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert "bad.toml" in r.stderr and not (session / "c.html").exists()


def test_an_existing_report_is_not_replaced_without_force(session):
    r = bench("report", "s.mcap", "--out", "s.html", cwd=session)
    assert r.returncode == 2 and "already exists" in r.stderr


CHROMIUM = next(
    (shutil.which(n) for n in ("chromium", "chromium-browser") if shutil.which(n)), None
)


@pytest.mark.skipif(CHROMIUM is None, reason="no headless Chromium on this machine")
def test_the_report_renders_in_headless_chromium(session, tmp_path):
    url = (session / "s.html").resolve().as_uri()
    args = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
            f"--user-data-dir={tmp_path / 'profile'}"]  # fmt: skip
    r = subprocess.run([*args, "--dump-dom", url], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    for fid in FIGURES:
        assert f'id="{fid}"' in r.stdout
    shot = tmp_path / "shot.png"
    r = subprocess.run(
        [*args, f"--screenshot={shot}", "--window-size=1000,2000", url],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0 and shot.stat().st_size > 10_000, r.stderr[-2000:]


def test_bench_calibrate_writes_the_report_into_its_folder(tmp_path):
    r = bench("calibrate", "--sim", "--duration", "10", "--out", "cal", "-q", cwd=tmp_path,
              report=True)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert "report: cal/report.html" in r.stdout
    text = (tmp_path / "cal" / "report.html").read_text()
    c = check_html(text)
    assert set(c.figures) == FIGURES  # the convergence from the joint replay's first pass
    assert "1-up.mcap" in text and "2-down.mcap" in text and "session 2" in text


def test_a_cart_recording_shows_dead_reckoning_against_the_truth(tmp_path):
    """On a moving base with the simulator's truth the report draws the navigator's
    error growth; the corrected base motion beats the raw stator by 5x after 60 s."""
    import re

    from bench.report_html import _sessions, _stator_fix
    from common.config import DEFAULT_BENCH_TOML
    from estimator.navigation import (
        CORRECTED,
        RAW_ROTOR,
        RAW_STATOR,
        base_inputs,
        dead_reckon,
        nav_grid,
    )
    from estimator.replay import config_of

    cfg_file = tmp_path / "cart.toml"
    cfg_file.write_text(DEFAULT_BENCH_TOML.replace('motion = "still"', 'motion = "cart"', 1))
    r = bench("run", str(cfg_file), "--duration", "70", "--out", "c.mcap", "-q", cwd=tmp_path,
              report=True)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    text = (tmp_path / "c.html").read_text()
    c = check_html(text)
    assert set(c.figures) == FIGURES | {"fig-navigation"}
    caption = re.search(r'id="fig-navigation".*?<figcaption>(.*?)</figcaption>', text, re.S)
    assert caption and "After 60 s horizontally" in caption.group(1)
    # the same figures from the pieces (the live estimate's last window, the truth's cart)
    s = _sessions([tmp_path / "c.mcap"])[0]
    cfg = config_of(s.rec.metadata, s.path)
    st, ro, tt = s.rec.imu[cfg.stator.name], s.rec.imu[cfg.rotor.name], s.rec.turntable
    grid = nav_grid(s.t0_ns, int(st.t_ns[-1]))
    inputs = base_inputs(cfg, st, ro, tt.t_ns, tt.angle, _stator_fix(s.rec), grid)
    dr = dead_reckon(cfg, inputs, grid, float(s.rec.metadata["truth"]["gravity_mps2"]))
    raw, cor, rot = (dr.at(n, 60.0) for n in (RAW_STATOR, CORRECTED, RAW_ROTOR))
    assert raw[0] > 5 * cor[0] and rot[0] > 5 * cor[0], (raw, cor, rot)
    assert dr.true_distance_m.max() > 20.0  # the truth: the cart did go somewhere


def _rewritten(src: Path, dst: Path, change) -> None:
    """``src`` copied record by record into ``dst`` (a sound file, as the recorder writes
    one), each /estimate/ message's decoded block passed through ``change(kind, d)``."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from recordings.schemas import ESTIMATE_BLOCK

    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile=r.get_header().profile, library=r.get_header().library)
        for m in r.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, msg in r.iter_messages(log_time_order=False):
            if channel.id not in channels:
                if schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(
                        schema.name, schema.encoding, schema.data
                    )
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            data = msg.data
            if channel.topic.startswith("/estimate/") and schema.name == ESTIMATE_BLOCK.name:
                d = dict(ESTIMATE_BLOCK.decode(data))
                data = ESTIMATE_BLOCK.encode(change(channel.topic.rsplit("/", 1)[1], d))
            w.add_message(channels[channel.id], msg.log_time, data, msg.publish_time, msg.sequence)
        w.finish()


@pytest.fixture(scope="module")
def cart_recording(tmp_path_factory) -> Path:
    """A 40-s `bench run` on the simulated cart."""
    from common.config import DEFAULT_BENCH_TOML

    where = tmp_path_factory.mktemp("cart")
    cfg_file = where / "cart.toml"
    cfg_file.write_text(DEFAULT_BENCH_TOML.replace('motion = "still"', 'motion = "cart"', 1))
    r = bench("run", str(cfg_file), "--duration", "40", "--out", "c.mcap", "-q", cwd=where)
    assert r.returncode == 0, r.stdout + r.stderr
    return where / "c.mcap"


def test_a_cart_recording_with_an_odd_track_gets_its_report_without_that_figure(
    tmp_path, cart_recording
):
    """The live estimate's track of a cart recording renamed so the stator's wander has
    two entries, not three (a damaged or foreign file could have it): the reader takes
    it (names and values agree in number), `bench report` makes the report, the dead
    reckoning left out with a note that says why, the rest all there."""
    from click.testing import CliRunner

    from bench.cli import main
    from bench.report_html import _sessions, _stator_fix
    from recordings.reader import read_recording

    def rename(kind: str, d: dict) -> dict:
        if kind == "accel":
            d["state_names"] = d["state_names"].replace("dw_s[2]", "x_extra")
        return d

    odd = tmp_path / "odd.mcap"
    _rewritten(cart_recording, odd, rename)
    rec = read_recording(odd)
    assert rec.complete and rec.damage is None and "x_extra" in rec.estimates["accel"].names
    with pytest.raises(ValueError, match="the accel filter's dw_s has 2 entries"):
        _stator_fix(_sessions([odd])[0].rec)
    r = CliRunner().invoke(main, ["report", str(odd), "--out", str(tmp_path / "odd.html")])
    assert r.exit_code == 0, r.output
    assert "note: figure of the dead reckoning on the cart: left out (ValueError: " in r.output
    text = (tmp_path / "odd.html").read_text()
    c = check_html(text)
    assert set(c.figures) == FIGURES  # every figure but the navigator's
    assert "figures-skipped" in c.ids and "dw_s has 2 entries" in text
    # the untouched copy: the navigator's figure and no note
    same = tmp_path / "same.mcap"
    _rewritten(cart_recording, same, lambda kind, d: d)
    r = CliRunner().invoke(main, ["report", str(same), "--out", str(tmp_path / "same.html")])
    assert r.exit_code == 0 and "note:" not in r.output, r.output
    c = check_html((tmp_path / "same.html").read_text())
    assert set(c.figures) == FIGURES | {"fig-navigation"} and "figures-skipped" not in c.ids


def test_a_track_whose_state_changes_size_is_damage_not_a_traceback(tmp_path, cart_recording):
    """An estimate track whose later blocks name fewer states than its first (each block
    sound by itself): the reader stops there as at any damage, `bench info` says so and
    `bench report` reports the clean prefix, neither with a traceback."""
    from click.testing import CliRunner

    from bench.cli import main
    from recordings.reader import read_recording

    seen = {"accel": 0}

    def shrink(kind: str, d: dict) -> dict:
        if kind == "accel":
            seen["accel"] += 1
            if seen["accel"] == 2:
                names = d["state_names"].split(",")
                rows, k = len(d["t_ns"]), len(names)
                d["state_names"] = ",".join(names[:-1])
                for key in ("x", "sigma"):
                    d[key] = np.asarray(d[key]).reshape(rows, k)[:, :-1].reshape(-1).copy()
        return d

    bad = tmp_path / "bad.mcap"
    _rewritten(cart_recording, bad, shrink)
    rec = read_recording(bad)
    assert not rec.complete and rec.damage is not None, rec.error
    assert "/estimate/accel" in rec.damage and "state names change" in rec.damage
    assert rec.estimates["accel"].x.shape[0] >= 1  # the clean prefix: the first block
    r = CliRunner().invoke(main, ["info", str(bad)])
    assert r.exit_code == 0 and "DAMAGED" in r.output, r.output
    r = CliRunner().invoke(main, ["report", str(bad), "--out", str(tmp_path / "bad.html")])
    assert r.exit_code == 0 and (tmp_path / "bad.html").exists(), r.output


def test_the_stator_fix_from_state_names_is_the_filters_bias_value():
    """``estimator.navigation.stator_fix_of`` (one helper for the report's recorded track
    and perf's live filter) gives what the filter's models give: constant plus wander."""
    from common.config import load_config
    from estimator.filter import BiasEstimator
    from estimator.navigation import state_blocks, stator_fix_of

    est = BiasEstimator(load_config())
    rng = np.random.default_rng(3)
    for f in est.kf.values():
        f.x = rng.normal(size=f.x.size)
    fix = stator_fix_of({k: state_blocks(est.state_names(k), est.kf[k].x) for k in est.kf})
    xa, xg = est.kf["accel"].x, est.kf["gyro"].x
    np.testing.assert_array_equal(fix[0], est.accel.bias_value(xa, "s"))
    np.testing.assert_array_equal(fix[1], xa[est.accel.L["E_s"]].reshape(3, 3))
    np.testing.assert_array_equal(fix[2], est.gyro.bias_value(xg, "s"))
    np.testing.assert_array_equal(fix[3], xg[est.gyro.L["E_s"]].reshape(3, 3))
    assert est.accel.L["dw_s"].stop > est.accel.L["dw_s"].start  # a wander to add
    with pytest.raises(ValueError, match="3 state names for 2 values"):
        state_blocks(["a[0]", "a[1]", "b"], np.zeros(2))
    with pytest.raises(ValueError, match=r"'a\[2\]': not the next entry of block 'a'"):
        state_blocks(["a[0]", "a[2]"], np.zeros(2))
    with pytest.raises(ValueError, match="has 2 entries"):
        stator_fix_of({"accel": {"d_s": np.zeros(2), "E_s": np.zeros(9)}, "gyro": {}})
