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
