"""`make bench`, sessions: full-stack speed, real-time CPU, timestamp jitter, file size.

Printed, never asserted. Every figure comes from a run made here, now.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.run import plan_session, run_session
from common.config import load_config
from recordings.reader import read_recording


def _session(out: Path, duration: float, estimate: bool, cfg=None) -> float:
    """Wall seconds of one simulated session of ``cfg`` (the built-in bench)."""
    plan = plan_session(
        cfg if cfg is not None else load_config(),
        profile=None,
        duration_s=duration,
        out=out,
        seed=None,
        sim=True,
        realtime=False,
        force=True,
    )
    t0 = time.perf_counter()
    result, _ = run_session(plan, estimate=estimate)
    wall = time.perf_counter() - t0
    assert result.ok, result.stop_reason
    return wall


#: the layers a simulated session's work is counted in (by the file a function is in)
LAYERS = (
    (
        "world (sensing elements, plate, bench)",
        (
            "drivers/mock/world",
            "drivers/mock/sensor_errors",
            "drivers/mock/base_motion",
            "drivers/mock/backlash",
            "common/plate",
        ),
    ),
    ("IMU emulators (registers, FIFO, I2C bus)", ("drivers/mock/fake_", "drivers/mock/imu_")),
    ("IMU drivers (+ smbus2)", ("drivers/imu/", "smbus2", "ctypes")),
    ("servo emulator (+ its serial port)", ("drivers/mock/servo_",)),
    ("servo driver (+ dynamixel_sdk)", ("drivers/turntable/", "dynamixel_sdk")),
    ("scheduler, timebase, timing", ("bench/", "recordings/timing")),
    ("recorder (CDR, MCAP, zstd)", ("recordings/", "mcap/", "zstandard")),
    ("live estimator", ("estimator/",)),
)


def call_counts(seconds: float = 30.0, cfg=None) -> None:
    """Function calls per simulated second of a session (cProfile), and each layer's
    share of the time, to show where a flat profile's time goes (the profiler's own
    per-call cost inflates the many-small-calls layers: shares, not speeds)."""
    import cProfile
    import pstats

    with tempfile.TemporaryDirectory() as d:
        pr = cProfile.Profile()
        pr.enable()
        _session(Path(d) / "calls.mcap", seconds, True, cfg)
        pr.disable()
    stats = pstats.Stats(pr).stats  # type: ignore[attr-defined]
    calls = dict.fromkeys([name for name, _ in LAYERS] + ["numpy, builtins, other"], 0)
    time_in = dict.fromkeys(calls, 0.0)
    for (path, _line, _fn), (_cc, nc, tt, _ct, _callers) in stats.items():
        layer = next(
            (name for name, keys in LAYERS if any(k in path for k in keys)),
            "numpy, builtins, other",
        )
        calls[layer] += nc
        time_in[layer] += tt
    counted = {  # transactions, each a fixed cost however few samples it carries
        "IMU drains": ("drivers/imu/base.py", "read_block"),
        "I2C transactions": ("drivers/mock/fake_i2c.py", "_combined"),
        "FIFO bursts (i2c_rdwr)": ("drivers/mock/fake_i2c.py", "i2c_rdwr"),
        "world evaluations": ("drivers/mock/world.py", "read"),
        "servo packets sent": ("drivers/mock/servo_port.py", "write"),
        "CRC16s (emulator)": ("drivers/mock/servo_protocol.py", "crc16"),
        "CRC16s (dynamixel_sdk)": ("protocol2_packet_handler.py", "updateCRC"),
        "MCAP messages": ("mcap/writer.py", "add_message"),
        "estimator steps": ("estimator/filter.py", "_step"),
    }
    per_s = {k: 0 for k in counted}
    for (path, _line, fn), (_cc, nc, *_rest) in stats.items():
        for k, (where, name) in counted.items():
            if fn == name and path.endswith(where):
                per_s[k] += nc
    total_n, total_t = sum(calls.values()), sum(time_in.values())
    print(
        f"  where a {seconds:g}-s simulated session's work goes (cProfile, live estimator on): "
        f"{total_n / seconds:,.0f} function calls per simulated second"
    )
    for name in calls:
        print(
            f"    {name:42s} {calls[name] / seconds:8,.0f} calls/s  "
            f"{100 * time_in[name] / total_t:4.0f} % of the time"
        )
    print(
        "    per simulated second: "
        + ", ".join(f"{v / seconds:,.0f} {k}" for k, v in per_s.items())
    )


def jitter(path: Path) -> dict[str, tuple[float, float, float]]:
    """Reconstructed sample times minus the simulator's true instants (us)."""
    rec = read_recording(path)
    out = {}
    for name, b in rec.imu.items():
        tr = rec.truth[name]
        keep = (tr.t_ns >= b.t_ns[0]) & (tr.t_ns <= b.t_ns[-1])
        t = tr.t_ns[keep]
        j = np.clip(np.searchsorted(b.t_ns, t), 1, b.n - 1)
        j = np.where(np.abs(b.t_ns[j] - t) <= np.abs(b.t_ns[j - 1] - t), j, j - 1)
        e = (b.t_ns[j] - t) * 1e-3
        late = e[t > t[0] + 10e9]
        out[name] = (float(np.mean(late)), float(np.std(late)), float(np.abs(e).max()))
    return out


