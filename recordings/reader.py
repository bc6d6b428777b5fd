"""Reading a session back: numpy arrays per topic, and recovery of unfinished files.

The reader walks the file sequentially (``mcap.stream_reader``), which works on a
finished file and on one cut short by a crash alike: every record up to the last
complete chunk is recovered, and the recording says ``complete = False`` and why it
stopped. Chunks are taken apart here (``_chunk_records``: their CRC checked, each
message framed with one ``struct`` call), since mcap's per-field stream reads cost
most of a replay; sample blocks decode straight into numpy buffers (``recordings.cdr``).
"""

from __future__ import annotations

import json
import os
import stat
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO as _BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader, get_chunk_data_stream

from recordings.blocks import ImuSamples, TruthSamples, TurntableSamples, concat_imu
from recordings.schemas import (
    BASE_MOTION_BLOCK,
    COMMAND_SCHEMA,
    ESTIMATE_BLOCK,
    EVENT_SCHEMA,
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

MCAP_MAGIC = b"\x89MCAP0\r\n"


class NotARecordingError(ValueError):
    """The file is not an MCAP file (or not one this reader understands)."""


class DamagedChunkError(ValueError):
    """A chunk read whole whose records do not frame (a length that runs past the
    chunk's end): damage, not a file cut short (only chunks written without a CRC get
    this far; a CRC catches it first)."""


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
    #: where and what the first damage is (reading stopped there), None if none found
    damage: str | None = None
    #: channels not modbench's own, skipped: topic -> what they are
    foreign: dict[str, str] = field(default_factory=dict)
    library: str = ""  # the writer the file's header names
    footer: Footer | None = None
    summary_message_count: int | None = None  # the summary's Statistics, if any
    messages_read: int = 0

    def meta_json(self, record: str, key: str, default: Any = None) -> Any:
        """A metadata value stored as JSON by the recorder (NotARecordingError if not)."""
        v = self.metadata.get(record, {}).get(key)
        if v is None:
            return default
        try:
            return json.loads(v)
        except (ValueError, RecursionError):
            raise NotARecordingError(
                f"{self.path}: metadata {record}.{key} is not JSON: {v[:60]!r}"
            ) from None

    @property
    def stop_event(self) -> dict[str, Any] | None:
        return next((e for e in reversed(self.events) if e["kind"] == "stop"), None)


def _imu_block(name: str, d: dict[str, Any]) -> ImuSamples:
    t, ra, rg, temp = d["t_ns"], d["raw_accel"], d["raw_gyro"], d["temperature"]
    n = t.shape[0]  # (decoded sequences are 1-d arrays: only their sizes can be wrong)
    if ra.size != 3 * n or rg.size != 3 * n or temp.size != n:
        ra, rg, temp = _n3(d, "raw_accel", n), _n3(d, "raw_gyro", n), _n1(d, "temperature", n)
    return ImuSamples(
        name=name,
        t_ns=t,
        raw_accel=ra.reshape(-1, 3),
        raw_gyro=rg.reshape(-1, 3),
        accel_lsb=d["accel_lsb"],
        gyro_lsb=d["gyro_lsb"],
        temperature=temp,
        drain_t_ns=d["drain_t_ns"],
        overflow=d["overflow"],
    )


def _truth_block(name: str, d: dict[str, Any]) -> TruthSamples:
    n = _rows(d, "t_ns")
    return TruthSamples(
        name=name,
        t_ns=d["t_ns"],
        specific_force=_n3(d, "specific_force", n),
        rate=_n3(d, "rate", n),
        accel_bias=_n3(d, "accel_bias", n),
        gyro_bias=_n3(d, "gyro_bias", n),
        temperature=_n1(d, "temperature", n),
        plate_angle=_n1(d, "plate_angle", n),
    )


def _turntable_block(d: dict[str, Any], axis: str = "spin") -> TurntableSamples:
    n = d["t_ns"].shape[0]
    for f in _TT_FIELDS:
        if d[f].size != n:
            _n1(d, f, n)  # (raises, naming the field)
    return TurntableSamples(**d, axis=axis)


def _rows(d: dict[str, Any], key: str) -> int:
    return int(np.asarray(d[key]).shape[0])


def _n3(d: dict[str, Any], key: str, n: int) -> np.ndarray:
    a = np.asarray(d[key])
    if a.ndim != 1 or a.size != 3 * n:
        raise ValueError(f"{key}: {a.size} values for {n} samples (expected n x 3)")
    return a.reshape(-1, 3)


def _n1(d: dict[str, Any], key: str, n: int) -> np.ndarray:
    a = np.asarray(d[key])
    if a.ndim != 1 or a.size != n:
        raise ValueError(f"{key}: {a.size} values for {n} samples")
    return a


def _concat_turntable(ds: list[dict[str, Any]], axis: str) -> TurntableSamples:
    return TurntableSamples(
        **{f: np.concatenate([d[f] for d in ds]) for f in _TT_FIELDS}, axis=axis
    )


_TT_FIELDS = tuple(f for f in TurntableSamples.__dataclass_fields__ if f != "axis")

#: what modbench writes on each kind of topic: (message encoding, schema name)
_OURS_CDR = {
    m.name: m
    for m in (
        IMU_BLOCK,
        TURNTABLE_BLOCK,
        TRUTH_BLOCK,
        ESTIMATE_BLOCK,
        TIMING_BLOCK,
        BASE_MOTION_BLOCK,
    )
}
_OURS_JSON = {TOPIC_EVENTS: EVENT_SCHEMA["title"], TOPIC_COMMANDS: COMMAND_SCHEMA["title"]}


def _expected_schema(topic: str) -> tuple[str, str] | None:
    """(encoding, schema name) modbench writes on ``topic``; None: not a modbench topic."""
    if topic in _OURS_JSON:
        return "json", _OURS_JSON[topic]
    if topic.startswith("/imu/") and len(topic) > 5:
        return "cdr", IMU_BLOCK.name
    if topic.startswith("/truth/") and len(topic) > 7:
        return "cdr", TRUTH_BLOCK.name
    if topic in (TOPIC_TURNTABLE, TOPIC_TILT):
        return "cdr", TURNTABLE_BLOCK.name
    if topic.startswith(TOPIC_ESTIMATE + "/"):
        return "cdr", ESTIMATE_BLOCK.name
    if topic.startswith("/timing/") and len(topic) > 8:
        return "cdr", TIMING_BLOCK.name
    if topic in (TOPIC_BASE_FORCE, TOPIC_BASE_RATE):
        return "cdr", BASE_MOTION_BLOCK.name
    return None


def _foreign(ch: Channel, schema: Schema | None) -> str | None:
    """Why a channel on one of modbench's topics is not modbench's own (then it is
    skipped, never decoded); None: it is, or it is another topic (passed on raw)."""
    want = _expected_schema(ch.topic)
    have = (ch.message_encoding, schema.name if schema is not None else "")
    if want is None:
        return None
    if have != want:
        return f"{have[1] or 'no schema'} ({have[0]}), not modbench's {want[1]} ({want[0]})"
    if want[0] == "cdr" and schema is not None and schema.data != _OURS_CDR[want[1]].text.encode():
        return f"{want[1]} with a different definition than modbench's"
    return None


class _Tell:
    """A read-only file wrapper that knows how far it has been read (damage offsets)."""

    def __init__(self, f: Any) -> None:
        self.f = f
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        b = self.f.read(n)
        self.pos += len(b)
        return b

    def readinto(self, buf: Any) -> int:
        n = self.f.readinto(buf)
        self.pos += n or 0
        return n

    def seekable(self) -> bool:
        return False

    def readable(self) -> bool:
        return True

    def __getattr__(self, name: str) -> Any:
        return getattr(self.f, name)


class _Reader(StreamReader):
    """The stream reader, chunks left whole (``_chunk_records`` takes them apart) and
    message indexes skipped unparsed (the walk does not use them; they are a record
    per channel and chunk, an entry per message: a tenth of a replay's time)."""

    def _read_record(self, opcode: int, length: int) -> Any:
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)
            return None
        return super()._read_record(opcode, length)


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _chunk_records(chunk: Chunk) -> list[Any]:
    """The records of one chunk, as ``mcap.stream_reader.breakup_chunk`` gives them (its
    CRC checked first), messages framed with one ``struct`` call each instead of a
    stream read per field: the same records, several times faster."""
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(size)  # (the decompressed bytes it wraps)
    records: list[Any] = []
    pos = 0
    head = _MESSAGE_HEAD.unpack_from
    while pos < size:
        if pos + 9 > size:
            raise DamagedChunkError(
                f"chunk record framing: {size - pos} bytes at offset {pos} of the chunk's "
                f"{size}, too few for a record's opcode and length"
            )
        opcode = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        body = pos + 9
        end = body + length
        if end > size:
            raise DamagedChunkError(
                f"chunk record framing: a record of {length} bytes (opcode 0x{opcode:02x}) at "
                f"offset {pos} runs past the chunk's end ({size} bytes)"
            )
        if opcode == Opcode.MESSAGE:
            if length < 22:
                raise DamagedChunkError(
                    f"chunk record framing: a message record of {length} bytes (at least "
                    f"22) at offset {pos}"
                )
            ch, seq, log_t, pub_t = head(data, body)
            records.append(
                Message(
                    channel_id=ch,
                    log_time=log_t,
                    data=data[body + 22 : end],
                    publish_time=pub_t,
                    sequence=seq,
                )
            )
        elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
            sub = ReadDataStream(_BytesIO(data[body:end]))
            records.append((Channel if opcode == Opcode.CHANNEL else Schema).read(sub))
        pos = end  # (other record types in a chunk are skipped, as mcap skips them)
    return records


