"""Damaged, reordered and foreign recordings: never trusted silently, never a traceback.

One short simulated session is recorded with a chunk per second of session time;
copies of it are damaged (cut, bytes flipped, chunks swapped, duplicated or
dropped) and recordings of other tools are written (foreign channels and schemas,
metadata that is not JSON, events that are not objects). For each:

- ``bench info`` (and ``--json``, strict JSON) exits 0 or 2 and never calls a
  changed file complete;
- ``bench replay`` exits 0 only on the undamaged original: a damaged copy gives
  exit 1 with the damage stated (in the JSON too) unless ``--accept-damaged``, or a
  one-line refusal (exit 2); never a traceback.

A hypothesis fuzz draws the damage: 40 files in ``make test``, 500 with the slow
marker.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from bench.cli import main
from bench.run import plan_session, run_session
from common.config import load_config
from recordings.reader import read_recording
from recordings.writer import SessionRecorder

CHUNK = 0x06
MESSAGE_INDEX = 0x07


@pytest.fixture(scope="module")
def original(tmp_path_factory) -> bytes:
    d = tmp_path_factory.mktemp("orig")
    out = d / "s.mcap"
    plan = plan_session(
        load_config(),
        profile="carousel:rate_rpm=10,amplitude_turns=0.2",
        duration_s=6.0,
        out=out,
        seed=3,
        sim=True,
        realtime=False,
        force=False,
    )
    result, est = run_session(plan, recorder=SessionRecorder(out, chunk_span_s=1.0))
    assert result.ok and est is not None
    data = out.read_bytes()
    assert len(_chunks(data)) >= 4
    return data


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """Top-level records: (offset, opcode, total length incl. opcode and length)."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        op = data[pos]
        (n,) = struct.unpack("<Q", data[pos + 1 : pos + 9])
        out.append((pos, op, 9 + n))
        pos += 9 + n
    return out


def _chunks(data: bytes) -> list[tuple[int, int]]:
    """Each chunk with its message indexes: (start, end) byte ranges."""
    recs = _records(data)
    out = []
    for i, (pos, op, n) in enumerate(recs):
        if op == CHUNK:
            end = pos + n
            for pos2, op2, n2 in recs[i + 1 :]:
                if op2 != MESSAGE_INDEX:
                    break
                end = pos2 + n2
            out.append((pos, end))
    return out


def swap(data: bytes, i: int, j: int) -> bytes:
    ch = _chunks(data)
    i, j = sorted((i % len(ch), j % len(ch)))
    if i == j:
        j = (i + 1) % len(ch)
        i, j = sorted((i, j))
    (a0, a1), (b0, b1) = ch[i], ch[j]
    return data[:a0] + data[b0:b1] + data[a1:b0] + data[a0:a1] + data[b1:]


def duplicate(data: bytes, i: int) -> bytes:
    a0, a1 = _chunks(data)[i % len(_chunks(data))]
    return data[:a1] + data[a0:a1] + data[a1:]


def drop(data: bytes, i: int) -> bytes:
    a0, a1 = _chunks(data)[i % len(_chunks(data))]
    return data[:a0] + data[a1:]


def flip(data: bytes, at: int, bits: int) -> bytes:
    at %= len(data)
    b = bytearray(data)
    b[at] ^= bits or 1
    return bytes(b)


