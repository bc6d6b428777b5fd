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
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from common.locks import LockedError, acquire, check_free
from recordings.blocks import ImuSamples, TruthSamples, TurntableSamples
from recordings.schemas import (
    COMMAND_SCHEMA,
    ESTIMATE_BLOCK,
    EVENT_SCHEMA,
    FORMAT_VERSION,
    IMU_BLOCK,
    PROFILE,
    TOPIC_COMMANDS,
    TOPIC_ESTIMATE,
    TOPIC_EVENTS,
    TOPIC_TILT,
    TOPIC_TURNTABLE,
    TRUTH_BLOCK,
    TURNTABLE_BLOCK,
    json_schema_bytes,
    topic_imu,
    topic_truth,
)


class RecordingError(OSError):
    """The output file cannot be created or written."""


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
    ) -> None:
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
        # data-section CRC as well as chunk CRCs: it is what protects the metadata
        self._writer = Writer(
            self._file,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD,
            enable_data_crcs=True,
        )
        self._writer.start(profile=PROFILE, library=f"modbench {FORMAT_VERSION}")
        self._channels: dict[str, int] = {}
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
            ch = self._writer.register_channel(topic, msg_enc, sid)
            self._channels[topic] = ch
        return ch

    def _cdr_channel(self, topic: str, mdef) -> int:
        return self._channel(topic, mdef.name, "ros2msg", mdef.text.encode(), "cdr")

    def _json_channel(self, topic: str, schema: dict) -> int:
        return self._channel(
            topic, schema["title"], "jsonschema", json_schema_bytes(schema), "json"
        )

    def _put(self, ch: int, log_ns: int, pub_ns: int, data: bytes) -> None:
        if self.closed:
            raise RecordingError(f"{self.path}: recording already closed")
        seq = self._seq.get(ch, 0)
        self._seq[ch] = seq + 1
        self._writer.add_message(
            ch, log_time=int(log_ns), data=data, publish_time=int(pub_ns), sequence=seq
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
        self._writer.flush()
        # not all files support fsync (pipes); the flush above still happened
        with contextlib.suppress(OSError):
            os.fsync(self._file.fileno())
        self._last_flush = time.monotonic()
        self._chunk_start_ns = None
        if self._replaces and self._has_samples:
            self._take_place()

    def _take_place(self) -> None:
        """The new recording replaces the old file (``force``): one atomic rename."""
        os.replace(self.writing_path, self.path)
        self.writing_path = self.path
        self._replaces = False

    # -- what a session writes ----------------------------------------------------------
    def metadata(self, name: str, data: dict[str, Any]) -> None:
        """A metadata record; values that are not strings are stored as JSON."""
        self._writer.add_metadata(
            name, {k: v if isinstance(v, str) else json.dumps(v) for k, v in data.items()}
        )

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

    def __call__(self, block: object) -> None:
        """A subscriber: record whatever block the scheduler streams."""
        if isinstance(block, ImuSamples):
            self.imu(block)
        elif isinstance(block, TurntableSamples):
            self.turntable(block)
        elif isinstance(block, TruthSamples):
            self.truth(block)

    def estimate(self, kind: str, t_ns, state_names: list[str], x, sigma) -> None:
        """The live estimator's state (``kind``: accel or gyro filter) at times t_ns."""
        ch = self._cdr_channel(f"{TOPIC_ESTIMATE}/{kind}", ESTIMATE_BLOCK)
        data = ESTIMATE_BLOCK.encode(
            {"t_ns": t_ns, "state_names": ",".join(state_names), "x": x, "sigma": sigma}
        )
        self._put(ch, int(t_ns[-1]), int(t_ns[0]), data)

    def close(self, reason: str, t_ns: int, summary: dict[str, Any] | None = None) -> None:
        """Write the stop record and finish the file. Safe to call twice."""
        if self.closed:
            return
        try:
            self.event(t_ns, "stop", reason, summary or {})
            self.metadata(
                "session_end", {"stop_reason": reason, "t_ns": str(t_ns), **(summary or {})}
            )
            self._writer.finish()
            self._file.flush()
            with contextlib.suppress(OSError):
                os.fsync(self._file.fileno())
        finally:
            self.closed = True
            self._file.close()
            try:
                if self._replaces and self._has_samples:
                    self._take_place()
                elif self._replaces:  # nothing recorded: the old file stays
                    self.writing_path.unlink(missing_ok=True)
                    self.writing_path, self.kept_old = self.path, True
            finally:
                self._lock.release()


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