def _records(reader: _Reader) -> Iterator[Any]:
    """Every record in file order, each chunk's taken apart (``_chunk_records``)."""
    for rec in reader.records:
        if isinstance(rec, Chunk):
            yield from _chunk_records(rec)
        else:
            yield rec


def iter_records(
    path: str | Path, state: Recording, skip_prefixes: tuple[str, ...] = ()
) -> Iterator[tuple[str, Any]]:
    """Yield (topic, block) in file order; fills ``state``'s bookkeeping.

    A block is what the session streamed: ImuSamples, TurntableSamples,
    TruthSamples, or the decoded dict of an event, command or estimate.

    Reading stops at the first damage, so what was yielded is the clean prefix, and
    ``state.damage`` says where and what (``state.error`` too); a file merely cut
    short (a crash) has ``complete = False`` and no damage. Damage is: a chunk or
    data-section CRC that does not match, a record that cannot be parsed, a block
    that does not decode, a modbench file's message sequence that skips, repeats or
    goes back on a channel (a chunk lost, duplicated or out of order), a summary
    whose CRC or message count does not match, a missing trailing magic. A channel on
    one of modbench's topics with another schema (another tool's ``/imu/...``) is
    counted and named in ``state.foreign``, never decoded; other topics are passed
    on as raw bytes. Topics starting with one of ``skip_prefixes`` are counted but
    neither decoded nor yielded; the last raw message of each is kept in
    ``state.last_raw``.
    """
    p = Path(path)
    try:
        f = open(p, "rb")  # noqa: SIM115 - closed below
        state.file_size = os.fstat(f.fileno()).st_size
    except (OSError, ValueError) as e:
        why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise NotARecordingError(f"{p}: cannot open ({why})") from None
    with f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            raise NotARecordingError(f"{p}: not a regular file (a recording is an .mcap file)")
        head = f.read(8)
        if head != MCAP_MAGIC:
            raise NotARecordingError(f"{p}: not an MCAP file (no MCAP magic at the start)")
        f.seek(0)
        yield from _walk(p, _Tell(f), state, skip_prefixes)
    if state.complete and state.damage is None:
        _check_summary(p, state)


