"""Truncated and damaged python-can logs, one rule for every format (issue 11, point 6):
what is readable is used, then one sentence "FILE is truncated after M messages (…)";
replay exits 4, calibrate too; unusable timestamps are a counted defect, never a
traceback. Real files: python-can's own writers, cut at byte offsets."""

from __future__ import annotations

import gzip
import math

import can
import numpy as np
import pytest

from accel_rt.cli import main
from accel_rt.replay import COLUMNS, ReplayOptions, replay_file, synth
from accel_rt.replay.logs import ReplayInputError, iter_log
from accel_rt.replay.sources import iter_log as old_iter_log
from firmware_protocol import CanEncoder, CanLayout

FORMATS = ["asc", "blf", "log", "trc", "csv", "db", "asc.gz", "log.gz", "trc.gz", "csv.gz"]
TEXT = ("asc", "log", "trc", "csv")


def _write(path, msgs) -> None:
    with can.Logger(str(path)) as log:
        for m in msgs:
            log.on_message_received(m)


def _mixed(n: int):
    rng = np.random.default_rng(5)
    out = []
    for i in range(n):
        ext = bool(i % 7 == 3)
        out.append(
            can.Message(
                timestamp=1.7e9 + i * 1e-3,
                arbitration_id=int(rng.integers(0, 0x7FF)) | (0x1000000 if ext else 0),
                is_extended_id=ext,
                data=bytes(rng.integers(0, 256, int(rng.integers(0, 9))).tolist()),
            )
        )
    return out


def _key(m):
    ts = round(m.timestamp, 6) if isinstance(m.timestamp, float) else m.timestamp
    return (ts, m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id)


