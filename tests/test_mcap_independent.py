"""Recordings pass an independent MCAP implementation's checks (tools/mcap-check).

tools/mcap-check/check.mjs reads a file with the TypeScript MCAP library (@mcap/core)
and decodes every message with Foxglove's ROS 2 CDR decoder, so neither the Python
``mcap`` package nor recordings/cdr.py checks its own output. Needs node and
``npm ci --prefix tools/mcap-check``; skipped without them.
"""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from recordings.schemas import ESTIMATE_BLOCK, IMU_BLOCK, PROFILE

ROOT = Path(__file__).resolve().parents[1]
CHECKER = ROOT / "tools" / "mcap-check"
NODE = shutil.which("node")

pytestmark = [
    pytest.mark.skipif(NODE is None, reason="node is not installed (needed by tools/mcap-check)"),
    pytest.mark.skipif(
        not (CHECKER / "node_modules").is_dir(),
        reason="tools/mcap-check/node_modules is absent: run `npm ci --prefix tools/mcap-check`",
    ),
]

TOPICS = (
    "/imu/rotor",
    "/imu/stator",
    "/turntable/state",
    "/session/events",
    "/truth/rotor",
    "/estimate/accel",
)


def mcap_check(*args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [NODE, str(CHECKER / "check.mjs"), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("independent")
    run = ["run", "--sim", "--duration", "20", "--out", "x.mcap", "-q"]
    r = subprocess.run(
        [sys.executable, "-m", "bench", *run],
        cwd=d,
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return d / "x.mcap"


def test_a_session_passes_the_typescript_checker(session):
    r = mcap_check(session)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"{session}: OK" in r.stdout
    for topic in TOPICS:
        assert f" {topic} " in r.stdout, f"{topic} missing from:\n{r.stdout}"
    assert "FAILED" not in r.stdout
    assert "1 file(s) passed" in r.stdout


def _chunk_records(path: Path):
    """(offset, length) of each chunk's compressed records in the file."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    data = path.read_bytes()
    out = []
    for ci in summary.chunk_indexes:
        # opcode, length, start/end time, uncompressed size, crc, compression, records length
        pos = ci.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4
        (clen,) = struct.unpack_from("<I", data, pos)
        pos += 4 + clen
        (rlen,) = struct.unpack_from("<Q", data, pos)
        out.append((pos + 8, rlen))
    return out


def test_one_corrupt_byte_in_a_chunk_fails_the_check(session, tmp_path):
    data = bytearray(session.read_bytes())
    start, length = _chunk_records(session)[0]
    original = zstandard.ZstdDecompressor().decompress(
        bytes(data[start : start + length]), max_output_size=64 << 20
    )
    # flip a byte in the middle of the compressed records; a few bytes of a zstd
    # frame are unused and change nothing, so take the first flip that matters
    for off in range(start + length // 2, start + length):
        data[off] ^= 0xFF
        try:
            changed = (
                zstandard.ZstdDecompressor().decompress(
                    bytes(data[start : start + length]), max_output_size=64 << 20
                )
                != original
            )
        except zstandard.ZstdError:
            changed = True
        if changed:
            break
        data[off] ^= 0xFF
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(data)
    r = mcap_check(bad)
    assert r.returncode == 1, r.stdout + r.stderr
    assert f"{bad}: FAILED" in r.stdout
    assert "chunk 1" in r.stdout, r.stdout


def test_a_cut_off_file_fails_unless_allowed(session, tmp_path):
    # as a crash mid-write leaves it: the first chunk whole, the second one partial
    start, _ = _chunk_records(session)[1]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(session.read_bytes()[: start + 1000])
    r = mcap_check(cut)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "no footer" in r.stdout
    r = mcap_check("--allow-unfinished", cut)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "read with the stream reader" in r.stdout
    assert "partial record at the end were ignored" in r.stdout


def _imu(n: int, t0: int) -> dict:
    t = t0 + np.arange(n, dtype=np.int64) * 1_000_000
    return {
        "t_ns": t,
        "drain_t_ns": int(t[-1]) + 10,
        "accel_lsb": 1 / 2048,
        "gyro_lsb": 1 / 16.4,
        "raw_accel": np.arange(3 * n, dtype=np.int16),
        "raw_gyro": -np.arange(3 * n, dtype=np.int16),
        "temperature": np.full(n, 25.5, dtype=np.float32),
        "overflow": n % 2 == 1,
    }


def test_cdr_layouts_of_every_alignment_decode(tmp_path):
    """Blocks of 1..8 samples and state-name strings of any length: every padding case."""
    path = tmp_path / "edge.mcap"
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="test_mcap_independent")
        sid = w.register_schema(IMU_BLOCK.name, "ros2msg", IMU_BLOCK.text.encode())
        ch = w.register_channel("/imu/edge", "cdr", sid)
        for seq, n in enumerate(range(1, 9)):
            v = _imu(n, 1000 * seq)
            w.add_message(ch, int(v["drain_t_ns"]), IMU_BLOCK.encode(v), int(v["t_ns"][0]), seq)
        sid = w.register_schema(ESTIMATE_BLOCK.name, "ros2msg", ESTIMATE_BLOCK.text.encode())
        ch = w.register_channel("/estimate/edge", "cdr", sid)
        for seq, names in enumerate(["", "a", "ab", "abc", "a,b", "ba,c,d", "x0,x1,x2,x3,x4"]):
            k = len(names.split(",")) if names else 0
            t = np.array([5, 7, 9], dtype=np.int64)
            v = {"t_ns": t, "state_names": names, "x": np.ones(3 * k), "sigma": np.ones(3 * k)}
            w.add_message(ch, 9 + seq, ESTIMATE_BLOCK.encode(v), 5, seq)
        w.finish()
    r = mcap_check(path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "15 messages on 2 channels, 15 decoded" in r.stdout


def test_a_misaligned_cdr_message_is_caught(tmp_path):
    """The checker is not lenient: an ImuBlock without the padding before its int64s fails."""
    path = tmp_path / "misaligned.mcap"
    n = 3
    body = b"\x00\x01\x00\x00" + struct.pack("<I", n)  # no 4 bytes of padding after the count
    body += np.arange(n, dtype="<i8").tobytes() + struct.pack("<qdd", 10, 1.0, 1.0)
    body += struct.pack("<I", 3 * n) + bytes(6 * n) + bytes(2) + struct.pack("<I", 3 * n)
    body += bytes(6 * n) + bytes(2) + struct.pack("<I", n) + bytes(4 * n) + b"\x00"
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="test_mcap_independent")
        sid = w.register_schema(IMU_BLOCK.name, "ros2msg", IMU_BLOCK.text.encode())
        ch = w.register_channel("/imu/bad", "cdr", sid)
        w.add_message(ch, 10, body, 0, 0)
        w.finish()
    r = mcap_check(path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "/imu/bad message" in r.stdout