def _walk(
    p: Path, f: _Tell, state: Recording, skip_prefixes: tuple[str, ...]
) -> Iterator[tuple[str, Any]]:
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    foreign_ids: set[int] = set()
    #: per channel, what its messages get: 0 counted only (foreign), 1 kept raw as the
    #: last (skipped prefixes), 2 passed on raw (other topics), 3 decoded
    route: dict[int, int] = {}
    next_seq: dict[int, int] = {}
    data_end = False
    ours = False  # written by modbench: its sequence numbers count 0, 1, 2, ... per channel
    n_messages = 0
    state_names: dict[str, str] = {}  # per estimate topic, its first block's
    # chunk and data-section CRCs are checked: a damaged file stops at the damage
    reader = _Reader(f, record_size_limit=1 << 30, validate_crcs=True, emit_chunks=True)
    it = _records(reader)
    counts = state.message_counts

    def damaged(what: str) -> None:
        state.damage = f"damaged at byte {f.pos} (message {n_messages}): {what}"
        state.error = state.damage
        state.complete = False

    while True:
        try:
            rec = next(it)
        except StopIteration:
            break
        except Exception as e:  # cut short, a CRC mismatch, a record that does not parse
            if state.complete:  # (after the footer: only the trailing magic is left)
                damaged("the trailing magic after the footer is missing, cut or changed")
            elif isinstance(e, EndOfFile):  # a crash mid-write (or a damaged length)
                state.error = f"the file ends at byte {state.file_size} inside a record"
            else:
                damaged(f"{type(e).__name__}: {e}" if str(e) else type(e).__name__)
            break
        if isinstance(rec, Message):  # (nearly every record: tested first)
            ch = channels.get(rec.channel_id)
            if ch is None:
                if ours:
                    damaged(f"a message on channel {rec.channel_id}, which was never declared")
                    break
                continue
            if ours:
                want = next_seq.get(rec.channel_id, 0)
                if rec.sequence > want and _salvage_stop(ch, rec.data):
                    # a recording whose disk failed, cut back to its last good chunk by
                    # the recorder, which then appended its stop record: not damage
                    state.error = (
                        f"the recording failed while being written: {ch.topic} messages "
                        f"{want} to {rec.sequence - 1} were lost (the stop record says why)"
                    )
                elif rec.sequence != want:
                    kind = "repeats" if rec.sequence < want else "skips"
                    damaged(
                        f"{ch.topic}: message sequence {rec.sequence} where {want} was next "
                        f"(it {kind}: a chunk is missing, repeated or out of order)"
                    )
                    break
                next_seq[rec.channel_id] = rec.sequence + 1
            n_messages += 1
            topic = ch.topic
            counts[topic] = counts.get(topic, 0) + 1
            how = route.get(rec.channel_id)
            if how is None:
                how = route[rec.channel_id] = (
                    0
                    if rec.channel_id in foreign_ids
                    else 1
                    if skip_prefixes and topic.startswith(skip_prefixes)
                    else 2
                    if _expected_schema(topic) is None
                    else 3
                )
            if how == 0:
                continue
            if how == 1:
                state.last_raw[topic] = (schemas.get(ch.schema_id), ch, rec.data)
                continue
            if how == 2:  # another topic: its raw bytes
                yield topic, rec.data
                continue
            try:
                block = _block(ch, rec.data)
                if topic.startswith(TOPIC_ESTIMATE + "/"):  # one state vector per track
                    first = state_names.setdefault(topic, block["state_names"])
                    if block["state_names"] != first:
                        k0, k1 = first.count(",") + 1, block["state_names"].count(",") + 1
                        raise ValueError(
                            f"its state names change from the track's first ({k0} names, then {k1})"
                        )
            except Exception as e:  # any decode failure of a block is damage, named
                damaged(f"{ch.topic}: the block does not decode ({type(e).__name__}: {e})")
                state.message_counts[ch.topic] -= 1
                break
            yield ch.topic, block
        elif isinstance(rec, Header):
            ours = rec.library.startswith("modbench")
            state.library = rec.library
        elif isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
            route.pop(rec.id, None)  # (a channel declared again: routed again)
            why = _foreign(rec, schemas.get(rec.schema_id))
            if why is not None:
                foreign_ids.add(rec.id)
                state.foreign[rec.topic] = why
        elif isinstance(rec, Metadata):
            state.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Statistics):
            state.summary_message_count = rec.message_count
        elif isinstance(rec, DataEnd):
            data_end = True
        elif isinstance(rec, Footer):
            if ours and not data_end:  # modbench ends its data section before the footer
                damaged("a footer inside the data section (a record's opcode changed?)")
                break
            state.complete = True
            state.footer = rec
    state.messages_read = n_messages


