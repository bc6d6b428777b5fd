"""The MCAP recording: CDR layout, round trip, refusal to overwrite, crash recovery."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from recordings.blocks import ImuSamples, TurntableSamples
from recordings.cdr import MessageDef
from recordings.reader import NotARecordingError, read_recording
from recordings.writer import RecordingError, SessionRecorder


def test_cdr_layout_matches_ros2_rules():
    m = MessageDef.parse("t/msg/T", "int16[] a\nfloat64 b\nstring s\nuint8 c\nfloat32[] d\n")
    data = m.encode({"a": [1, -2, 3], "b": 0.5, "s": "hi", "c": 7, "d": []})
    expect = (
        b"\x00\x01\x00\x00"  # CDR little-endian encapsulation
        + b"\x03\x00\x00\x00"
        + b"\x01\x00\xfe\xff\x03\x00"  # len 3, three int16
        + b"\x00" * 6  # pad to 8, counted from the header's end, for the float64
        + np.float64(0.5).tobytes()
        + b"\x03\x00\x00\x00hi\x00"  # string: length incl. NUL
        + b"\x07"  # uint8 right after (offset 31 from the header's end)
        + b"\x00\x00\x00\x00"  # empty float32 sequence: its length, already 4-aligned
    )
    assert data == expect
    d = m.decode(data)
    assert list(d["a"]) == [1, -2, 3] and d["b"] == 0.5 and d["s"] == "hi" and d["c"] == 7
    assert d["d"].size == 0


def test_a_definition_and_its_plan_go_together():
    """The field plan is cached on the definition: a definition no longer used is freed
    (no module-level cache keyed by id() keeping every one alive), and a new one with
    other fields, even at a reused address, gets its own plan."""
    import gc
    import weakref

    refs = []
    for k in range(50):
        m = MessageDef.parse(f"t/msg/T{k}", f"int16[] a\nfloat64 b{k}\n")
        d = m.decode(m.encode({"a": [k], f"b{k}": 0.25 * k}))
        assert list(d["a"]) == [k] and d[f"b{k}"] == 0.25 * k
        refs.append(weakref.ref(m))
        del m
    gc.collect()
    assert all(r() is None for r in refs)


def imu_block(k: int, n: int = 50, name: str = "rotor") -> ImuSamples:
    rng = np.random.default_rng(k)
    t = (k * n + np.arange(n, dtype=np.int64)) * 1_000_000
    return ImuSamples(
        name=name,
        t_ns=t,
        raw_accel=rng.integers(-32768, 32767, (n, 3)).astype(np.int16),
        raw_gyro=rng.integers(-32768, 32767, (n, 3)).astype(np.int16),
        accel_lsb=9.80665 / 8192,
        gyro_lsb=1e-3,
        temperature=np.full(n, 25.5, np.float32),
        drain_t_ns=int(t[-1]) + 10,
        overflow=(k == 3),
    )


def tt_block(k: int) -> TurntableSamples:
    t = np.arange(k * 10, k * 10 + 10, dtype=np.int64) * 10_000_000
    return TurntableSamples(
        t_ns=t,
        latency_ns=np.full(10, 500_000, np.int32),
        position=np.arange(10, dtype=np.int32),
        angle=np.linspace(0, 1, 10),
        velocity=np.ones(10, np.float32),
        current=np.zeros(10, np.float32),
        voltage=np.full(10, 12.0, np.float32),
        temperature=np.full(10, 30.0, np.float32),
        hardware_error=np.zeros(10, np.uint8),
    )


def test_round_trip_and_stop_record(tmp_path):
    p = tmp_path / "s.mcap"
    rec = SessionRecorder(p)
    rec.metadata("session", {"profile": "carousel", "config": {"a": 1}})
    rec.event(0, "start", "session started")
    blocks = [imu_block(k) for k in range(6)]
    for k, b in enumerate(blocks):
        rec.imu(b)
        rec.turntable(tt_block(k))
    rec.close("completed", 10**9, {"samples": 300})
    r = read_recording(p)
    assert r.complete and r.error is None
    got = r.imu["rotor"]
    np.testing.assert_array_equal(got.raw_accel, np.concatenate([b.raw_accel for b in blocks]))
    np.testing.assert_array_equal(got.t_ns, np.concatenate([b.t_ns for b in blocks]))
    assert got.overflow and got.accel_lsb == blocks[0].accel_lsb
    assert r.turntable.n == 60 and r.turntable.voltage[0] == np.float32(12.0)
    assert r.stop_event["message"] == "completed"
    assert r.meta_json("session", "config") == {"a": 1}
    assert r.metadata["session_end"]["stop_reason"] == "completed"
    assert r.message_counts["/imu/rotor"] == 6
    rec.close("again", 0)  # safe twice


def test_chunks_are_taken_apart_as_mcap_does(tmp_path):
    """The reader's own chunk framing gives the records mcap's stream reader gives
    (message indexes aside, which the reader skips), on a file of several chunks with
    their schema and channel records, JSON and CDR messages."""
    from mcap.records import MessageIndex
    from mcap.stream_reader import StreamReader

    from recordings.reader import _Reader, _records

    p = tmp_path / "s.mcap"
    rec = SessionRecorder(p, flush_interval_s=1e9)
    rec.metadata("session", {"config": {"a": 1}})
    for k in range(7):
        rec.event(k, "segment", f"segment {k}")
        rec.imu(imu_block(k, n=3 + k))
        rec.imu(imu_block(k, name="stator"))
        rec.turntable(tt_block(k))
        if k % 3 == 2:
            rec.flush()  # a chunk boundary
    rec.close("completed", 10**9)
    with open(p, "rb") as f:
        want = [r for r in StreamReader(f, validate_crcs=True).records]
    with open(p, "rb") as f:
        got = list(_records(_Reader(f, validate_crcs=True, emit_chunks=True)))
    want = [r for r in want if not isinstance(r, MessageIndex)]
    assert len(got) == len(want) > 30
    assert got == want


def test_existing_file_is_refused_unless_forced(tmp_path):
    p = tmp_path / "s.mcap"
    p.write_bytes(b"precious")
    with pytest.raises(RecordingError, match="already exists"):
        SessionRecorder(p)
    assert p.read_bytes() == b"precious"
    # forced, but the session never recorded a sample (it failed to start): kept
    rec = SessionRecorder(p, force=True)
    rec.close("fault: the session could not start", 0)
    assert rec.kept_old and p.read_bytes() == b"precious"
    assert [x.name for x in tmp_path.iterdir()] == ["s.mcap"]  # no temporary left
    # forced, and it records: the old file stays until the first chunk reaches the disk
    rec = SessionRecorder(p, force=True, flush_interval_s=1e9)
    rec.imu(imu_block(0))
    assert p.read_bytes() == b"precious"
    rec.flush()
    assert p.read_bytes() != b"precious"
    rec.imu(imu_block(1))
    rec.close("completed", 0)
    assert not rec.kept_old and read_recording(p).complete
    assert read_recording(p).message_counts["/imu/rotor"] == 2
    assert [x.name for x in tmp_path.iterdir()] == ["s.mcap"]


def test_unwritable_places_are_refused(tmp_path):
    with pytest.raises(RecordingError, match="does not exist"):
        SessionRecorder(tmp_path / "nope" / "s.mcap")
    with pytest.raises(RecordingError, match="directory"):
        SessionRecorder(tmp_path, force=True)


def test_a_cut_file_gives_back_every_flushed_chunk(tmp_path):
    p = tmp_path / "s.mcap"
    rec = SessionRecorder(p, flush_interval_s=1e9)
    for k in range(4):
        rec.imu(imu_block(k))
    rec.flush()  # as the 1-second timer would
    size_after_flush = p.stat().st_size
    for k in range(4, 8):
        rec.imu(imu_block(k))
    rec.flush()
    # the process dies here: no close, no footer. Cut inside the second chunk too.
    cut = tmp_path / "cut.mcap"
    shutil.copy(p, cut)
    with open(cut, "r+b") as f:
        f.truncate(size_after_flush + 100)
    r = read_recording(cut)
    assert not r.complete and r.error
    assert r.imu["rotor"].n == 4 * 50
    r2 = read_recording(p)  # the whole unfinished file
    assert not r2.complete and r2.imu["rotor"].n == 8 * 50


def test_not_an_mcap_file(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_text("hello")
    with pytest.raises(NotARecordingError, match="not an MCAP file"):
        read_recording(p)


def test_a_damaged_chunk_is_detected_not_read_as_data(tmp_path):
    p = tmp_path / "s.mcap"
    rec = SessionRecorder(p, flush_interval_s=1e9)
    for k in range(4):
        rec.imu(imu_block(k))
    rec.flush()
    first_chunk_end = p.stat().st_size
    for k in range(4, 8):
        rec.imu(imu_block(k))
    rec.close("completed", 0)
    data = bytearray(p.read_bytes())
    data[first_chunk_end + 200] ^= 0x01  # one bit inside the second chunk's data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    r = read_recording(bad)
    assert r.error and not r.complete
    good = read_recording(p).imu["rotor"]
    got = r.imu["rotor"]
    assert got.n == 4 * 50  # the first chunk, intact; nothing of the damaged one
    np.testing.assert_array_equal(got.raw_accel, good.raw_accel[: got.n])
