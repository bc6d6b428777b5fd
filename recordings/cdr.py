"""ROS 2 message definitions (``ros2msg``) and their CDR encoding, for numpy arrays.

The sample-block channels of a recording are ``ros2msg`` schemas encoded as CDR
(little-endian, XCDR1, as ROS 2 writes it), so Foxglove, the mcap CLI and ROS 2
tools decode them from the schema stored in the file. Only what modbench's own
schemas use is supported: primitive fields, unbounded sequences of primitives
(``int16[]``), and strings.

CDR lays a sequence out as a uint32 element count, aligned to 4, then the
elements, aligned to their own size; alignment is relative to the end of the
4-byte encapsulation header. That is why a sequence of numbers encodes and
decodes as one contiguous numpy buffer: no Python object per sample.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

#: ros2msg primitive -> numpy little-endian dtype
PRIMITIVES: dict[str, np.dtype] = {
    "bool": np.dtype("u1"),
    "byte": np.dtype("u1"),
    "char": np.dtype("u1"),
    "uint8": np.dtype("u1"),
    "int8": np.dtype("i1"),
    "uint16": np.dtype("<u2"),
    "int16": np.dtype("<i2"),
    "uint32": np.dtype("<u4"),
    "int32": np.dtype("<i4"),
    "uint64": np.dtype("<u8"),
    "int64": np.dtype("<i8"),
    "float32": np.dtype("<f4"),
    "float64": np.dtype("<f8"),
}

CDR_LE_HEADER = b"\x00\x01\x00\x00"


@dataclass(frozen=True)
class Field:
    name: str
    type: str  # primitive name or "string"
    sequence: bool


@dataclass(frozen=True)
class MessageDef:
    """A parsed ros2msg definition."""

    name: str  # e.g. "modbench/msg/ImuBlock"
    text: str  # the definition as stored in the MCAP schema
    fields: tuple[Field, ...]

    @staticmethod
    def parse(name: str, text: str) -> MessageDef:
        fields = []
        for raw in text.splitlines():
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            typ, fname = line.split()[:2]
            seq = typ.endswith("[]")
            base = typ[:-2] if seq else typ
            if base not in PRIMITIVES and base != "string":
                raise ValueError(f"{name}: unsupported field type {typ!r}")
            if seq and base == "string":
                raise ValueError(f"{name}: string sequences are not supported")
            fields.append(Field(fname, base, seq))
        return MessageDef(name, text, tuple(fields))

    @cached_property
    def _plan(self) -> tuple:
        """Per field: (name, kind: 0 sequence, 1 number, 2 string, 3 bool; dtype, size,
        struct format), worked out once per definition, not per field and message; kept
        on the definition itself, so it goes when the definition does."""
        rows = []
        for f in self.fields:
            if f.type == "string":
                rows.append((f.name, 2, None, 1, ""))
            else:
                dt = PRIMITIVES[f.type]
                kind = 0 if f.sequence else 3 if f.type == "bool" else 1
                rows.append((f.name, kind, dt, dt.itemsize, _STRUCT[f.type]))
        return tuple(rows)

    def encode(self, values: dict[str, Any]) -> bytes:
        """Encode a dict of field values (numpy arrays for sequences) as CDR."""
        parts = [CDR_LE_HEADER]
        pos = 0  # bytes after the encapsulation header (alignment counts from there)
        pack = struct.pack
        for name, kind, dt, size, _fmt in self._plan:
            v = values[name]
            if kind == 0:
                arr = np.ascontiguousarray(v, dtype=dt).reshape(-1)
                pad = -pos % 4
                parts += (_ZEROS[pad], pack("<I", arr.size))
                pos += pad + 4
                if arr.size:
                    pad = -pos % size
                    data = arr.tobytes()
                    parts += (_ZEROS[pad], data)
                    pos += pad + len(data)
            elif kind == 2:
                b = str(v).encode("utf-8") + b"\x00"
                pad = -pos % 4
                parts += (_ZEROS[pad], pack("<I", len(b)), b)
                pos += pad + 4 + len(b)
            else:  # a number or a bool: what numpy's cast of it to the field's type gives
                pad = -pos % size
                parts += (_ZEROS[pad], np.asarray(v, dtype=dt).tobytes())
                pos += pad + size
        return b"".join(parts)

    def decode(self, data: bytes | memoryview) -> dict[str, Any]:
        """Decode CDR bytes into a dict (sequences as read-only numpy views)."""
        buf = memoryview(data)
        if bytes(buf[:4]) != CDR_LE_HEADER:
            raise ValueError(f"{self.name}: not little-endian CDR (header {bytes(buf[:4])!r})")
        pos = 4
        out: dict[str, Any] = {}
        unpack = struct.unpack_from
        frombuffer = np.frombuffer
        for name, kind, dt, size, fmt in self._plan:
            if kind == 0:  # a sequence: its count aligned to 4, the elements to their size
                pos += -pos % 4  # (4 from the start is 0 from the header's end: the same)
                (n,) = unpack("<I", buf, pos)
                pos += 4
                if n:
                    pos += -(pos - 4) % size
                out[name] = frombuffer(buf, dtype=dt, count=n, offset=pos)
                pos += n * size
            elif kind == 1:  # a primitive
                pos += -(pos - 4) % size
                (out[name],) = unpack(fmt, buf, pos)
                pos += size
            elif kind == 3:  # a bool: a byte, any nonzero value true
                (v,) = unpack("<B", buf, pos)
                out[name] = bool(v)
                pos += 1
            else:  # a string
                pos += -pos % 4
                (n,) = unpack("<I", buf, pos)
                pos += 4
                out[name] = bytes(buf[pos : pos + n - 1]).decode("utf-8")
                pos += n
        return out


_ZEROS = tuple(b"\x00" * n for n in range(8))  # alignment padding, by length

#: struct formats of the primitives
_STRUCT = {
    "bool": "<B",
    "byte": "<B",
    "char": "<B",
    "uint8": "<B",
    "int8": "<b",
    "uint16": "<H",
    "int16": "<h",
    "uint32": "<I",
    "int32": "<i",
    "uint64": "<Q",
    "int64": "<q",
    "float32": "<f",
    "float64": "<d",
}


def _align(pos: int, size: int) -> int:
    # alignment counts from the end of the 4-byte encapsulation header
    rel = pos - 4
    return pos + (-rel) % size