def _salvage_stop(ch: Channel, data: bytes) -> bool:
    """The stop event ``SessionRecorder`` appends after cutting a failed file back."""
    if ch.topic != TOPIC_EVENTS:
        return False
    try:
        d = json.loads(data)
    except ValueError:
        return False
    return (
        isinstance(d, dict)
        and d.get("kind") == "stop"
        and isinstance(d.get("data"), dict)
        and "recording_failed" in d["data"]
    )


def _block(ch: Channel, data: bytes) -> Any:
    """A modbench channel's message as the block the session streamed."""
    topic = ch.topic
    if ch.message_encoding == "json":
        d = json.loads(data)
        if not isinstance(d, dict) or not isinstance(d.get("kind"), str):
            raise ValueError(f"expected a JSON object with a kind, found {str(d)[:60]!r}")
        if not isinstance(d.get("t_ns"), int) or isinstance(d.get("t_ns"), bool):
            raise ValueError("t_ns is not an integer")
        if topic == TOPIC_EVENTS and not isinstance(d.get("message"), str):
            raise ValueError("an event without a message")
        return d
    if topic.startswith("/imu/"):
        return _imu_block(topic[5:], IMU_BLOCK.decode(data))
    if topic == TOPIC_TURNTABLE:
        return _turntable_block(TURNTABLE_BLOCK.decode(data))
    if topic == TOPIC_TILT:
        return _turntable_block(TURNTABLE_BLOCK.decode(data), "tilt")
    if topic.startswith("/truth/"):
        return _truth_block(topic[7:], TRUTH_BLOCK.decode(data))
    if topic in (TOPIC_BASE_FORCE, TOPIC_BASE_RATE):
        d = BASE_MOTION_BLOCK.decode(data)
        n = _rows(d, "t0_ns")
        _n1(d, "t1_ns", n)
        _n3(d, "value", n)
        _n3(d, "sigma", n)
        return d
    if topic.startswith("/timing/"):
        d = TIMING_BLOCK.decode(data)
        n = _rows(d, "t_ns")
        _n1(d, "late_ns", n)
        _n1(d, "fill", n)
        return d
    d = ESTIMATE_BLOCK.decode(data)
    k = len(str(d["state_names"]).split(","))
    n = _rows(d, "t_ns")
    for key in ("x", "sigma"):
        if np.asarray(d[key]).size != n * k:
            raise ValueError(f"{key}: not {n} x {k}")
    return d


