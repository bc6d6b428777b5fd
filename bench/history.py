"""The calibration history: every calibration written, per sensor, in one SQLite file.

Where: ``$MODBENCH_HISTORY``, else the bench file's ``[session] history``, else
``~/.local/share/modbench/calibrations.sqlite`` (``$XDG_DATA_HOME`` honoured). A
sensor is keyed by its ``serial`` (the bench file's ``[[imu]] serial``), else by
``name:<its [[imu]] name>``.

Several benches may write one store at once: the file is in WAL mode, every write
is one ``BEGIN IMMEDIATE`` transaction (SQLite's own file locks serialise them; a
writer waits up to ``BUSY_TIMEOUT_S`` for another), so a calibration is either
wholly in the store or not at all.

``bench history`` lists a sensor's calibrations over time with the change from the
previous one in sigmas (per triad, the largest over the resolved axes of both:
``(b - b_prev) / sqrt(sigma^2 + sigma_prev^2)``), and flags the latest as stale
(older than ``stale_days``) and any as out of family (a change beyond ``FAMILY_SIGMA``
combined sigmas: far beyond both).
"""

from __future__ import annotations

import json
import math
import os
import socket
import sqlite3
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

BUSY_TIMEOUT_S = 60.0
FAMILY_SIGMA = 5.0
SCHEMA_VERSION = 1

SCHEMA = """
CREATE TABLE IF NOT EXISTS calibrations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    created_utc TEXT NOT NULL,
    sensor_key TEXT NOT NULL,
    serial TEXT,
    name TEXT NOT NULL,
    role TEXT NOT NULL,
    chip TEXT,
    calibration_file TEXT,
    sessions TEXT NOT NULL,
    software TEXT,
    host TEXT,
    simulated INTEGER NOT NULL,
    data TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS by_sensor ON calibrations (sensor_key, created_utc);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


class HistoryError(ValueError):
    """The store cannot be opened or is not a modbench calibration history."""


def default_path(configured: str = "") -> Path:
    env = os.environ.get("MODBENCH_HISTORY")
    if env:
        return Path(env).expanduser()
    if configured:
        return Path(configured).expanduser()
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "modbench" / "calibrations.sqlite"


def sensor_key(serial: str | None, name: str, simulated: bool = False) -> str:
    """A sensor's key in the store: its serial, else ``name:<name>``; a simulated
    sensor's under ``sim:`` (a simulated "rotor" is not the real one of that name, and
    its calibrations must not be the previous ones of a real sensor's trend)."""
    key = serial if serial else f"name:{name}"
    return f"sim:{key}" if simulated else key


def connect(path: Path, *, create: bool = True) -> sqlite3.Connection:
    if not create and not path.exists():
        raise HistoryError(f"{path}: no calibration history yet (none written)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        con = sqlite3.connect(path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        con.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        _retry(lambda: con.execute("PRAGMA journal_mode = WAL"))
        _retry(lambda: con.executescript(SCHEMA))
        _retry(
            lambda: con.execute(
                "INSERT OR IGNORE INTO meta (key, value) VALUES ('schema', ?)",
                (str(SCHEMA_VERSION),),
            )
        )
    except sqlite3.DatabaseError as e:
        raise HistoryError(f"{path}: not a calibration history ({e})") from None
    except OSError as e:
        raise HistoryError(f"{path}: cannot be opened ({e.strerror or e})") from None
    return con


def _retry(fn, tries: int = 20):
    """SQLite answers 'locked' without waiting in a few cases (WAL set-up, schema
    changes): try again, briefly."""
    for k in range(tries):
        try:
            return fn()
        except sqlite3.OperationalError as e:
            if "locked" not in str(e) and "busy" not in str(e) or k == tries - 1:
                raise
            time.sleep(0.05 * (k + 1))
    return None


def _entry_data(s) -> dict[str, Any]:
    """What the history keeps of one sensor's result: per triad the applied bias, its
    sigma, the status per axis (SI)."""
    out: dict[str, Any] = {}
    for kind in ("accel", "gyro"):
        r = s.resolution(kind)
        out[kind] = {
            "bias": r.applied.tolist(),
            "sigma": r.sigma.tolist(),
            "status": list(r.status),
            "estimate": r.estimate.tolist(),
        }
    out["temperature_c"] = s.temperature_c
    return out


def record(
    path: Path,
    result,
    *,
    calibration_file: str | Path | None,
    simulated: bool,
    created_utc: str | None = None,
) -> list[int]:
    """One row per sensor of an EstimateResult, in one transaction; returns the ids."""
    from estimator.report import _software_version

    now = created_utc or datetime.now(UTC).isoformat(timespec="seconds")
    sessions = [p.strip() for p in result.session.split(",") if p.strip()]
    rows = [
        (
            now,
            sensor_key(s.serial, s.name or role, simulated),
            s.serial,
            s.name or role,
            role,
            s.chip,
            # absolute: a store shared by several benches and folders must say where
            str(Path(calibration_file).absolute()) if calibration_file is not None else None,
            json.dumps(sessions),
            f"modbench {_software_version()}",
            socket.gethostname(),
            int(simulated),
            json.dumps(_entry_data(s)),
        )
        for role, s in result.sensors.items()
    ]
    con = connect(path)
    try:

        def write() -> list[int]:
            con.execute("BEGIN IMMEDIATE")
            try:
                ids = []
                for row in rows:
                    cur = con.execute(
                        "INSERT INTO calibrations (created_utc, sensor_key, serial, name, role,"
                        " chip, calibration_file, sessions, software, host, simulated, data)"
                        " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        row,
                    )
                    ids.append(int(cur.lastrowid))
                con.execute("COMMIT")
                return ids
            except BaseException:
                con.execute("ROLLBACK")
                raise

        return _retry(write)
    finally:
        con.close()


@dataclass
class Entry:
    id: int
    created_utc: str
    key: str
    serial: str | None
    name: str
    role: str
    chip: str | None
    calibration_file: str | None
    sessions: list[str]
    simulated: bool
    data: dict[str, Any]
    #: per triad: the largest |change| from the previous entry in combined sigmas
    change_sigma: dict[str, float | None]
    out_of_family: bool = False

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "created_utc": self.created_utc,
            "serial": self.serial,
            "name": self.name,
            "role": self.role,
            "chip": self.chip,
            "calibration_file": self.calibration_file,
            "sessions": self.sessions,
            "simulated": self.simulated,
            "accel_bias_mps2": self.data["accel"]["bias"],
            "accel_bias_sigma_mps2": self.data["accel"]["sigma"],
            "accel_bias_status": self.data["accel"]["status"],
            "gyro_bias_rad_s": self.data["gyro"]["bias"],
            "gyro_bias_sigma_rad_s": self.data["gyro"]["sigma"],
            "gyro_bias_status": self.data["gyro"]["status"],
            "change_sigma": self.change_sigma,
            "out_of_family": self.out_of_family,
        }


