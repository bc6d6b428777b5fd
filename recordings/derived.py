"""Files derived from a recording (`bench apply`, `bench export --ros2`): plain MCAP
files of their own channels, written beside a temporary name and moved into place
when finished, so an output is never left half-written and never overwrites a file
unless asked (``force``)."""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from recordings.writer import RecordingError, check_output_path


class DerivedWriter:
    """``with DerivedWriter(path, force=...) as w: w.channel(...); w.put(...)``."""

    def __init__(self, path: str | Path, *, force: bool = False, profile: str = "") -> None:
        self.path = check_output_path(path, force)
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.part")
        try:
            self._file = open(self.tmp, "xb")  # noqa: SIM115 - closed in __exit__
        except OSError as e:
            raise RecordingError(f"{self.path}: cannot create ({e.strerror})") from None
        self._writer = Writer(self._file, compression=CompressionType.ZSTD, enable_data_crcs=True)
        self._writer.start(profile=profile, library="modbench")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.messages = 0

    def channel(self, topic: str, schema_name: str, encoding: str, text: str, msg_enc: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(schema_name)
            if sid is None:
                sid = self._writer.register_schema(schema_name, encoding, text.encode())
                self._schemas[schema_name] = sid
            ch = self._writer.register_channel(topic, msg_enc, sid)
            self._channels[topic] = ch
        return ch

    def put(self, ch: int, log_ns: int, data: bytes, pub_ns: int | None = None) -> None:
        seq = self._seq.get(ch, 0)
        self._seq[ch] = seq + 1
        self._writer.add_message(
            ch,
            log_time=int(log_ns),
            data=data,
            publish_time=int(log_ns if pub_ns is None else pub_ns),
            sequence=seq,
        )
        self.messages += 1

    def metadata(self, name: str, data: dict[str, Any]) -> None:
        self._writer.add_metadata(
            name, {k: v if isinstance(v, str) else json.dumps(v) for k, v in data.items()}
        )

    def __enter__(self) -> DerivedWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self._writer.finish()
                self._file.flush()
                with contextlib.suppress(OSError):
                    os.fsync(self._file.fileno())
        finally:
            self._file.close()
        if exc_type is None:
            os.replace(self.tmp, self.path)
        else:
            with contextlib.suppress(OSError):
                self.tmp.unlink()