def _check_summary(p: Path, state: Recording) -> None:
    """A finished file's summary: its CRC (the stream reader does not check it) and its
    message count against what was read."""
    footer = state.footer
    if footer is None:
        return
    if footer.summary_crc != 0 and footer.summary_start:
        # the CRC covers the summary section through the footer's summary_offset_start
        end = state.file_size - len(MCAP_MAGIC) - 4
        try:
            with open(p, "rb") as f:
                f.seek(footer.summary_start)
                data = f.read(max(0, end - footer.summary_start))
        except OSError as e:
            data = b""
            state.error = f"cannot read the summary ({e.strerror})"
        if zlib.crc32(data) != footer.summary_crc:
            state.damage = state.error = (
                f"damaged summary section (bytes {footer.summary_start} to {end}): its CRC "
                "does not match"
            )
            state.complete = False
            return
    if state.summary_message_count is not None and state.summary_message_count != (
        state.messages_read
    ):
        state.damage = state.error = (
            f"the summary counts {state.summary_message_count} messages, the file holds "
            f"{state.messages_read}"
        )
        state.complete = False


def iter_blocks(
    path: str | Path, state: Recording | None = None, *, truth: bool = True
) -> Iterator[Any]:
    """The session's blocks in file order, rebuilt as the scheduler streamed them.

    Yields ImuSamples, TurntableSamples (the tilt servo's with ``axis="tilt"``),
    TruthSamples and event dicts; this is what
    replay feeds the same consumers (estimator, display) that ran live. With
    ``truth=False`` the truth channels are skipped (see :func:`last_truth`). It
    stops at the first damage (``state.damage``): what it yielded is the clean prefix.
    """
    state = state if state is not None else Recording(Path(path))
    skip = () if truth else ("/truth/",)
    for topic, b in iter_records(path, state, skip):
        if topic == TOPIC_EVENTS or isinstance(b, ImuSamples | TurntableSamples | TruthSamples):
            yield b


def last_truth(state: Recording) -> dict[str, TruthSamples]:
    """The last truth block of each sensor, from a read that skipped the truth."""
    out = {}
    for topic, (_schema, ch, data) in state.last_raw.items():
        if topic.startswith("/truth/"):
            try:
                out[topic[7:]] = _block(ch, data)
            except Exception:  # (damaged: no truth for that sensor)
                continue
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
    for topic, d in iter_records(path, rec, () if truth else ("/truth/",)):
        if topic.startswith("/imu/"):
            imu.setdefault(topic[5:], []).append(d)
            rec.overflows[topic[5:]] = rec.overflows.get(topic[5:], 0) + bool(d.overflow)
        elif topic == TOPIC_TURNTABLE:
            tt.append({f: getattr(d, f) for f in _TT_FIELDS})
        elif topic == TOPIC_TILT:
            tilt.append({f: getattr(d, f) for f in _TT_FIELDS})
        elif topic.startswith("/truth/"):
            tru.setdefault(topic[7:], []).append(d)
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
