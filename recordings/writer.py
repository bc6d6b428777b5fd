"""Writing a session to one MCAP file, safely.

* The file is created exclusively: an existing file is refused unless the caller
  says ``force``; then the session is written under a temporary name beside it,
  which replaces the old file only at its first chunk of samples (a session that
  fails to start leaves the old file as it was). A path another process is
  recording is refused even with ``force`` (``common.locks``: the message names
  the holder's PID).
* Chunks are closed, written and fsync'd at least every ``flush_interval_s`` of
  wall time, and every ``chunk_span_s`` of session time (which makes the chunking
  of a simulated session, running faster than real time, the same on any machine);
  wall time, so a crash (SIGKILL, power loss) loses at most that much; what was
  written before stays readable by ``recordings.reader`` (stream recovery).
* ``close(reason)`` writes the stop event and a ``session_end`` metadata record,
  then the summary and footer. It is safe to call twice.
* A write that fails (disk full, an I/O error, the file size limit) raises
  :class:`RecordingFailedError` naming what failed and when, and the recorder takes
  no more; ``close`` then *salvages* the file: it is cut back to the end of the last
  chunk that reached the disk (whatever half-written bytes followed are dropped, which
  also frees the space they took) and the stop event and ``session_end`` record are
  appended there if they still fit (else the file ends at that chunk). Either way
  ``recordings.reader`` reads it, as an unfinished file, up to that chunk.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from common.locks import LockedError, acquire, check_free
from recordings.blocks import ImuSamples, TruthSamples, TurntableSamples
from recordings.schemas import (
    BASE_MOTION_BLOCK,
    COMMAND_SCHEMA,
    ESTIMATE_BLOCK,
    EVENT_SCHEMA,
    FORMAT_VERSION,
    IMU_BLOCK,
    PROFILE,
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
    json_schema_bytes,
    topic_imu,
    topic_timing,
    topic_truth,
)
from recordings.timing import TimingSamples


class RecordingError(OSError):
    """The output file cannot be created or written."""


class RecordingFailedError(RecordingError):
    """Writing the recording failed mid-session (disk full, I/O error, ...)."""


#: what a failed write's errno means to the technician
_WRITE_FAILURES = {
    errno.ENOSPC: "disk full",
    errno.EDQUOT: "disk quota exceeded",
    errno.EIO: "I/O error",
    errno.EFBIG: "file size limit reached",
    errno.EROFS: "file system turned read-only",
}


def describe_write_failure(e: OSError) -> str:
    """``disk full`` for ENOSPC and so on; the OS's words for the rest."""
    return _WRITE_FAILURES.get(e.errno or 0) or (e.strerror or str(e) or type(e).__name__)


def check_output_path(path: str | Path, force: bool) -> Path:
    """Refuse, before anything moves, an output that would overwrite or cannot be written
    (or one another process is recording: never replaced, even with ``force``)."""
    p = Path(path)
    try:
        _check_output_path(p, force)
        check_free(p, "recording")
    except LockedError as e:
        raise RecordingError(str(e)) from None
    except (OSError, ValueError) as e:  # a name too long for the file system, a NUL
        if isinstance(e, RecordingError):
            raise
        why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise RecordingError(f"{p}: cannot be used as an output file ({why})") from None
    return p