def realtime_run(seconds: float, extra: tuple[str, ...] = ()) -> dict:
    """A --realtime simulated session (recording, live estimator) in a child process:
    its CPU share of one core (user + system over wall: the whole process, and the
    session alone, without Python's start-up), and the file's gaps, overflows,
    lateness and FIFO fill as `bench info --json` gives them."""
    import json

    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
        out = Path(d) / "rt.mcap"
        t0 = time.perf_counter()
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        cmd = [sys.executable, "-m", "bench", "run", "--sim", "--realtime"]
        cmd += ["--duration", str(seconds), "--out", str(out), "-q", *extra]
        subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        wall = time.perf_counter() - t0
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        info = subprocess.run(
            [sys.executable, "-m", "bench", "info", str(out), "--json"],
            check=True,
            env=env,
            capture_output=True,
            text=True,
        )
        s = json.loads(info.stdout)
        rec = read_recording(out, truth=False)
        end = rec.metadata["session_end"]
        s_cpu, s_wall = float(end["cpu_s"]), float(end["wall_s"])
    return {
        "cpu_pct": 100.0 * cpu / wall,
        "session_cpu_pct": 100.0 * s_cpu / s_wall,
        "wall_s": wall,
        "info": s,
    }


def realtime_figures(loop: float, seconds: float = 30.0) -> None:
    """The issue's figure: CPU share, gaps, overflows, p99 lateness, worst FIFO fill;
    at normal priority and with --rt (where this host permits it)."""
    target = 10.0 * loop / 1.3  # 10 % of one core where the loop takes 1.3 s
    for extra in ((), ("--rt",)):
        r = realtime_run(seconds, extra)
        info = r["info"]
        gaps = sum(v["gaps"] for v in info["imu"].values())
        over = sum(v["overflows"] for v in info["imu"].values())
        print(
            f"  --realtime {' '.join(extra)} two-IMU session with recording and live estimator, "
            f"{seconds:g} s: CPU {r['cpu_pct']:.1f} % of one core for the whole process "
            f"({r['session_cpu_pct']:.1f} % for the session itself, without Python's start-up);"
            f" target at this loop ({loop:.2f} s): {target:.1f} % (10 % where the loop takes "
            f"1.3 s); {gaps} gaps, {over} overflows"
        )
        for dev, t in info["timing"].items():
            fill = (
                f", worst FIFO fill {t['worst_fill']} of {t['capacity']} "
                f"({t['worst_fill_pct']:.0f} %)"
                if t.get("capacity")
                else ""
            )
            print(
                f"    {dev}: p99 lateness {t['late_p99_ms']:.2f} ms (max "
                f"{t['late_max_ms']:.1f})" + fill
            )


def main() -> None:
    from perf.__main__ import the_loop

    loop = the_loop()
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "ten.mcap"
        wall = _session(out, 600.0, estimate=False)
        print(
            f"  10-minute default session, full driver stack + recording: {wall:.1f} s wall"
            f" = {wall / loop:.0f} loops ({600 / wall:.0f}x real time; target: 20 loops with"
            f" the live estimator; the loop now {loop:.2f} s)"
        )
        wall_e = _session(Path(d) / "ten-est.mcap", 600.0, estimate=True)
        print(
            f"  ... with the live estimator as well: {wall_e:.1f} s wall = "
            f"{wall_e / loop:.0f} loops"
        )
        rec = read_recording(out)
        n_imu = sum(b.n for b in rec.imu.values())
        size = out.stat().st_size
        print(
            f"  file: {size / 1e6:.1f} MB for {n_imu} IMU samples "
            f"({size / n_imu:.1f} bytes per IMU sample, all channels incl. truth)"
        )
        # bytes per sample of the IMU channels alone: a file without truth or estimate
        from recordings.writer import SessionRecorder

        solo = Path(d) / "imu-only.mcap"
        w = SessionRecorder(solo)
        for b in rec.imu.values():
            for i in range(0, b.n, 25):  # 25 ms drains at 1 kHz, as sessions drain
                w.imu(b.take(i, i + 25))
        w.close("completed", 0)
        imu_bytes = solo.stat().st_size
        print(
            f"  IMU channels alone (25-sample blocks, zstd): {imu_bytes / n_imu:.1f} bytes per"
            " sample (raw: 14 bytes of counts + 8 of time + 4 of temperature)"
        )
        t0 = time.perf_counter()
        rec2 = read_recording(out)
        rt = time.perf_counter() - t0
        n2 = sum(b.n for b in rec2.imu.values())
        print(
            f"  reader: {n2 / rt:,.0f} IMU samples/s into numpy ({rt:.2f} s for the whole file,"
            f" {sum(rec2.message_counts.values()) / rt:,.0f} messages/s)"
        )
        for name, (mean, std, worst) in jitter(out).items():
            print(
                f"  sample times vs truth, {name}: mean {mean:+.1f} us, std {std:.1f} us "
                f"(after 10 s), worst {worst:.0f} us"
            )
    call_counts()
    from perf.__main__ import the_loop

    realtime_figures(the_loop())


if __name__ == "__main__":
    main()
