"""Protocol 2.0 packets: CRC, byte stuffing and framing, against the e-manual."""

from __future__ import annotations

import random

import pytest
from dynamixel_sdk import PacketHandler

from drivers.mock import servo_protocol as sp

# complete packets from the e-manual's Protocol 2.0 page (XM430-W210 examples)
EMANUAL_PACKETS = [
    "FF FF FD 00 01 03 00 01 19 4E",  # ping id 1
    "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D",  # its status: model 1030, fw 38
    "FF FF FD 00 FE 03 00 01 31 42",  # broadcast ping
    "FF FF FD 00 02 07 00 55 00 06 04 26 6F 6D",  # status of id 2
    "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15",  # read Present Position
    "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0",  # = 166
    "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89",  # write Goal Position 512
    "FF FF FD 00 01 04 00 55 00 A1 0C",  # status, no error
    "FF FF FD 00 01 09 00 04 68 00 C8 00 00 00 AE 8E",  # reg write Goal Velocity 200
    "FF FF FD 00 01 03 00 05 02 CE",  # action
    "FF FF FD 00 01 04 00 06 01 A1 E6",  # factory reset, all but ID
    "FF FF FD 00 01 03 00 08 2F 4E",  # reboot
    "FF FF FD 00 01 08 00 10 01 44 58 4C 22 B1 DC",  # clear multi-turn
    "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA",  # sync read
    "FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE",  # id 2 = 2079
    "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87",  # sync write
    "FF FF FD 00 FE 0D 00 92 01 90 00 02 00 02 92 00 01 00 1A 05",  # bulk read
    "FF FF FD 00 01 06 00 55 00 77 00 C3 69",  # id 1 voltage 119
    "FF FF FD 00 FE 10 00 93 01 20 00 02 00 A0 00 02 1F 00 01 00 50 B7 68",  # bulk write
]


@pytest.mark.parametrize("text", EMANUAL_PACKETS)
def test_crc_of_emanual_packets(text: str) -> None:
    packet = sp.fromhex(text)
    assert sp.crc16(packet[:-2]) == packet[-2] | (packet[-1] << 8)


@pytest.mark.parametrize("text", EMANUAL_PACKETS)
def test_building_reproduces_emanual_packets(text: str) -> None:
    packet = sp.fromhex(text)
    (parsed,) = sp.parse_packets(packet)
    assert parsed.crc_ok
    assert sp.build_packet(parsed.packet_id, parsed.instruction, parsed.params) == packet


def test_bulk_read_status_of_id2_in_the_emanual() -> None:
    # the e-manual prints this status' CRC as 8B A9 (some copies: 8B A1)
    built = sp.status_packet(2, 0, b"\x24")
    assert sp.hexbytes(built) == "FF FF FD 00 02 05 00 55 00 24 8B A9"


def test_crc_agrees_with_the_sdk_on_random_data() -> None:
    sdk = PacketHandler(2.0)
    rng = random.Random(7)
    for n in (0, 1, 5, 64, 300):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert sp.crc16(data) == sdk.updateCRC(0, list(data), n)


def test_a_corrupted_byte_fails_the_crc() -> None:
    packet = bytearray(sp.fromhex(EMANUAL_PACKETS[5]))
    packet[9] ^= 0x01
    (parsed,) = sp.parse_packets(bytes(packet))
    assert not parsed.crc_ok


def test_stuffing() -> None:
    assert sp.stuff(b"\xff\xff\xfd") == b"\xff\xff\xfd\xfd"
    assert sp.stuff(b"\x03\xff\xff\xfd\xff") == b"\x03\xff\xff\xfd\xfd\xff"
    assert sp.stuff(b"\xff\xff\xfd\xfd") == b"\xff\xff\xfd\xfd\xfd"
    assert sp.stuff(b"\xff\xfd\xff\xfd") == b"\xff\xfd\xff\xfd"
    rng = random.Random(1)
    for _ in range(300):
        body = bytes(rng.choice((0xFF, 0xFD, 0x00, 0x55)) for _ in range(rng.randrange(1, 20)))
        assert sp.unstuff(sp.stuff(body)) == body


def test_stuffed_packet_length_counts_the_stuffing() -> None:
    # a status carrying Present Position -131073 = FF FF FD FF
    packet = sp.status_packet(1, 0, b"\xff\xff\xfd\xff")
    assert sp.hexbytes(packet[:7]) == "FF FF FD 00 01 09 00"  # 8 + 1 stuffing byte
    assert b"\xff\xff\xfd\xfd\xff" in packet
    (parsed,) = sp.parse_packets(packet)
    assert parsed.crc_ok and parsed.data == b"\xff\xff\xfd\xff"


def test_sdk_removes_our_stuffing() -> None:
    sdk = PacketHandler(2.0)
    packet = list(sp.status_packet(1, 0, b"\xff\xff\xfd\xff"))
    out = sdk.removeStuffing(packet)
    assert out[9:13] == [0xFF, 0xFF, 0xFD, 0xFF]


def test_reader_frames_chunks_and_skips_garbage() -> None:
    a = sp.fromhex(EMANUAL_PACKETS[0])
    b = sp.fromhex(EMANUAL_PACKETS[4])
    stream = b"\x00\x13\xff" + a + b"\xff\xff" + b
    reader = sp.PacketReader()
    got = []
    for i in range(0, len(stream), 3):
        got.extend(reader.feed(stream[i : i + 3]))
    assert [p.raw for p in got] == [a, b]
    assert got[1].instruction == sp.READ and got[1].params == b"\x84\x00\x04\x00"
