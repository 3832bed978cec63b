"""The bulk replay reads a .blf's classic CAN containers as arrays (``MessageColumns``):
the same messages as python-can's own ``BLFReader``, field for field, and the same
replay, bit for bit, as through python-can's message objects."""

from __future__ import annotations

import struct
import zlib

import can
import numpy as np
import pytest

from accel_rt.replay import ReplayOptions, replay_file, synth
from accel_rt.replay import sources as replay_sources
from accel_rt.replay.logs import MessageColumns, iter_log

FIELDS = (
    "timestamp",
    "arbitration_id",
    "is_extended_id",
    "is_remote_frame",
    "is_error_frame",
    "is_fd",
    "is_rx",
    "bitrate_switch",
    "error_state_indicator",
    "dlc",
    "data",
    "channel",
)


def _flat(chunks) -> list:
    return [m for c in chunks for m in (c.messages() if type(c) is MessageColumns else c)]


def _same(mine: list, ref: list) -> None:
    assert len(mine) == len(ref)
    for k, (a, b) in enumerate(zip(mine, ref, strict=True)):
        for f in FIELDS:
            assert getattr(a, f) == getattr(b, f), (k, f, getattr(a, f), getattr(b, f))
        assert type(a.timestamp) is float


def _mixed_messages(rng, n: int) -> list:
    """Classic std/ext data and remote frames of every DLC, error frames and CAN FD."""
    out = []
    t = 1.7e9 + rng.uniform(0, 1e3)
    for _ in range(n):
        t += float(rng.exponential(1e-4))
        r = rng.uniform()
        ext = bool(rng.integers(2))
        aid = int(rng.integers(0x20000000 if ext else 0x800))
        if r < 0.02:
            out.append(can.Message(timestamp=t, is_error_frame=True, arbitration_id=aid))
        elif r < 0.04:
            out.append(
                can.Message(
                    timestamp=t,
                    arbitration_id=aid,
                    is_extended_id=ext,
                    is_fd=True,
                    data=rng.integers(0, 256, 12, dtype=np.uint8).tobytes(),
                )
            )
        else:
            dlc = int(rng.integers(0, 9))
            rtr = r < 0.08
            out.append(
                can.Message(
                    timestamp=t,
                    arbitration_id=aid,
                    is_extended_id=ext,
                    is_remote_frame=rtr,
                    is_rx=bool(rng.integers(2)),
                    dlc=dlc,
                    data=None if rtr else rng.integers(0, 256, dlc, dtype=np.uint8).tobytes(),
                    channel=int(rng.integers(0, 3)),
                )
            )
    return out


@pytest.mark.parametrize("fd_share", [0.0, 1.0])
def test_columns_equal_python_can_reader(tmp_path, fd_share):
    """Small containers (objects cut across containers), every kind of message: the
    columns and the fallback containers give python-can's messages exactly."""
    rng = np.random.default_rng(3)
    msgs = _mixed_messages(rng, 6000)
    if not fd_share:  # classic data/remote frames only: every container in columns
        msgs = [m for m in msgs if not m.is_fd and not m.is_error_frame]
    p = tmp_path / "mixed.blf"
    with can.BLFWriter(str(p), max_container_size=5000) as w:
        for m in msgs:
            w.on_message_received(m)
    chunks = list(iter_log(p, columns=True))
    kinds = {type(c) for c in chunks}
    assert MessageColumns in kinds
    assert (list in kinds) == bool(fd_share)
    _same(_flat(chunks), list(can.BLFReader(str(p))))


def _blf_by_hand(path, objects: list[bytes], start=(2026, 12, 0, 15, 11, 0, 0, 0)) -> None:
    """A BLF with one uncompressed and one zlib container holding ``objects``."""
    data = b"".join(objects)
    half = len(data) // 2 + 5  # an object cut between the two containers
    conts = []
    for method, part in ((0, data[:half]), (2, zlib.compress(data[half:]))):
        body = struct.pack("<H6xL4x", method, 0) + part
        size = 16 + len(body)
        conts.append(struct.pack("<4sHHLL", b"LOBJ", 16, 1, size, 10) + body + bytes(size % 4))
    head = struct.pack(
        "<4sLBBBBBBBBQQLL8H8H",
        b"LOGG",
        144,
        5,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        len(objects),
        0,
        *start,
        *start,
    )
    path.write_bytes(head + bytes(144 - len(head)) + b"".join(conts))