def _check(path: Path, changed: bool, foreign: bool = False) -> None:
    """The properties every file must have (see the module docstring)."""
    r = CliRunner().invoke(main, ["info", str(path)])
    assert r.exit_code in (0, 2) and r.exception is None or isinstance(r.exception, SystemExit), (
        r.exc_info
    )
    r = CliRunner().invoke(main, ["info", "--json", str(path)])
    assert r.exit_code in (0, 2), r.output
    if r.exit_code == 0:
        s = json.loads(r.output, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
        if changed and not foreign:  # (another tool's file may well be complete)
            assert not s["complete"], s
    else:
        assert r.output.startswith("Error: ") and r.output.count("\n") == 1, r.output
    r = CliRunner().invoke(main, ["replay", "--json", str(path)], catch_exceptions=True)
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exc_info
    assert r.exit_code in (0, 1, 2), r.output
    if changed:
        assert r.exit_code != 0, "a changed file was replayed as if it were sound"
    if r.exit_code == 1:
        out = json.loads(r.stdout, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
        assert out["recording_problems"], out
        assert "Error: " in r.stderr and "--accept-damaged" in r.stderr
    elif r.exit_code == 2:
        assert r.stderr.startswith("Error: ") and r.stderr.count("\n") == 1, r.stderr


def test_the_original_is_sound(original, tmp_path):
    p = tmp_path / "s.mcap"
    p.write_bytes(original)
    _check(p, changed=False)
    rec = read_recording(p)
    assert rec.complete and rec.damage is None and not rec.foreign


@pytest.mark.parametrize(
    ("damage", "words"),
    [
        (lambda d: swap(d, 1, 2), "out of order"),
        (lambda d: duplicate(d, 1), "repeats"),
        (lambda d: drop(d, 1), "skips"),
        (lambda d: d[:-3], "trailing magic"),
        (lambda d: flip(d, len(d) - 40, 0x10), "summary"),
        (lambda d: flip(d, _chunks(d)[1][0], 0x10), "message sequence"),  # opcode: unknown
        (lambda d: flip(d, _chunks(d)[1][0], 0x04), "a footer inside"),  # opcode: footer
        (lambda d: flip(d, _chunks(d)[2][0] + 30, 0x01), "damaged at byte"),
    ],
    ids=[
        "swapped",
        "duplicated",
        "dropped",
        "magic-cut",
        "summary",
        "opcode-unknown",
        "opcode-footer",
        "chunk-header",
    ],
)
def test_each_damage_is_stated_and_the_clean_prefix_estimated(original, tmp_path, damage, words):
    p = tmp_path / "d.mcap"
    p.write_bytes(damage(original))
    rec = read_recording(p)
    assert not rec.complete and rec.damage is not None and words in rec.damage, rec.damage
    r = CliRunner().invoke(main, ["info", str(p)])
    assert r.exit_code == 0 and "DAMAGED" in r.output, r.output
    r = CliRunner().invoke(main, ["replay", str(p)])
    assert r.exit_code == 1 and "WARNING: " in r.output and words in r.output, r.output
    r = CliRunner().invoke(main, ["replay", "--json", "--accept-damaged", str(p)])
    assert r.exit_code == 0, r.output
    assert words in " ".join(json.loads(r.stdout)["recording_problems"])
    cal = tmp_path / "cal.toml"
    r = CliRunner().invoke(main, ["replay", str(p), "--calibration", str(cal)])
    assert r.exit_code == 1 and not cal.exists()


def test_info_of_a_damaged_finished_session_does_not_call_it_unclean(original, tmp_path):
    """The session ended cleanly; its stop record lies past the damage: say so."""
    p = tmp_path / "d.mcap"
    mid = len(original) // 2  # eight bytes inverted mid-file, before the stop record
    p.write_bytes(
        original[:mid] + bytes(b ^ 0xFF for b in original[mid : mid + 8]) + original[mid + 8 :]
    )
    r = CliRunner().invoke(main, ["info", str(p)])
    assert r.exit_code == 0 and "DAMAGED" in r.output, r.output
    assert "stop reason: none read (a stop record past the damage was not read)" in r.output
    assert "did not end cleanly" not in r.output


def test_a_damaged_metadata_value_is_named_not_a_traceback(original, tmp_path):
    """Metadata records carry no CRC: a flipped byte in the session's seed (the long fuzz
    found one) is named by replay, exit 2, one line."""
    i = original.find(b"\x04\x00\x00\x00seed")
    assert i > 0
    n = int.from_bytes(original[i + 8 : i + 12], "little")
    p = tmp_path / "m.mcap"
    p.write_bytes(original[: i + 12] + b"x" * n + original[i + 12 + n :])
    r = CliRunner().invoke(main, ["replay", "--json", str(p)])
    assert r.exit_code == 2 and r.exception is None or isinstance(r.exception, SystemExit)
    assert r.output.startswith("Error: ") and "session.seed" in r.output, r.output


def test_swapped_chunks_do_not_reach_the_estimator(original, tmp_path):
    """Two swapped chunks once put the rotor gyro bias 20 sigma off: now the estimate
    is the clean prefix's, which is the first chunk's prefix of the original."""
    p = tmp_path / "d.mcap"
    p.write_bytes(swap(original, 2, 3))
    rec = read_recording(p)
    clean = read_recording_prefix(original, rec.messages_read)
    for name, b in rec.imu.items():
        assert b.n == clean[name]


def read_recording_prefix(data: bytes, n_messages: int) -> dict[str, int]:
    """Samples per IMU in the first ``n_messages`` messages of the original."""
    from mcap.stream_reader import StreamReader

    counts: dict[str, int] = {}
    channels = {}
    seen = 0
    import io

    from mcap.records import Channel, Message

    from recordings.schemas import IMU_BLOCK

    for r in StreamReader(io.BytesIO(data)).records:
        if isinstance(r, Channel):
            channels[r.id] = r.topic
        elif isinstance(r, Message):
            if seen == n_messages:
                break
            seen += 1
            t = channels[r.channel_id]
            if t.startswith("/imu/"):
                n = len(IMU_BLOCK.decode(r.data)["t_ns"])
                counts[t[5:]] = counts.get(t[5:], 0) + n
    return counts


def _foreign(path: Path, original: bytes, kind: str) -> None:
    """A recording of another tool (or one bad metadata byte) written with mcap's Writer."""
    rec = read_recording_from_bytes(original, path.parent)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="some-other-tool 1.0")
        meta = {k: dict(v) for k, v in rec.metadata.items()}
        if kind == "metadata-not-json":
            meta["session"]["config"] = "{not json"
            meta["sensors"] = {"rotor": "[1, 2"}
        if kind == "config-not-table":
            meta["session"]["config"] = "[1, 2, 3]"
        for name, m in meta.items():
            w.add_metadata(name, m)
        if kind == "json-imu":
            sid = w.register_schema("x", "jsonschema", b"{}")
            ch = w.register_channel("/imu/rotor", "json", sid)
            w.add_message(ch, 0, json.dumps({"t_ns": [1, 2]}).encode(), 0)
        if kind == "ros2-imu":
            sid = w.register_schema("sensor_msgs/msg/Imu", "ros2msg", b"float64 x")
            ch = w.register_channel("/imu/rotor", "cdr", sid)
            for i in range(3):
                w.add_message(ch, i, b"\x00\x01\x00\x00" + b"\x00" * 8, i)
        if kind == "events-not-objects":
            sid = w.register_schema("modbench.Event", "jsonschema", b"{}")
            ch = w.register_channel("/session/events", "json", sid)
            w.add_message(ch, 0, b"[1, 2, 3]", 0)
            w.add_message(ch, 1, b'"stop"', 1)
        if kind == "not-n-by-3":
            from recordings.schemas import IMU_BLOCK

            sid = w.register_schema(IMU_BLOCK.name, "ros2msg", IMU_BLOCK.text.encode())
            ch = w.register_channel("/imu/rotor", "cdr", sid)
            data = IMU_BLOCK.encode(
                {
                    "t_ns": [1, 2],
                    "drain_t_ns": 3,
                    "accel_lsb": 1.0,
                    "gyro_lsb": 1.0,
                    "raw_accel": [1, 2, 3, 4],
                    "raw_gyro": [1, 2, 3, 4, 5, 6],
                    "temperature": [20.0, 20.0],
                    "overflow": False,
                }
            )
            w.add_message(ch, 0, data, 0)
        w.finish()


def read_recording_from_bytes(data: bytes, where: Path):
    p = where / "orig-copy.mcap"
    p.write_bytes(data)
    return read_recording(p, truth=False)


@pytest.mark.parametrize(
    "kind",
    [
        "json-imu",
        "ros2-imu",
        "metadata-not-json",
        "config-not-table",
        "events-not-objects",
        "not-n-by-3",
    ],
)
def test_recordings_from_other_tools_give_clear_errors(original, tmp_path, kind):
    p = tmp_path / f"{kind}.mcap"
    _foreign(p, original, kind)
    _check(p, changed=True, foreign=True)
    rec = read_recording(p)
    if kind in ("json-imu", "ros2-imu"):
        assert "/imu/rotor" in rec.foreign and not rec.imu
        r = CliRunner().invoke(main, ["info", str(p)])
        assert "skipped:     /imu/rotor" in r.output
    if kind in ("events-not-objects", "not-n-by-3"):
        assert rec.damage is not None and "does not decode" in rec.damage


@st.composite
def damages(draw):
    kind = draw(st.sampled_from(["cut", "flip", "flips", "swap", "duplicate", "drop"]))
    args = [draw(st.integers(0, 10**9)) for _ in range(3)]
    return kind, args


def _apply(data: bytes, kind: str, args: list[int]) -> bytes:
    a, b, c = args
    if kind == "cut":
        return data[: a % len(data)]
    if kind == "flip":
        return flip(data, a, b % 255 + 1)
    if kind == "flips":
        return flip(flip(data, a, b % 255 + 1), c, 0x80)
    if kind == "swap":
        return swap(data, a, b)
    if kind == "duplicate":
        return duplicate(data, a)
    return drop(data, a)


def _fuzz(original: bytes, tmp_path: Path, kind: str, args: list[int]) -> None:
    data = _apply(original, kind, args)
    p = tmp_path / "f.mcap"
    p.write_bytes(data)
    _check(p, changed=data != original)


FUZZ = {
    "deadline": None,
    "suppress_health_check": [HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    "database": None,
}


@settings(max_examples=40, derandomize=True, **FUZZ)
@given(damages())
def test_damaged_recording_fuzz(original, tmp_path, d):
    _fuzz(original, tmp_path, *d)


@pytest.mark.long
@settings(max_examples=500, **FUZZ)
@given(damages())
def test_damaged_recording_fuzz_long(original, tmp_path, d):
    _fuzz(original, tmp_path, *d)


def test_a_record_that_runs_past_its_chunk_is_damage_not_a_cut(tmp_path):
    """A chunk written without a CRC (by another tool) whose message record's length
    runs past the chunk's end: the chunk was read whole, so the file is damaged there,
    not cut short inside a record."""
    from mcap.writer import CompressionType

    p = tmp_path / "nocrc.mcap"
    with open(p, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE, enable_crcs=False)
        w.start(profile="", library="some-other-tool 1.0")
        sid = w.register_schema("x", "jsonschema", b"{}")
        ch = w.register_channel("/other/topic", "json", sid)
        for i in range(4):
            w.add_message(ch, i, f'{{"payload": {i}}}'.encode(), i)
        w.finish()
    data = bytearray(p.read_bytes())
    at = data.index(b'{"payload": 2}') - 22 - 9  # the record's opcode and length
    assert data[at] == 0x05 and struct.unpack_from("<Q", data, at + 1)[0] == 22 + 14
    struct.pack_into("<Q", data, at + 1, 10_000)
    p.write_bytes(bytes(data))
    rec = read_recording(p)
    assert not rec.complete and rec.damage is not None, rec.error
    assert "chunk record framing" in rec.damage and "runs past the chunk's end" in rec.damage
    assert "inside a record" not in (rec.error or "")
    r = CliRunner().invoke(main, ["info", str(p)])
    assert r.exit_code == 0 and "DAMAGED" in r.output, r.output
