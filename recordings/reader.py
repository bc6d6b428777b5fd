"""Reading a session back: numpy arrays per topic, and recovery of unfinished files.

The reader walks the file sequentially (``mcap.stream_reader``), which works on a
finished file and on one cut short by a crash alike: every record up to the last
complete chunk is recovered, and the recording says ``complete = False`` and why it
stopped. Sample blocks decode straight into numpy buffers (``recordings.cdr``).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from recordings.blocks import ImuSamples, TruthSamples, TurntableSamples, concat_imu
from recordings.schemas import (
    BASE_MOTION_BLOCK,
    ESTIMATE_BLOCK,
    IMU_BLOCK,
    TIMING_BLOCK,
    TOPIC_BASE_FORCE,
    TOPIC_BASE_RATE,
    TOPIC_COMMANDS,
    TOPIC_ESTIMATE,
    TOPIC_EVENTS,
    TOPIC_TILT,
    TOPIC_TURNTABLE,
    TRUTH_BLOCK,
    TURNTABLE_BLOCK,
)
from recordings.timing import TimingSamples


class NotARecordingError(ValueError):
    """The file is not an MCAP file (or not one this reader understands)."""


@dataclass
class EstimateTrack:
    t_ns: np.ndarray
    names: list[str]
    x: np.ndarray  # (n, k)
    sigma: np.ndarray  # (n, k)


@dataclass
class Recording:
    """Everything in one session file."""

    path: Path
    complete: bool = False  # the file was finished (footer present)
    error: str | None = None  # why reading stopped early, if it did
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    imu: dict[str, ImuSamples] = field(default_factory=dict)
    truth: dict[str, TruthSamples] = field(default_factory=dict)
    turntable: TurntableSamples | None = None
    #: a two-axis bench: the tilt servo's reads (``axis="tilt"``), else None
    tilt: TurntableSamples | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    commands: list[dict[str, Any]] = field(default_factory=list)
    estimates: dict[str, EstimateTrack] = field(default_factory=dict)  # by filter kind
    #: a moving base's live corrected motion: "specific_force"/"rate" -> t0_ns, t1_ns,
    #: value (n, 3), sigma (n, 3) (/base/specific_force, /base/rate)
    base_motion: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    #: per device (each IMU, "turntable"): the scheduler's drain/read timings, if recorded
    timing: dict[str, TimingSamples] = field(default_factory=dict)
    overflows: dict[str, int] = field(default_factory=dict)  # IMU blocks after an overflow
    message_counts: dict[str, int] = field(default_factory=dict)
    file_size: int = 0
    #: topics read without decoding: the last raw message of each (see iter_records)
    last_raw: dict[str, tuple[Schema | None, Channel, bytes]] = field(default_factory=dict)

    def meta_json(self, record: str, key: str, default: Any = None) -> Any:
        """A metadata value stored as JSON by the recorder."""
        v = self.metadata.get(record, {}).get(key)
        return default if v is None else json.loads(v)

    @property
    def stop_event(self) -> dict[str, Any] | None:
        return next((e for e in reversed(self.events) if e["kind"] == "stop"), None)


def _imu_block(name: str, d: dict[str, Any]) -> ImuSamples:
    return ImuSamples(
        name=name,
        t_ns=d["t_ns"],
        raw_accel=d["raw_accel"].reshape(-1, 3),
        raw_gyro=d["raw_gyro"].reshape(-1, 3),
        accel_lsb=d["accel_lsb"],
        gyro_lsb=d["gyro_lsb"],
        temperature=d["temperature"],
        drain_t_ns=d["drain_t_ns"],
        overflow=d["overflow"],
    )


def _truth_block(name: str, d: dict[str, Any]) -> TruthSamples:
    return TruthSamples(
        name=name,
        t_ns=d["t_ns"],
        specific_force=d["specific_force"].reshape(-1, 3),
        rate=d["rate"].reshape(-1, 3),
        accel_bias=d["accel_bias"].reshape(-1, 3),
        gyro_bias=d["gyro_bias"].reshape(-1, 3),
        temperature=d["temperature"],
        plate_angle=d["plate_angle"],
    )


def _turntable_block(d: dict[str, Any], axis: str = "spin") -> TurntableSamples:
    return TurntableSamples(**d, axis=axis)


def _concat_turntable(ds: list[dict[str, Any]], axis: str) -> TurntableSamples:
    return TurntableSamples(
        **{f: np.concatenate([d[f] for d in ds]) for f in _TT_FIELDS}, axis=axis
    )


_TT_FIELDS = tuple(f for f in TurntableSamples.__dataclass_fields__ if f != "axis")


def iter_records(
    path: str | Path, state: Recording, skip_prefixes: tuple[str, ...] = ()
) -> Iterator[tuple[str, Any]]:
    """Yield (topic, decoded payload) in file order; fills ``state``'s bookkeeping.

    Stops quietly at the first damaged or missing record, noting why in
    ``state.error``; ``state.complete`` is set when the footer is reached. Topics
    starting with one of ``skip_prefixes`` are counted but neither decoded nor
    yielded; the last raw message of each is kept in ``state.last_raw``.
    """
    p = Path(path)
    try:
        f = open(p, "rb")  # noqa: SIM115 - closed below
    except OSError as e:
        raise NotARecordingError(f"{p}: cannot open ({e.strerror})") from None
    state.file_size = p.stat().st_size
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    with f:
        head = f.read(8)
        if head != b"\x89MCAP0\r\n":
            raise NotARecordingError(f"{p}: not an MCAP file (no MCAP magic at the start)")
        f.seek(0)
        # chunk and data-section CRCs are checked: a damaged file stops at the damage
        reader = StreamReader(f, record_size_limit=1 << 30, validate_crcs=True)
        it = reader.records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                break
            except Exception as e:  # truncated or damaged: keep what came before
                state.error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
                break
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Metadata):
                state.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Footer):
                state.complete = True
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                if skip_prefixes and ch.topic.startswith(skip_prefixes):
                    state.message_counts[ch.topic] = state.message_counts.get(ch.topic, 0) + 1
                    state.last_raw[ch.topic] = (schemas.get(ch.schema_id), ch, rec.data)
                    continue
                try:
                    payload = _decode(ch, schemas.get(ch.schema_id), rec.data)
                except (ValueError, struct.error, UnicodeDecodeError) as e:
                    state.error = f"undecodable message on {ch.topic}: {e}"
                    break
                state.message_counts[ch.topic] = state.message_counts.get(ch.topic, 0) + 1
                yield ch.topic, payload


def _decode(ch: Channel, schema: Schema | None, data: bytes) -> Any:
    if ch.message_encoding == "json":
        return json.loads(data)
    name = schema.name if schema else ""
    for mdef in (
        IMU_BLOCK,
        TURNTABLE_BLOCK,
        TRUTH_BLOCK,
        ESTIMATE_BLOCK,
        TIMING_BLOCK,
        BASE_MOTION_BLOCK,
    ):
        if mdef.name == name:
            return mdef.decode(data)
    return data  # an unknown channel: raw bytes


def iter_blocks(
    path: str | Path, state: Recording | None = None, *, truth: bool = True
) -> Iterator[Any]:
    """The session's blocks in file order, rebuilt as the scheduler streamed them.

    Yields ImuSamples, TurntableSamples (the tilt servo's with ``axis="tilt"``),
    TruthSamples and event dicts; this is what
    replay feeds the same consumers (estimator, display) that ran live. With
    ``truth=False`` the truth channels are skipped (see :func:`last_truth`).
    """
    state = state if state is not None else Recording(Path(path))
    skip = () if truth else ("/truth/",)
    for topic, d in iter_records(path, state, skip):
        if topic.startswith("/imu/"):
            yield _imu_block(topic[5:], d)
        elif topic == TOPIC_TURNTABLE:
            yield _turntable_block(d)
        elif topic == TOPIC_TILT:
            yield _turntable_block(d, "tilt")
        elif topic.startswith("/truth/"):
            yield _truth_block(topic[7:], d)
        elif topic == TOPIC_EVENTS:
            yield d


def last_truth(state: Recording) -> dict[str, TruthSamples]:
    """The last truth block of each sensor, from a read that skipped the truth."""
    out = {}
    for topic, (schema, ch, data) in state.last_raw.items():
        if topic.startswith("/truth/"):
            out[topic[7:]] = _truth_block(topic[7:], _decode(ch, schema, data))
    return out


def read_recording(path: str | Path, *, truth: bool = True) -> Recording:
    """Read a whole session file into arrays (recovering what it can)."""
    rec = Recording(Path(path))
    imu: dict[str, list[ImuSamples]] = {}
    tru: dict[str, list[TruthSamples]] = {}
    tt: list[dict[str, Any]] = []
    tilt: list[dict[str, Any]] = []
    est: dict[str, list[dict[str, Any]]] = {}
    base: dict[str, list[dict[str, Any]]] = {}
    timing: dict[str, list[dict[str, Any]]] = {}
    for topic, d in iter_records(path, rec):
        if topic.startswith("/imu/"):
            imu.setdefault(topic[5:], []).append(_imu_block(topic[5:], d))
            rec.overflows[topic[5:]] = rec.overflows.get(topic[5:], 0) + bool(d["overflow"])
        elif topic == TOPIC_TURNTABLE:
            tt.append(d)
        elif topic == TOPIC_TILT:
            tilt.append(d)
        elif topic.startswith("/truth/"):
            if truth:
                tru.setdefault(topic[7:], []).append(_truth_block(topic[7:], d))
        elif topic == TOPIC_EVENTS:
            rec.events.append(d)
        elif topic == TOPIC_COMMANDS:
            rec.commands.append(d)
        elif topic.startswith(TOPIC_ESTIMATE + "/"):
            est.setdefault(topic[len(TOPIC_ESTIMATE) + 1 :], []).append(d)
        elif topic in (TOPIC_BASE_FORCE, TOPIC_BASE_RATE):
            base.setdefault(topic.rsplit("/", 1)[1], []).append(d)
        elif topic.startswith("/timing/"):
            timing.setdefault(d["device"], []).append(d)
    rec.imu = {k: concat_imu(v) for k, v in imu.items()}
    rec.timing = {
        k: TimingSamples(
            device=k,
            t_ns=np.concatenate([d["t_ns"] for d in ds]),
            late_ns=np.concatenate([d["late_ns"] for d in ds]),
            fill=np.concatenate([d["fill"] for d in ds]),
            capacity=int(ds[-1]["capacity"]),
        )
        for k, ds in timing.items()
    }
    for k, v in tru.items():
        fields: dict[str, Any] = {}
        for f in TruthSamples.__dataclass_fields__:
            parts = [getattr(b, f) for b in v] if f != "name" else []
            if parts and all(p is not None for p in parts):  # (optional fields: None)
                fields[f] = np.concatenate(parts)
        rec.truth[k] = TruthSamples(name=k, **fields)
    if tt:
        rec.turntable = _concat_turntable(tt, "spin")
    if tilt:
        rec.tilt = _concat_turntable(tilt, "tilt")
    for kind, ds in est.items():
        names = ds[0]["state_names"].split(",")
        k = len(names)
        rec.estimates[kind] = EstimateTrack(
            t_ns=np.concatenate([d["t_ns"] for d in ds]),
            names=names,
            x=np.concatenate([d["x"] for d in ds]).reshape(-1, k),
            sigma=np.concatenate([d["sigma"] for d in ds]).reshape(-1, k),
        )
    for kind, ds in base.items():
        rec.base_motion[kind] = {
            "t0_ns": np.concatenate([d["t0_ns"] for d in ds]),
            "t1_ns": np.concatenate([d["t1_ns"] for d in ds]),
            "value": np.concatenate([d["value"] for d in ds]).reshape(-1, 3),
            "sigma": np.concatenate([d["sigma"] for d in ds]).reshape(-1, 3),
        }
    return rec
