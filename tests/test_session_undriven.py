"""Sessions on plates the servo does not drive, through the real drivers and emulators.

A free plate pushed by hand now and then, and a rotor on a torsion spring
(``simulation.plate``, ``drivers/mock/passive_plate.py``): the session leaves the
servo's torque off and commands nothing, the emulated servo's encoder reads the plate
the world turns (Present Position is reported with torque off, as the e-manual says),
every way out still ends with torque off, and the recordings replay actively and
passively.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from cli_process import bench

from bench.devices import open_bench
from bench.run import plan_session, run_session
from common.config import DEFAULT_BENCH_TOML, ConfigError, load_config
from common.specs import DPH
from estimator.replay import replay
from recordings.blocks import ImuSamples
from recordings.reader import read_recording

ROOT = Path(__file__).resolve().parents[1]


def undriven_cfg(kind: str, seed: int = 3):
    cfg = load_config()
    return replace(cfg, simulation=replace(cfg.simulation, plate=kind, seed=seed))


def session(tmp_path: Path, kind: str, duration: float, subscriber=None, seed: int = 3):
    """Run one session on the simulated devices; (result, devices, torque-enable reads)."""
    cfg = undriven_cfg(kind, seed)
    plan = plan_session(
        cfg,
        profile="stationary",
        duration_s=duration,
        out=tmp_path / f"{kind}.mcap",
        seed=None,
        sim=True,
        realtime=False,
        force=False,
    )
    devices = open_bench(cfg, sim=True)
    emulator = devices.turntable.port.emulator
    torque: list[int] = []

    def watch(block):
        if isinstance(block, ImuSamples):
            torque.append(emulator.register("Torque Enable"))
        if subscriber is not None:
            subscriber(devices, block)

    result, _est = run_session(plan, devices=devices, extra_subscribers=[watch])
    return plan, result, devices, torque


@pytest.mark.slow
def test_a_pushed_plate_is_read_not_driven_and_replays_passively(tmp_path):
    plan, result, devices, torque = session(tmp_path, "pushed", 150.0)
    assert result.ok and result.stop_reason == "completed", result.stop_reason
    assert result.commands == 0 and result.plate_stopped
    assert torque and set(torque) == {0}  # torque off all along
    assert devices.turntable.port.emulator.register("Torque Enable") == 0
    rec = read_recording(plan.out)
    assert any(e["kind"] == "undriven" for e in rec.events)
    # the encoder (torque off) read the plate the hand turned, which turned several times
    tt, tr = rec.turntable, rec.truth["rotor"]
    true_angle = np.interp(tt.t_ns, tr.t_ns, tr.plate_angle)
    assert np.abs(tt.angle - true_angle)[tt.t_ns > tt.t_ns[0] + 1e9].max() < 0.01
    assert np.abs(np.diff(tt.angle)).sum() > 6 * math.pi
    # active (the encoder) and passive (the gyros) on the same file: both consistent
    truth = {r: rec.truth[plan.cfg.imu(r).name].gyro_bias[-1] for r in ("rotor", "stator")}
    for passive in (False, True):
        res = replay(plan.out, passive=passive)
        for role, b in truth.items():
            s = res.sensors[role]
            e = s.gyro_bias - b
            assert np.all(np.abs(e) < 4 * s.sigma("gyro")), (passive, role, e / s.sigma("gyro"))
        w, _ = np.linalg.eigh(res.sensors["rotor"].gyro_cov)
        assert math.sqrt(w[1]) < 6 * DPH  # across the spin axis: resolved either way


def test_a_spring_plate_swings_under_the_encoder_and_passive_says_why_not(tmp_path):
    plan, result, _devices, torque = session(tmp_path, "spring", 40.0)
    assert result.ok and result.commands == 0 and set(torque) == {0}
    rec = read_recording(plan.out)
    tt, tr = rec.turntable, rec.truth["rotor"]
    true_angle = np.interp(tt.t_ns, tr.t_ns, tr.plate_angle)
    moving = tt.t_ns > tt.t_ns[0] + 1e9
    assert np.abs(tt.angle - true_angle)[moving].max() < 0.01
    assert 0.3 < np.std(tt.angle[moving]) < 2.0 and np.ptp(tt.angle) < 2 * math.pi
    res = replay(plan.out)  # actively: the encoder's swing modulates the rotor's gyro
    s = res.sensors["rotor"]
    e = s.gyro_bias - tr.gyro_bias[-1]
    assert np.all(np.abs(e) < 4 * s.sigma("gyro"))
    with pytest.raises(ConfigError, match="swings"):  # (bench replay: exit 2, one line)
        replay(plan.out, passive=True)


def test_every_way_out_turns_torque_off_without_waiting_for_rest(tmp_path):
    """A fault while a hand is turning the plate: the session stops at once (nothing can
    bring a free plate to rest; the driver does not wait the 5 s for it), torque off is
    confirmed, and the file says why."""

    def fail(devices, block):
        if devices.clock.now_ns() > 8e9:
            raise OSError("the test's subscriber failed")

    plan, result, devices, torque = session(tmp_path, "pushed", 60.0, fail, seed=5)
    assert not result.ok and result.stop_reason.startswith("fault:")
    assert result.plate_stopped and "torque off" in result.stop_report
    assert set(torque) == {0}
    rec = read_recording(plan.out)
    assert rec.complete and rec.stop_event["message"].startswith("fault:")
    assert devices.clock.now_ns() * 1e-9 < 9.5  # no 5-s wait for a plate at rest


def test_undriven_is_one_property_of_the_simulation_table():
    cfg = load_config()
    assert not cfg.simulation.undriven
    for plate in ("spring", "pushed"):
        sim = replace(cfg.simulation, plate=plate)
        assert sim.undriven
        assert open_bench(replace(cfg, simulation=sim), sim=True).undriven


def test_check_and_run_agree_on_undriven_benches(tmp_path):
    ok = tmp_path / "pushed.toml"
    ok.write_text(
        DEFAULT_BENCH_TOML.replace('plate = "driven"', 'plate = "pushed"').replace(
            'profile = "carousel"', 'profile = "stationary"'
        )
    )
    r = bench("config", "check", str(ok), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = bench(
        "run", str(ok), "--duration", "6", "--out", "p.mcap", "-q", "--no-report", cwd=tmp_path
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 commands" in r.stdout and "plate stopped, torque off" in r.stdout
    r = bench("run", str(ok), "--dry-run", "--out", "d.mcap", cwd=tmp_path)
    assert r.returncode == 0 and "the plate is not driven" in r.stdout, r.stdout + r.stderr
    # the dry run does not contradict itself: no "1 commands" before "sends no command"
    assert "  0 commands sent (undriven plate); peak rate" in r.stdout, r.stdout
    assert not re.search(r"\b[1-9][0-9]* commands", r.stdout), r.stdout
    assert not (tmp_path / "d.mcap").exists()
    # a profile that turns the plate: the run refuses it as the check does the file's
    r = bench(
        "run", str(ok), "--profile", "carousel", "--duration", "6", "--out", "q.mcap", cwd=tmp_path
    )
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(err) == 1 and "allowed: stationary" in err[0], r.stderr
    assert not (tmp_path / "q.mcap").exists()
    # a two-axis bench on an undriven plate: refused by the file's parser, for both alike
    two = tmp_path / "two.toml"
    r = bench("config", "default", "--two-axis", "--out", str(two), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    two.write_text(two.read_text().replace('plate = "driven"', 'plate = "spring"'))
    said = []
    for args in (("config", "check", str(two)), ("run", str(two), "--out", "t.mcap")):
        r = bench(*args, cwd=tmp_path)
        err = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(err) == 1 and "has [tilt]" in err[0], r.stderr
        said.append(err[0])
    assert said[0] == said[1] and not (tmp_path / "t.mcap").exists()
