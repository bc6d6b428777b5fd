"""The calibration as a product, on the command line: `bench apply`, `bench export`.

Errors in what was asked end in one line and exit code 2 (see ``bench.user_errors``).
"""

from __future__ import annotations

from pathlib import Path

import click


def _user_error(msg: str) -> click.ClickException:
    from bench.user_errors import UserError

    return UserError(msg)


@click.command("apply")
@click.argument("calibration", type=click.Path(path_type=Path))
@click.argument("recording", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="output file")
@click.option("--csv", "as_csv", is_flag=True, help="write CSV instead of MCAP")
@click.option(
    "--frame",
    type=click.Choice(["sensor", "bench"]),
    default="sensor",
    help="the sensor's nominal axes (default) or the bench's frame (plate/base)",
)
@click.option("--force", is_flag=True, help="replace an existing output")
def apply_cmd(calibration: Path, recording: Path, out: Path, as_csv, frame, force) -> None:
    """Correct every IMU sample of RECORDING with CALIBRATION (docs/calibration.md).

    Writes an MCAP of /corrected/<name> channels (SI units), or with --csv one
    CSV line per sample.
    """
    from bench.apply import apply_calibration
    from bench.user_errors import check_writable_file

    check_writable_file(out, force, "--out", not_one_of=[calibration, recording])
    res = apply_calibration(calibration, recording, out, csv=as_csv, frame=frame, force=force)
    per = ", ".join(f"{n} {k} samples ([{res.matched[n]}])" for n, k in res.samples.items())
    click.echo(f"wrote {res.out}: {per or 'no samples'} ({frame} frame)")
    if not res.complete:
        click.echo(f"note: {recording} was not finished; what it holds was corrected", err=True)


@click.command("export")
@click.argument("source", type=click.Path(path_type=Path))
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["kalibr", "openvins", "imucal"]),
    help="from a calibration file: Kalibr imu.yaml, OpenVINS kalibr_imu_chain.yaml, imucal JSON",
)
@click.option("--ros2", is_flag=True, help="from a recording: sensor_msgs/msg/Imu per sample")
@click.option(
    "--sensor", help="which sensor of the calibration (role, name or serial; default rotor)"
)
@click.option("--topic", help="the rostopic the Kalibr/OpenVINS file names")
@click.option(
    "--calibration",
    type=click.Path(path_type=Path),
    help="with --ros2: correct the samples with this calibration",
)
@click.option(
    "--noise",
    type=click.Path(path_type=Path),
    help="measured noise figures: a `bench noise --json` file (else the calibration's or "
    "the datasheet's)",
)
@click.option("--out", type=click.Path(path_type=Path), help="output file (default: printed)")
@click.option("--force", is_flag=True, help="replace an existing output")
def export_cmd(source: Path, fmt, ros2, sensor, topic, calibration, noise, out, force) -> None:
    """Export a calibration (SOURCE a calibration TOML, --format ...) or a recording
    (SOURCE an .mcap, --ros2 --out FILE.mcap) for other tools.

    Noise figures come from the calibration's noise table where present, else the
    chip's datasheet; the file says which.
    """
    from bench.export import export_calibration, export_ros2, write_atomically
    from bench.user_errors import check_writable_file

    if ros2 == (fmt is not None):
        raise _user_error("give --format FORMAT (a calibration file) or --ros2 (a recording)")
    if ros2:
        if out is None:
            raise _user_error("--ros2 needs --out FILE.mcap")
        if sensor or topic:
            raise _user_error("--sensor and --topic go with --format; --ros2 exports every IMU")
        inputs = [source] + [p for p in (calibration, noise) if p is not None]
        check_writable_file(out, force, "--out", not_one_of=inputs)
        res = export_ros2(source, out, calibration=calibration, force=force, noise=noise)
        for name, n in res.messages.items():
            click.echo(
                f"{res.topics[name]}: {n} sensor_msgs/msg/Imu messages "
                f"({'corrected' if res.corrected else 'as recorded'}; covariances: "
                f"{res.noise_source[name]})"
            )
        click.echo(f"wrote {res.out}")
        return
    if calibration is not None:
        raise _user_error("--calibration goes with --ros2")
    if out is not None:
        check_writable_file(out, force, "--out", not_one_of=[source, *([noise] if noise else [])])
    text, s = export_calibration(source, fmt, sensor=sensor, topic=topic, noise=noise)
    if out is None:
        click.echo(text, nl=False)
        return
    write_atomically(out, text)
    click.echo(f"wrote {out} ({fmt}, {s.name}{', serial ' + s.serial if s.serial else ''})")


