"""The calibration as a product, on the command line: `bench apply`, `bench export`.

Errors in what was asked end in one line and exit code 2 (see ``bench.cli``).
"""

from __future__ import annotations

from pathlib import Path

import click


def _user_error(msg: str) -> click.ClickException:
    from bench.cli import UserError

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
    from bench.cli import check_writable_file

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
@click.option("--out", type=click.Path(path_type=Path), help="output file (default: printed)")
@click.option("--force", is_flag=True, help="replace an existing output")
def export_cmd(source: Path, fmt, ros2, sensor, topic, calibration, out, force) -> None:
    """Export a calibration (SOURCE a calibration TOML, --format ...) or a recording
    (SOURCE an .mcap, --ros2 --out FILE.mcap) for other tools.

    Noise figures come from the calibration's noise table where present, else the
    chip's datasheet; the file says which.
    """
    from bench.cli import check_writable_file
    from bench.export import export_calibration, export_ros2, write_atomically

    if ros2 == (fmt is not None):
        raise _user_error("give --format FORMAT (a calibration file) or --ros2 (a recording)")
    if ros2:
        if out is None:
            raise _user_error("--ros2 needs --out FILE.mcap")
        if sensor or topic:
            raise _user_error("--sensor and --topic go with --format; --ros2 exports every IMU")
        inputs = [source] + ([calibration] if calibration is not None else [])
        check_writable_file(out, force, "--out", not_one_of=inputs)
        res = export_ros2(source, out, calibration=calibration, force=force)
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
        check_writable_file(out, force, "--out", not_one_of=[source])
    text, s = export_calibration(source, fmt, sensor=sensor, topic=topic)
    if out is None:
        click.echo(text, nl=False)
        return
    write_atomically(out, text)
    click.echo(f"wrote {out} ({fmt}, {s.name}{', serial ' + s.serial if s.serial else ''})")
