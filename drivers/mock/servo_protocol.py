"""Dynamixel Protocol 2.0 packets, written from the e-manual (not from the SDK).

Packet: ``FF FF FD 00 | ID | LEN_L LEN_H | INST | params... | CRC_L CRC_H`` where
LEN counts the instruction, the parameters and the CRC. A status packet's first
parameter is the error byte and its instruction is 0x55.

Transmission order (e-manual, "Packet Process"): build the packet, byte-stuff the
instruction and parameters (every ``FF FF FD`` gets one more ``FD``), set the length
of the stuffed packet, then compute the CRC over the stuffed bytes. Reception: find
the header, take LEN bytes, check the CRC over what arrived, then remove stuffing.

This module is the emulator's side of the wire and the test helpers' way to write
expected bytes; the driver itself uses dynamixel-sdk's packet handler.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
#: what byte stuffing looks for
_STUFFED = b"\xff\xff\xfd"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

# instructions
PING = 0x01
READ = 0x02
WRITE = 0x03
REG_WRITE = 0x04
ACTION = 0x05
FACTORY_RESET = 0x06
REBOOT = 0x08
CLEAR = 0x10
STATUS = 0x55
SYNC_READ = 0x82
SYNC_WRITE = 0x83
FAST_SYNC_READ = 0x8A
BULK_READ = 0x92
BULK_WRITE = 0x93
FAST_BULK_READ = 0x9A

# status error numbers (bits 0..6 of the error byte) and the alert bit
ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ERR_ALERT = 0x80

#: the longest packet body this side accepts (the SDK's buffers are 1 KiB)
MAX_LENGTH = 1024


def _crc_table(poly: int = 0x8005) -> tuple[int, ...]:
    """CRC-16 (polynomial x^16 + x^15 + x^2 + 1, MSB first, no reflection, init 0)."""
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ poly) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


CRC_TABLE = _crc_table()


_WORD_TABLE: list[int] = []


def _word_table() -> list[int]:
    """The CRC of every 16-bit word from register 0: a 16-bit register shifted through
    a whole word is ``table[register ^ word]`` (built at first use, 16 ms)."""
    if not _WORD_TABLE:
        table = CRC_TABLE
        for word in range(65536):
            crc = table[word >> 8]  # the first byte, from register 0
            _WORD_TABLE.append(((crc << 8) ^ table[((crc >> 8) ^ word) & 0xFF]) & 0xFFFF)
    return _WORD_TABLE


def crc16(data: bytes | Sequence[int], crc: int = 0) -> int:
    """The Dynamixel Protocol 2.0 CRC of ``data`` (two bytes a step)."""
    if not isinstance(data, bytes | bytearray):
        data = bytes(data)
    n = len(data)
    words = _word_table()
    for word in struct.unpack_from(f">{n // 2}H", data):
        crc = words[crc ^ word]
    if n & 1:
        crc = ((crc << 8) ^ CRC_TABLE[((crc >> 8) ^ data[-1]) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Byte stuffing: after every ``FF FF FD`` insert one ``FD``.

    ``body`` is what follows the length field (instruction and parameters). The two
    bytes before it (the length) are not part of the inspected range.
    """
    body = bytes(body)
    if _STUFFED not in body:
        return body  # nothing to stuff (nearly every packet)
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Undo :func:`stuff`: ``FF FF FD FD`` -> ``FF FF FD``."""
    body = bytes(body)
    if _STUFFED not in body:
        return body
    out = bytearray()
    i = 0
    while i < len(body):
        b = body[i]
        out.append(b)
        if (
            b == 0xFD
            and len(out) >= 3
            and out[-3] == 0xFF
            and out[-2] == 0xFF
            and i + 1 < len(body)
            and body[i + 1] == 0xFD
        ):
            i += 1  # drop the stuffing byte
        i += 1
    return bytes(out)


def build_packet(packet_id: int, instruction: int, params: bytes | Sequence[int] = b"") -> bytes:
    """A complete, stuffed packet with its CRC."""
    body = bytes((instruction,)) + bytes(params)
    if _STUFFED in body:
        body = stuff(body)
    length = len(body) + 2
    packet = bytearray(HEADER)
    packet += bytes((packet_id, length & 0xFF, length >> 8))
    packet += body
    crc = crc16(packet)
    packet += bytes((crc & 0xFF, crc >> 8))
    return bytes(packet)


def instruction_packet(
    packet_id: int, instruction: int, params: bytes | Sequence[int] = b""
) -> bytes:
    return build_packet(packet_id, instruction, params)


def status_packet(packet_id: int, error: int, params: bytes | Sequence[int] = b"") -> bytes:
    return build_packet(packet_id, STATUS, bytes((error,)) + bytes(params))


@dataclass(frozen=True)
class Packet:
    """A received packet, stuffing removed. ``crc_ok`` False: params untrusted."""

    packet_id: int
    instruction: int
    params: bytes
    crc_ok: bool
    raw: bytes

    @property
    def error(self) -> int:
        """Error byte of a status packet."""
        return self.params[0] if self.params else 0

    @property
    def data(self) -> bytes:
        """Parameters after the error byte of a status packet."""
        return self.params[1:]


class PacketReader:
    """Frames packets out of a byte stream, as a servo's receiver does.

    Bytes may arrive in any chunks. Garbage before a header is skipped; a header with
    an impossible length is skipped byte by byte; a CRC mismatch is reported as a
    packet with ``crc_ok=False`` (a servo answers it with a CRC error).
    """

    def __init__(self) -> None:
        self._buf = bytearray()

    def clear(self) -> None:
        self._buf.clear()

    @property
    def idle(self) -> bool:
        """No partial packet waiting for more bytes."""
        return not self._buf

    def feed(self, data: bytes) -> Iterator[Packet]:
        self._buf.extend(data)
        while True:
            packet = self._next()
            if packet is None:
                return
            yield packet

    def _next(self) -> Packet | None:
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # keep a possible partial header at the end
                keep = 0
                for n in (3, 2, 1):
                    if buf.endswith(HEADER[:n]):
                        keep = n
                        break
                del buf[: len(buf) - keep]
                return None
            del buf[:start]
            if len(buf) < 7:
                return None
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > MAX_LENGTH:
                del buf[:1]
                continue
            total = 7 + length
            if len(buf) < total:
                return None
            raw = bytes(buf[:total])
            del buf[:total]
            crc_ok = crc16(raw[:-2]) == (raw[-2] | (raw[-1] << 8))
            body = unstuff(raw[7:-2])
            return Packet(
                packet_id=raw[4],
                instruction=body[0],
                params=body[1:],
                crc_ok=crc_ok,
                raw=raw,
            )


def parse_packets(data: bytes) -> list[Packet]:
    """Every complete packet in ``data``."""
    return list(PacketReader().feed(data))


def hexbytes(data: bytes | Sequence[int]) -> str:
    """``FF FF FD 00 ...``: how the e-manual prints packets."""
    return " ".join(f"{b:02X}" for b in bytes(data))


def fromhex(text: str) -> bytes:
    """Bytes from e-manual style hex, with or without 0x prefixes and commas."""
    cleaned = text.replace("0x", " ").replace("0X", " ").replace(",", " ")
    return bytes.fromhex(" ".join(cleaned.split()))