@click.command("report")
@click.argument("files", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--out", type=click.Path(path_type=Path), help="the HTML file (default: beside the first)"
)
@click.option(
    "--spec", type=click.Path(path_type=Path), help="a tolerance file: pass/fail per sensor"
)
@click.option("--force", is_flag=True, help="replace an existing report")
@click.option("--quiet", "-q", is_flag=True, help="no progress line")
def report_cmd(files, out, spec, force, quiet) -> None:
    """One self-contained HTML report of a calibration's recordings (FILES of the same
    sensors, estimated together as `bench replay` does): facts, pass/fail, the
    result, the observability in words, and the figures."""
    from bench.progress import Progress
    from bench.report_html import ReportError, make_report
    from bench.user_errors import check_writable_file

    paths = [Path(f) for f in files]
    if out is None:
        out = paths[0].with_suffix(".html")
    check_writable_file(out, force, "--out", not_one_of=[*paths, *([spec] if spec else [])])
    prog = Progress("report", quiet=quiet)
    try:
        rep = make_report(paths, out, spec_path=spec, force=force, progress=prog)
    except ReportError as e:
        raise _user_error(str(e)) from None
    finally:
        prog.done()
    failed = sorted({c.sensor for c in rep.checks if not c.ok})
    click.echo(f"wrote {rep.out} ({len(rep.figures)} figures)")
    for why in rep.skipped:
        click.echo(f"note: figure of {why}", err=True)
    if rep.checks:
        click.echo(
            "pass/fail: " + ("FAIL " + ", ".join(failed) if failed else "every sensor passes")
        )


@click.command("history")
@click.argument("sensor", required=False)
@click.option("--json", "as_json", is_flag=True, help="machine-readable output (SI units)")
@click.option("--db", type=click.Path(path_type=Path), help="the store (default: see below)")
@click.option(
    "--config", type=click.Path(path_type=Path), help="a bench file: its [session] history"
)
@click.option(
    "--stale-days",
    type=click.FloatRange(min=0.01),
    help="stale after (default 180, or the config's)",
)
@click.option(
    "--family-sigma",
    type=click.FloatRange(min=0.1),
    default=5.0,
    show_default=True,
    help="out of family: a change beyond this many combined sigmas",
)
def history_cmd(sensor, as_json, db, config, stale_days, family_sigma) -> None:
    """A sensor's calibrations over time (SENSOR: a serial, or an [[imu]] name; none:
    every sensor), the change between them in sigmas, and flags: stale (the latest older
    than --stale-days), out of family (a change far beyond both sigmas).

    The store: --db, else $MODBENCH_HISTORY, else the bench file's [session] history,
    else ~/.local/share/modbench/calibrations.sqlite.
    """
    import json

    from bench.history import HistoryError, bias_text, default_path, entries, stale
    from common.config import load_config

    configured, days = "", 180.0
    if config is not None:
        cfg = load_config(config)
        configured, days = cfg.session.history, cfg.session.stale_days
    days = stale_days if stale_days is not None else days
    path = db if db is not None else default_path(configured)
    try:
        es = entries(path, sensor, family_sigma)
    except HistoryError as e:
        raise _user_error(str(e)) from None
    if sensor is not None and not es:
        raise _user_error(f"{path}: no calibration of sensor {sensor!r} in the history")
    keys: dict[str, list] = {}
    for e in es:
        keys.setdefault(e.key, []).append(e)
    if as_json:
        out = {
            "store": str(path),
            "stale_days": days,
            "family_sigma": family_sigma,
            "sensors": {
                k: {"stale": stale(v[-1], days), "calibrations": [e.to_json() for e in v]}
                for k, v in keys.items()
            },
        }
        click.echo(json.dumps(out, indent=2))
        return
    click.echo(f"{path}: {len(es)} calibrations of {len(keys)} sensors")
    for k, v in keys.items():
        flag = f"  STALE: the latest is older than {days:g} days" if stale(v[-1], days) else ""
        click.echo(f"\n{k} ({v[-1].role}, {v[-1].chip}){flag}")
        for e in v:
            ch = ", ".join(
                f"{kind} {'-' if z is None else f'{z:.1f}'}" for kind, z in e.change_sigma.items()
            )
            mark = "  OUT OF FAMILY" if e.out_of_family else ""
            sim = " (sim)" if e.simulated else ""
            click.echo(f"  {e.created_utc}{sim} {e.calibration_file or ''}{mark}")
            click.echo(f"    change in sigmas: {ch}; {bias_text(e)}")