def _check_output_path(p: Path, force: bool) -> None:
    if p.exists() and not force:
        raise RecordingError(f"{p}: already exists; use --force to replace it or choose --out")
    if p.exists() and p.is_dir():
        raise RecordingError(f"{p}: is a directory; give a file name")
    if p.exists() and not p.is_file():
        raise RecordingError(f"{p}: is not a regular file (a device?); refusing to replace it")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise RecordingError(f"{p}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise RecordingError(f"{p}: folder {parent} is not writable")
    if len(p.name.encode("utf-8", "surrogatepass")) > 255:
        raise RecordingError(f"{p}: the file name is over 255 bytes; give a shorter one")


class SessionRecorder:
    """One session, one MCAP file. Feed it blocks; close it with a reason."""

    def __init__(
        self,
        path: str | Path,
        *,
        force: bool = False,
        flush_interval_s: float = 1.0,
        chunk_span_s: float = 10.0,
        chunk_size: int = 4 * 1024 * 1024,
        wrap_file: Callable[[BinaryIO], BinaryIO] | None = None,
    ) -> None:
        """``wrap_file``: wraps the opened file (tests inject disk faults this way)."""
        self.path = check_output_path(path, force)
        # held until close: no other process records to (or replaces) this path meanwhile
        try:
            self._lock = acquire(self.path, "recording", f"recording {self.path}")
        except LockedError as e:
            raise RecordingError(str(e)) from None
        #: with ``force`` onto an existing file the session is written under a temporary
        #: name beside it, which replaces the old file at the first chunk of samples that
        #: reaches the disk (the session has started); a session that never records a
        #: sample leaves the old file as it was (``kept_old``)
        self.writing_path = self.path
        self._replaces = force and self.path.exists()
        self.kept_old = False
        self._has_samples = False
        try:
            if self._replaces:
                self.writing_path = self.path.with_name(f".{self.path.name}.{os.getpid()}.new")
                self.writing_path.unlink(missing_ok=True)
            self._file = open(self.writing_path, "xb")  # noqa: SIM115 - closed in close()
        except OSError as e:
            self._lock.release()
            raise RecordingError(f"{self.path}: cannot create ({e.strerror})") from None
        if wrap_file is not None:
            self._file = wrap_file(self._file)
        #: the write failure that stopped the recorder (it then takes nothing more)
        self.failed: RecordingFailedError | None = None
        self.first_t_ns: int | None = None  # the earliest log time recorded
        self._last_t_ns: int | None = None  # the latest log time handed in
        self._max_t_ns: int | None = None  # the latest log time in the chunk in progress
        #: the latest log time that reached the disk (fsync'd), and the file's length then
        self.durable_t_ns: int | None = None
        self._good_offset = 0
        # data-section CRC as well as chunk CRCs: it is what protects the metadata
        self._writer = Writer(
            self._file,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD,
            enable_data_crcs=True,
        )
        self._guarded(
            lambda: self._writer.start(profile=PROFILE, library=f"modbench {FORMAT_VERSION}")
        )
        self._good_offset = self._file.tell()  # (magic and header: a readable empty file)
        self._channels: dict[str, int] = {}
        #: what each channel was registered with, to declare it again when salvaging
        self._channel_defs: dict[int, tuple[str, str, int]] = {}
        self._schema_defs: dict[int, tuple[str, str, bytes]] = {}
        self._schemas: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.chunk_span_ns = int(chunk_span_s * 1e9)
        self._chunk_start_ns: int | None = None
        self.closed = False
        self.message_count = 0

    # -- channels ---------------------------------------------------------------------
    def _channel(
        self, topic: str, schema_name: str, encoding: str, data: bytes, msg_enc: str
    ) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(schema_name)
            if sid is None:
                sid = self._writer.register_schema(schema_name, encoding, data)
                self._schemas[schema_name] = sid
                self._schema_defs[sid] = (schema_name, encoding, data)
            ch = self._writer.register_channel(topic, msg_enc, sid)
            self._channels[topic] = ch
            self._channel_defs[ch] = (topic, msg_enc, sid)
        return ch

    def _cdr_channel(self, topic: str, mdef) -> int:
        return self._channel(topic, mdef.name, "ros2msg", mdef.text.encode(), "cdr")

    def _json_channel(self, topic: str, schema: dict) -> int:
        return self._channel(
            topic, schema["title"], "jsonschema", json_schema_bytes(schema), "json"
        )

    # -- failures -----------------------------------------------------------------------
    def _guarded(self, write: Callable[[], Any]) -> Any:
        """Run one write; an OSError becomes the recorder's RecordingFailedError."""
        if self.failed is not None:
            raise self.failed
        try:
            return write()
        except OSError as e:
            after = self.elapsed_s()
            self.failed = RecordingFailedError(
                f"{describe_write_failure(e)} writing {self.path}"
                + (f" after {after:.1f} s" if after is not None else "")
            )
            self.failed.errno = e.errno
            raise self.failed from e

    def elapsed_s(self) -> float | None:
        """Session time from the first record to the latest handed in (None: nothing yet)."""
        if self.first_t_ns is None or self._last_t_ns is None:
            return None
        return (self._last_t_ns - self.first_t_ns) * 1e-9

    def durable_s(self) -> float:
        """Session time the disk holds (the records of the chunks fsync'd so far)."""
        if self.first_t_ns is None or self.durable_t_ns is None:
            return 0.0
        return max(0.0, (self.durable_t_ns - self.first_t_ns) * 1e-9)

    def _seen(self, t_ns: int) -> None:
        t = int(t_ns)
        if self.first_t_ns is None or t < self.first_t_ns:
            self.first_t_ns = t
        if self._last_t_ns is None or t > self._last_t_ns:
            self._last_t_ns = t
        if self._max_t_ns is None or t > self._max_t_ns:
            self._max_t_ns = t

    def _put(self, ch: int, log_ns: int, pub_ns: int, data: bytes) -> None:
        if self.closed:
            raise RecordingError(f"{self.path}: recording already closed")
        if self.failed is not None:
            raise self.failed
        seq = self._seq.get(ch, 0)
        self._seq[ch] = seq + 1
        self._seen(log_ns)
        self._guarded(
            lambda: self._writer.add_message(
                ch, log_time=int(log_ns), data=data, publish_time=int(pub_ns), sequence=seq
            )
        )
        self.message_count += 1
        if self._chunk_start_ns is None:
            self._chunk_start_ns = int(log_ns)
        if (
            time.monotonic() - self._last_flush >= self.flush_interval_s
            or log_ns - self._chunk_start_ns >= self.chunk_span_ns
        ):
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and push it to the disk (fsync)."""
        self._guarded(self._writer.flush)
        self._guarded(self._fsync)
        self._last_flush = time.monotonic()
        self._chunk_start_ns = None
        # what the file holds now survives a crash: the salvage point
        self._good_offset = self._file.tell()
        if self._max_t_ns is not None:
            self.durable_t_ns = self._max_t_ns
        if self._replaces and self._has_samples:
            self._take_place()

    def _take_place(self) -> None:
        """The new recording replaces the old file (``force``): one atomic rename."""
        os.replace(self.writing_path, self.path)
        self.writing_path = self.path
        self._replaces = False

    def _fsync(self) -> None:
        # a wrapped file may bring its own sync (tests: a disk whose fsync stalls)
        sync = getattr(self._file, "fsync", None)
        try:
            sync() if sync is not None else os.fsync(self._file.fileno())
        except OSError as e:
            # a file that cannot be synced at all (a pipe) is not a failure; a sync
            # that fails on a disk is (the kernel dropped the data: EIO, ENOSPC)
            if e.errno not in (errno.EINVAL, errno.EBADF, errno.ENOTSUP, errno.ESPIPE):
                raise

    # -- what a session writes ----------------------------------------------------------
    def metadata(self, name: str, data: dict[str, Any]) -> None:
        """A metadata record; values that are not strings are stored as JSON."""
        self._guarded(lambda: self._writer.add_metadata(name, _strings(data)))

    def event(self, t_ns: int, kind: str, message: str, data: dict | None = None) -> None:
        ch = self._json_channel(TOPIC_EVENTS, EVENT_SCHEMA)
        rec: dict[str, Any] = {"t_ns": int(t_ns), "kind": kind, "message": message}
        if data:
            rec["data"] = data
        self._put(ch, t_ns, t_ns, json.dumps(rec).encode())

    def command(self, t_ns: int, kind: str, **fields: Any) -> None:
        ch = self._json_channel(TOPIC_COMMANDS, COMMAND_SCHEMA)
        rec = {"t_ns": int(t_ns), "kind": kind, **fields}
        self._put(ch, t_ns, t_ns, json.dumps(rec).encode())

    def imu(self, b: ImuSamples) -> None:
        if b.n == 0:
            return
        self._has_samples = True
        ch = self._cdr_channel(topic_imu(b.name), IMU_BLOCK)
        data = IMU_BLOCK.encode(
            {
                "t_ns": b.t_ns,
                "drain_t_ns": b.drain_t_ns,
                "accel_lsb": b.accel_lsb,
                "gyro_lsb": b.gyro_lsb,
                "raw_accel": b.raw_accel,
                "raw_gyro": b.raw_gyro,
                "temperature": b.temperature,
                "overflow": b.overflow,
            }
        )
        self._put(ch, b.drain_t_ns, int(b.t_ns[0]), data)

    def turntable(self, b: TurntableSamples) -> None:
        if b.n == 0:
            return
        self._has_samples = True
        topic = TOPIC_TILT if b.axis == "tilt" else TOPIC_TURNTABLE
        ch = self._cdr_channel(topic, TURNTABLE_BLOCK)
        data = TURNTABLE_BLOCK.encode({f: getattr(b, f) for f in _TT_FIELDS})
        self._put(ch, int(b.t_ns[-1]), int(b.t_ns[0]), data)

    def truth(self, b: TruthSamples) -> None:
        if b.n == 0:
            return
        ch = self._cdr_channel(topic_truth(b.name), TRUTH_BLOCK)
        data = TRUTH_BLOCK.encode({f: getattr(b, f) for f in _TRUTH_FIELDS})
        self._put(ch, int(b.t_ns[-1]), int(b.t_ns[0]), data)

    def timing(self, b: TimingSamples) -> None:
        if b.n == 0:
            return
        ch = self._cdr_channel(topic_timing(b.device), TIMING_BLOCK)
        data = TIMING_BLOCK.encode(
            {
                "device": b.device,
                "t_ns": b.t_ns,
                "late_ns": b.late_ns,
                "fill": b.fill,
                "capacity": b.capacity,
            }
        )
        self._put(ch, int(b.t_ns[-1]), int(b.t_ns[0]), data)

    def __call__(self, block: object) -> None:
        """A subscriber: record whatever block the scheduler streams."""
        if isinstance(block, ImuSamples):
            self.imu(block)
        elif isinstance(block, TurntableSamples):
            self.turntable(block)
        elif isinstance(block, TruthSamples):
            self.truth(block)
        elif isinstance(block, TimingSamples):
            self.timing(block)

    def estimate(self, kind: str, t_ns, state_names: list[str], x, sigma) -> None:
        """The live estimator's state (``kind``: accel or gyro filter) at times t_ns."""
        ch = self._cdr_channel(f"{TOPIC_ESTIMATE}/{kind}", ESTIMATE_BLOCK)
        data = ESTIMATE_BLOCK.encode(
            {"t_ns": t_ns, "state_names": ",".join(state_names), "x": x, "sigma": sigma}
        )
        self._put(ch, int(t_ns[-1]), int(t_ns[0]), data)

    def base_motion(self, kind: str, t0_ns, t1_ns, value, sigma) -> None:
        """A moving base's corrected motion (``kind``: specific_force or rate), per window."""
        topic = {"specific_force": TOPIC_BASE_FORCE, "rate": TOPIC_BASE_RATE}[kind]
        ch = self._cdr_channel(topic, BASE_MOTION_BLOCK)
        data = BASE_MOTION_BLOCK.encode(
            {"t0_ns": t0_ns, "t1_ns": t1_ns, "value": value, "sigma": sigma}
        )
        self._put(ch, int(t1_ns[-1]), int(t0_ns[0]), data)

    def close(self, reason: str, t_ns: int, summary: dict[str, Any] | None = None) -> None:
        """Write the stop record and finish the file. Safe to call twice.

        After a write failure (before or during this) the file is salvaged instead:
        see the module's docstring. Never raises for a write failure: ``failed``
        says what happened, ``durable_s()`` how much the file holds.
        """
        if self.closed:
            return
        try:
            if self.failed is None:
                try:
                    self.event(t_ns, "stop", reason, summary or {})
                    self.metadata(
                        "session_end", {"stop_reason": reason, "t_ns": str(t_ns), **(summary or {})}
                    )
                    self._guarded(self._writer.finish)
                    self._guarded(self._file.flush)
                    self._guarded(self._fsync)
                    return
                except RecordingFailedError:
                    pass
            self._salvage(reason, t_ns, summary or {})
        finally:
            self.closed = True
            with contextlib.suppress(OSError):
                self._file.close()
            try:
                if self._replaces and self._has_samples:
                    self._take_place()
                elif self._replaces:  # nothing recorded: the old file stays
                    self.writing_path.unlink(missing_ok=True)
                    self.writing_path, self.kept_old = self.path, True
            finally:
                self._lock.release()

    def _salvage(self, reason: str, t_ns: int, summary: dict[str, Any]) -> None:
        """Cut the file back to its last good chunk; append the stop records if they fit."""
        fd = os.dup(self._file.fileno())
        try:
            # whatever the buffered file still holds goes out now (or fails): it is
            # cut off just below either way
            with contextlib.suppress(OSError):
                self._file.close()
            os.ftruncate(fd, self._good_offset)
            held = round(self.durable_s(), 3)
            end = {"stop_reason": reason, "t_ns": str(t_ns), **summary}
            end.setdefault("recording_failed", str(self.failed) if self.failed else None)
            end.setdefault("file_holds_s", held)
            rb = RecordBuilder()
            # the events channel again (identical records may repeat), then the stop event
            for ch, (topic, enc, sid) in self._channel_defs.items():
                if topic == TOPIC_EVENTS:
                    name, s_enc, data = self._schema_defs[sid]
                    Schema(id=sid, name=name, encoding=s_enc, data=data).write(rb)
                    Channel(
                        id=ch, topic=topic, message_encoding=enc, schema_id=sid, metadata={}
                    ).write(rb)
                    rec = {"t_ns": int(t_ns), "kind": "stop", "message": reason, "data": end}
                    Message(
                        channel_id=ch,
                        log_time=int(t_ns),
                        data=json.dumps(rec, default=str).encode(),
                        publish_time=int(t_ns),
                        sequence=self._seq.get(ch, 0),
                    ).write(rb)
            Metadata(name="session_end", metadata=_strings(end)).write(rb)
            tail = rb.end()
            try:
                os.lseek(fd, self._good_offset, os.SEEK_SET)
                if os.write(fd, tail) != len(tail):
                    raise OSError(errno.ENOSPC, "short write")
                os.fsync(fd)
            except OSError:  # no room even for that: the file ends at its last chunk
                os.ftruncate(fd, self._good_offset)
                with contextlib.suppress(OSError):
                    os.fsync(fd)
        except OSError:  # the disk is gone altogether: nothing more can be done
            pass
        finally:
            os.close(fd)


def _strings(data: dict[str, Any]) -> dict[str, str]:
    return {k: v if isinstance(v, str) else json.dumps(v, default=str) for k, v in data.items()}


_TT_FIELDS = (
    "t_ns",
    "latency_ns",
    "position",
    "angle",
    "velocity",
    "current",
    "voltage",
    "temperature",
    "hardware_error",
)
_TRUTH_FIELDS = (
    "t_ns",
    "specific_force",
    "rate",
    "accel_bias",
    "gyro_bias",
    "temperature",
    "plate_angle",
)