def change_in_sigmas(prev: dict[str, Any], cur: dict[str, Any], kind: str) -> float | None:
    """The largest |change| over the axes both resolved, in combined sigmas."""
    a, b = prev[kind], cur[kind]
    zs = [
        abs(b["bias"][i] - a["bias"][i]) / math.hypot(b["sigma"][i], a["sigma"][i])
        for i in range(3)
        if a["status"][i] == b["status"][i] == "resolved"
        and math.hypot(b["sigma"][i], a["sigma"][i]) > 0
    ]
    return max(zs) if zs else None


def entries(path: Path, key: str | None = None, family_sigma: float = FAMILY_SIGMA) -> list[Entry]:
    """Every calibration (of one sensor: serial, or name), oldest first, with changes."""
    con = connect(path, create=False)
    try:
        q = (
            "SELECT id, created_utc, sensor_key, serial, name, role, chip, calibration_file,"
            " sessions, simulated, data FROM calibrations"
        )
        args: tuple = ()
        if key is not None:
            q += " WHERE sensor_key IN (?, ?, ?, ?) OR serial = ?"
            args = (key, f"name:{key}", f"sim:{key}", f"sim:name:{key}", key)
        rows = con.execute(q + " ORDER BY sensor_key, created_utc, id", args).fetchall()
    except sqlite3.DatabaseError as e:
        raise HistoryError(f"{path}: not a calibration history ({e})") from None
    finally:
        con.close()
    out: list[Entry] = []
    last: dict[str, Entry] = {}
    for r in rows:
        data = json.loads(r[10])
        prev = last.get(r[2])
        change = (
            {k: change_in_sigmas(prev.data, data, k) for k in ("accel", "gyro")}
            if prev is not None
            else {"accel": None, "gyro": None}
        )
        e = Entry(
            id=r[0],
            created_utc=r[1],
            key=r[2],
            serial=r[3],
            name=r[4],
            role=r[5],
            chip=r[6],
            calibration_file=r[7],
            sessions=json.loads(r[8]),
            simulated=bool(r[9]),
            data=data,
            change_sigma=change,
            out_of_family=any(v is not None and v > family_sigma for v in change.values()),
        )
        out.append(e)
        last[r[2]] = e
    return out


def stale(latest: Entry, stale_days: float, now: datetime | None = None) -> bool:
    now = now or datetime.now(UTC)
    try:
        t = datetime.fromisoformat(latest.created_utc)
    except ValueError:
        return True
    if t.tzinfo is None:
        t = t.replace(tzinfo=UTC)
    return (now - t).total_seconds() > stale_days * 86400


def integrity_ok(path: Path) -> bool:
    con = connect(path, create=False)
    try:
        return con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    finally:
        con.close()


def bias_text(e: Entry) -> str:
    """A short human line of an entry's biases (display units)."""
    from estimator.report import display_unit

    parts = []
    for kind in ("accel", "gyro"):
        b = np.array(e.data[kind]["bias"])
        sg = np.array(e.data[kind]["sigma"])
        scale, unit = display_unit(kind, float(np.max(np.abs(np.r_[b, sg]))))
        st = e.data[kind]["status"]
        cells = [
            f"{v / scale:.4g}+-{s / scale:.2g}" + ("" if k == "resolved" else "(prior)")
            for v, s, k in zip(b, sg, st, strict=True)
        ]
        parts.append(f"{kind} [{', '.join(cells)}] {unit}")
    return "; ".join(parts)