def _read(path):
    defects: list = []
    msgs = [m for buf in iter_log(path, 64, defects) for m in buf]
    return msgs, defects


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_reader_keeps_the_readable_prefix_and_says_so(tmp_path, fmt):
    full = tmp_path / f"full.{fmt}"
    _write(full, _mixed(300))
    ref, d = _read(full)
    assert len(ref) == 300 and d == []
    ref = [_key(m) for m in ref]
    data = full.read_bytes()
    rng = np.random.default_rng(len(data))
    cuts = sorted({*rng.integers(len(data) // 3, len(data), 14).tolist(), len(data) - 1})
    told = 0  # cuts that were refused or reported
    for cut in cuts:
        p = tmp_path / f"cut.{fmt}"
        p.write_bytes(data[:cut])
        try:
            msgs, defects = _read(p)
        except ReplayInputError as exc:  # only when nothing at all was readable
            assert "truncated before its first message" in str(exc) or "not a readable" in str(
                exc
            ), (cut, exc)
            told += 1
            continue
        got = [_key(m) for m in msgs]
        if fmt != "db":  # SQLite reads a cut file's missing pages as zeros: it is told
            assert got == ref[: len(got)], (fmt, cut)
        cut_lines = [x for x in defects if "is truncated after" in x]
        if cut_lines:
            told += 1
            assert cut_lines == [
                f"{p} is truncated after {len(got)} messages "
                f"{cut_lines[0].split(' messages ', 1)[1]}"
            ]
        else:  # silent only where no reader can know: a text log cut at a line end
            assert fmt in TEXT and data[:cut].endswith(b"\n"), (fmt, cut, len(got))
            assert len(got) < 300
    assert told >= len(cuts) // 2


def test_a_cut_line_is_not_a_message(tmp_path):
    """python-can parses a cut final .log/.asc line as a (wrong) message: dropped here,
    and the byte said."""
    for fmt in ("log", "asc", "csv"):
        full = tmp_path / f"f.{fmt}"
        _write(full, _mixed(50))
        text = full.read_bytes()
        end = text.rstrip(b"\n").rfind(b"\n") + 1  # start of the last line
        cut = tmp_path / f"c.{fmt}"
        cut.write_bytes(text[: end + 20])
        if fmt == "asc":  # the last line is the footer: cut the last message's line
            end = text[: end - 1].rfind(b"\n") + 1
            cut.write_bytes(text[: end + 20])
        msgs, defects = _read(cut)
        assert len(msgs) == 49
        assert defects == [
            f"{cut} is truncated after 49 messages (an incomplete last line "
            f"at byte {end} of {end + 20})"
        ]


def test_sources_reexports_the_reader():
    assert old_iter_log is iter_log


def test_unusable_timestamps_are_counted_not_fatal(tmp_path):
    msgs = _mixed(40)
    bad = {3: math.nan, 4: math.inf, 10: -5.0, 30: 1e12}
    for k, t in bad.items():
        msgs[k].timestamp = t
    # python-can's .log writer already replaces a negative timestamp (by its start time)
    for fmt, n in (("csv", 4), ("log", 3)):
        p = tmp_path / f"t.{fmt}"
        _write(p, msgs)
        defects: list = []
        it = iter_log(p, 8, defects)
        got = [m for buf in it for m in buf]
        assert len(got) == 40 and it.bad_timestamps == n and it.first_bad_timestamp == 4
        ts = [m.timestamp for m in got]
        assert ts[3] == ts[4] == ts[2] and ts[30] == ts[29]
        assert ts[10] == ts[9] or fmt == "log"
        assert all(0 <= t <= 7.3e9 for t in ts)
        assert defects == [
            f"{p}: {n} messages with unusable timestamps (first at message 4; "
            "not finite, negative or after 2200: given the previous "
            "message's time)"
        ]


# -- replay and calibrate on real accel-rt logs ------------------------------------------


def _accel_msgs(n=4000, seed=7):
    counts, dt = synth.angles(n, seed=seed)
    enc = CanEncoder(CanLayout())
    out = []
    for t, fr in synth.frames(counts, dt, 1, mask=0xFFFF):
        for f in fr:
            for m in enc.encode_messages(f):
                m.timestamp = t
                out.append(m)
    return out


def _lines(err: str, cmd: str = "replay") -> list:
    assert "Traceback" not in err
    return [ln for ln in err.splitlines() if ln.startswith(f"accel-rt {cmd}:")]


@pytest.mark.parametrize(
    "fmt,exact", [("blf", False), ("asc", False), ("log.gz", False), ("blf", True)]
)
def test_replay_of_a_truncated_log_is_its_readable_prefix(tmp_path, capsys, fmt, exact):
    msgs = _accel_msgs()
    full = tmp_path / f"full.{fmt}"
    _write(full, msgs)
    data = full.read_bytes()
    cut = tmp_path / f"cut.{fmt}"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    m = sum(len(b) for b in iter_log(cut))
    assert 2500 < m < len(msgs)
    prefix = tmp_path / f"prefix.{fmt}"
    _write(prefix, msgs[:m])
    extra = ["--exact"] if exact else []
    a, b = tmp_path / "cut.csv", tmp_path / "prefix.csv"
    assert main(["replay", str(cut), "--csv", str(a), *extra]) == 4
    (line,) = _lines(capsys.readouterr().err)
    assert line.startswith(f"accel-rt replay: {cut} is truncated after {m} messages (")
    assert main(["replay", str(prefix), "--csv", str(b), *extra]) == 0
    assert _lines(capsys.readouterr().err) == []
    assert a.read_text() == b.read_text()
    assert len(a.read_text().splitlines()) > 500
    r = replay_file(cut, ReplayOptions(exact=exact))
    assert r.summary["defects"] == [line.removeprefix("accel-rt replay: ")]


def test_replay_exit_status_is_the_worst_file(tmp_path, capsys):
    msgs = _accel_msgs(3000)
    good, cut, head = tmp_path / "good.blf", tmp_path / "cut.blf", tmp_path / "head.blf"
    _write(good, msgs)
    cut.write_bytes(good.read_bytes()[:-100])
    head.write_bytes(good.read_bytes()[:60])  # not even the file header: refused
    assert main(["replay", str(good), str(cut), "--jobs", "1"]) == 4
    assert len(_lines(capsys.readouterr().err)) == 1
    assert main(["replay", str(head)]) == 2
    (line,) = _lines(capsys.readouterr().err)
    assert "head.blf" in line


def test_replay_with_unusable_timestamps(tmp_path, capsys):
    msgs = _accel_msgs(3000)
    clean = tmp_path / "clean.csv"
    _write(clean, msgs)
    msgs[1500].timestamp = math.inf
    msgs[1600].timestamp = -1.0
    p = tmp_path / "inf.csv"
    _write(p, msgs)
    assert main(["replay", str(p)]) == 4
    (line,) = _lines(capsys.readouterr().err)
    assert line == (
        f"accel-rt replay: {p}: 2 messages with unusable timestamps (first at "
        "message 1501; not finite, negative or after 2200: given the previous "
        "message's time)"
    )
    r, c = replay_file(p), replay_file(clean)
    for k in COLUMNS:
        if k != "time":
            assert np.array_equal(r.columns[k], c.columns[k], equal_nan=True), k
    assert np.isfinite(r.columns["time"]).all()


def test_calibrate_reads_a_truncated_log_like_replay(tmp_path, capsys):
    from accel_rt import sim

    rd = sim.simulate(
        6000,
        1e-3,
        2 * np.pi * 5.0,
        amplitude=np.deg2rad(2),
        phase=0.3,
        xi=2e-3,
        acceleration=0.3,
        k_alpha=100.0,
        lsb=1e-9,
        seed=31,
        sigma_white=1e-6,
        sigma_ar1=5e-7,
        rho=0.95,
    )
    counts = np.rint(rd.angle / 1e-9).astype(np.int64)
    enc = CanEncoder(CanLayout())
    msgs = []
    for t, fr in synth.frames(counts, 1e-3, 1, mask=0xFFFF):
        for f in fr:
            for m in enc.encode_messages(f):
                m.timestamp = t
                msgs.append(m)
    full = tmp_path / "r.blf"
    _write(full, msgs)
    cut = tmp_path / "cut.blf"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.75)])
    m = sum(len(b) for b in iter_log(cut))
    prefix = tmp_path / "prefix.blf"
    _write(prefix, msgs[:m])
    o1, o2 = tmp_path / "a.toml", tmp_path / "b.toml"
    assert main(["calibrate", "ringdown", str(cut), "--out", str(o1)]) == 4
    (line,) = _lines(capsys.readouterr().err, "calibrate")
    assert line.startswith(f"accel-rt calibrate: {cut} is truncated after {m} messages (")
    assert main(["calibrate", "ringdown", str(prefix), "--out", str(o2)]) == 0
    assert _lines(capsys.readouterr().err, "calibrate") == []
    assert o1.read_text().splitlines()[1:] == o2.read_text().splitlines()[1:]
    # the gzip text log the same way
    gz = tmp_path / "r.log.gz"
    _write(tmp_path / "r.log", msgs)
    raw = gzip.compress((tmp_path / "r.log").read_bytes())
    gz.write_bytes(raw[: int(len(raw) * 0.75)])
    assert main(["calibrate", "ringdown", str(gz), "--out", str(o1)]) == 4
    (line,) = _lines(capsys.readouterr().err, "calibrate")
    assert f"{gz} is truncated after" in line and "compressed data ends early" in line