def _can_object(tflags: int, ts: int, can_id: int, dlc: int, data: bytes, typ=1) -> bytes:
    return (
        struct.pack("<4sHHLL", b"LOBJ", 32, 1, 48, typ)
        + struct.pack("<LHHQ", tflags, 0, 0, ts)
        + struct.pack("<HBBL8s", 1, 0, dlc, can_id, data)
    )


def test_ten_microsecond_timestamps_and_message2(tmp_path):
    """TIME_TEN_MICS and nanosecond stamps (python-can: ``float(Decimal(t) * factor)``)
    and CAN_MESSAGE2 objects, near 2**53 and at odd values: the same floats."""
    rng = np.random.default_rng(5)
    objs = []
    for k in range(3000):
        tflags = int(rng.integers(1, 3))
        # up to 2**53 ns, or 10 µs ticks up to year 2200 (iter_log's timestamp range)
        top = (1 << 53) if tflags == 2 else 5 * 10**14
        ts = int(rng.integers(0, top)) if k % 7 == 0 else int(rng.integers(0, 10**12))
        objs.append(
            _can_object(
                tflags,
                ts,
                int(rng.integers(0, 1 << 32)),
                int(rng.integers(0, 16)),
                rng.integers(0, 256, 8, dtype=np.uint8).tobytes(),
                typ=1 if k % 3 else 86,
            )
        )
    p = tmp_path / "hand.blf"
    _blf_by_hand(p, objs)
    chunks = list(iter_log(p, columns=True))
    assert all(type(c) is MessageColumns for c in chunks)
    _same(_flat(chunks), list(can.BLFReader(str(p))))


def test_cut_file_same_messages_and_sentence(tmp_path):
    counts, dt = synth.angles(20000, seed=2)
    p = tmp_path / "ok.blf"
    synth.write_can_capture(p, synth.frames(counts, dt, 1, mask=0xFFFF))
    cut = tmp_path / "cut.blf"
    cut.write_bytes(p.read_bytes()[: p.stat().st_size * 2 // 3])
    for f in (p, cut):
        d1, d2 = [], []
        mine = _flat(iter_log(f, defects=d1, columns=True))
        ref = [m for b in iter_log(f, defects=d2) for m in b]
        _same(mine, ref)
        assert d1 == d2
    assert d1 and "truncated" in d1[0]


def _replay_both(path, monkeypatch, **kw):
    opt = ReplayOptions(**kw)
    fast = replay_file(path, opt)
    monkeypatch.setattr(replay_sources.CanLogInput, "columns", False)
    slow = replay_file(path, opt)
    monkeypatch.undo()
    return fast, slow


def test_replay_equal_bit_for_bit(tmp_path, monkeypatch):
    """A log with DeviceInfo, other ids, error and remote frames, a bad E2E CRC and a
    lost message: the columns' replay equals the message objects' in every column and
    in the summary."""
    counts, dt = synth.angles(12000, seed=4)
    units = synth.frames(counts, dt, 1, mask=0xFFFF)
    del units[7000]  # a lost message: a gap
    extra = [
        can.Message(timestamp=0.5 + k * 0.31, arbitration_id=0x123, data=b"\x01\x02")
        for k in range(30)
    ]
    extra += [
        can.Message(timestamp=1.01, is_error_frame=True),
        can.Message(timestamp=2.02, arbitration_id=0x100, is_remote_frame=True),
    ]
    p = tmp_path / "rec.blf"
    msgs = synth.can_messages(units)
    bad = msgs[5000]
    bad.data = bytearray(bad.data)
    bad.data[5] ^= 0x10  # a bit flip: E2E CRC fails
    msgs = sorted([*msgs, *extra], key=lambda m: m.timestamp)
    with can.BLFWriter(str(p)) as w:
        for m in msgs:
            w.on_message_received(m)
    fast, slow = _replay_both(p, monkeypatch)
    assert len(fast) > 9000
    assert fast.summary["decoder"]["bad_crc"] == 1
    for k in ("sample_index", "time", "alpha_0h", "acceleration", "flags", "missing"):
        np.testing.assert_array_equal(fast.columns[k], slow.columns[k])
    a, b = dict(fast.summary), dict(slow.summary)
    for k in ("elapsed_s", "samples_per_s"):
        a.pop(k), b.pop(k)
    assert a == b
