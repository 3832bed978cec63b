"""Real logs from other tools, bad input, DBC signals: a clean result or one clear
sentence with a non-zero exit, never a traceback."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from accel_rt.cli import main
from accel_rt.replay import ReplayOptions, replay_file, synth
from accel_rt.replay.decode import SerialBulkDecoder
from firmware_protocol import Output, SerialDecoder, encode_serial

ROOT = Path(__file__).resolve().parent.parent
REAL = ROOT.parent / "shared" / "realworld" / "can-logs"
EXAMPLES = ROOT / "docs" / "examples"
REAL_FILES = sorted(p for p in REAL.glob("*") if p.suffix != ".md") if REAL.is_dir() else []
needs_real = pytest.mark.skipif(not REAL_FILES, reason="../shared/realworld/can-logs absent")


def _one_sentence(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("accel-rt replay:")]
    assert "Traceback" not in err
    assert len(lines) == 1, err
    return lines[0]


@needs_real
@pytest.mark.parametrize("path", REAL_FILES, ids=lambda p: p.name)
def test_every_real_log_gets_a_clean_message(path, capsys):
    rc = main(["replay", str(path)])
    err = capsys.readouterr().err
    line = _one_sentence(err)
    assert rc == 1
    assert f"in {path.name}" in line and "ids seen:" in line
    assert "no frames with id 0x100 or 0x101" in line


@needs_real
def test_a_directory_of_real_logs_in_parallel(capsys):
    rc = main(["replay", str(REAL), "--jobs", "2"])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err
    assert len([ln for ln in err.splitlines() if ln.startswith("accel-rt replay:")]) == len(
        REAL_FILES
    )
    assert (
        "no frames with id 0x100 or 0x101 (accel-rt samples, base 0x100) in "
        "issue_1256.asc (ids seen: 0x10, 0x11, 0x12, 0x64, 0x65, 0x66" in err
    )
    assert (
        "logfile.asc (ids seen: 0x300, 0x4EE, 0x6F8, 0x6F9, 0x18EBFF00; skipped: "
        "4 error frames, 2 CAN FD frames not ours" in err
    )


@needs_real
def test_issue_1256_with_a_dbc_angle_signal(tmp_path, capsys):
    out = tmp_path / "e.csv"
    summary = tmp_path / "s.json"
    rc = main(
        [
            "replay",
            str(REAL / "issue_1256.asc"),
            "--config",
            str(EXAMPLES / "issue_1256.toml"),
            "--dbc",
            str(EXAMPLES / "issue_1256.dbc"),
            "--dbc-message",
            "Inclinometer_Angle",
            "--dbc-angle",
            "Angle",
            "--csv",
            str(out),
            "--summary-json",
            str(summary),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "jitter rms" in err and "time gaps" in err
    import json

    s = json.loads(summary.read_text())
    assert s["frames_used"] == 795 and s["skipped"] == {"foreign_id": 662}
    t = s["timing"]
    assert 0.0099 < t["interval_median_s"] < 0.0101
    assert t["time_gaps"] > 100 and t["jitter_rms_s"] > 0
    assert s["estimates"] == 795 - 100 + 1
    assert out.read_text().splitlines()[0].startswith("sample_index,time,alpha_h")


@needs_real
def test_dbc_whose_id_is_absent(tmp_path, capsys):
    dbc = tmp_path / "other.dbc"
    dbc.write_text((EXAMPLES / "issue_1256.dbc").read_text().replace("BO_ 100 ", "BO_ 1000 "))
    rc = main(
        [
            "replay",
            str(REAL / "issue_1256.asc"),
            "--dbc",
            str(dbc),
            "--dbc-message",
            "Inclinometer_Angle",
            "--dbc-angle",
            "Angle",
        ]
    )
    line = _one_sentence(capsys.readouterr().err)
    assert rc == 1
    assert "no frames with id 0x3E8 (Inclinometer_Angle) in issue_1256.asc (ids seen: 0x10" in line


@pytest.mark.parametrize("case", ["garbage", "no_signal", "no_message", "missing"])
def test_wrong_dbc(tmp_path, capsys, case):
    log = tmp_path / "a.asc"
    log.write_text("date Tue May 27 04:09:35.000 pm 2014\nbase hex  timestamps absolute\n")
    dbc = tmp_path / "x.dbc"
    text = (EXAMPLES / "issue_1256.dbc").read_text()
    sig, msg = "Angle", "Inclinometer_Angle"
    if case == "garbage":
        dbc.write_text("this is not a DBC file {{{\n")
    elif case == "no_signal":
        dbc.write_text(text)
        sig = "Tilt"
    elif case == "no_message":
        dbc.write_text(text)
        msg = "Nope"
    rc = main(["replay", str(log), "--dbc", str(dbc), "--dbc-message", msg, "--dbc-angle", sig])
    line = _one_sentence(capsys.readouterr().err)
    assert rc == 2
    assert {
        "garbage": "cannot read the DBC",
        "no_signal": "no signal 'Tilt'",
        "no_message": "no message 'Nope'",
        "missing": "cannot read the DBC",
    }[case] in line


def _capture(tmp_path, n=3000, per=10):
    counts, dt = synth.angles(n, seed=11)
    return counts, dt, synth.frames(counts, dt, per)


def test_bad_inputs(tmp_path, capsys):
    counts, dt, units = _capture(tmp_path)
    blf = tmp_path / "ok.blf"
    synth.write_can_capture(blf, synth.frames(counts, dt, 1, mask=0xFFFF))
    cut = tmp_path / "cut.blf"
    cut.write_bytes(blf.read_bytes()[: blf.stat().st_size // 2])
    unknown = tmp_path / "x.xyz"
    unknown.write_bytes(b"hello")
    badgz = tmp_path / "bad.asc.gz"
    badgz.write_bytes(b"\x1f\x8b\x08garbage")
    badcap = tmp_path / "bad.artcap"
    badcap.write_bytes(b"not a capture at all")
    badblf = tmp_path / "bad.blf"
    badblf.write_bytes(b"LOGG" + bytes(100))
    # a truncated log is replayed as far as it is readable, and said (exit 4)
    assert main(["replay", str(cut)]) == 4
    line = _one_sentence(capsys.readouterr().err)
    assert f"{cut} is truncated after " in line, line
    cases = {
        unknown: "unknown log format '.xyz'",
        tmp_path / "missing.asc": "no such file",
        badgz: "cannot read",
        badcap: "not an accel-rt serial capture",
        badblf: "bad.blf",
    }
    for path, words in cases.items():
        rc = main(["replay", str(path)])
        line = _one_sentence(capsys.readouterr().err)
        assert rc == 2, (path, line)
        assert words in line, (path, line)


def test_gzip_asc_and_other_suffixes(tmp_path, capsys):
    counts, dt = synth.angles(2600, seed=4)
    units = synth.frames(counts, dt, 1, mask=0xFFFF)
    ref = None
    for suffix in (".asc", ".log", ".trc", ".csv"):
        p = tmp_path / f"c{suffix}"
        synth.write_can_capture(p, units)
        r = replay_file(p, ReplayOptions(hop=50))
        if ref is None:
            ref = r
        assert np.array_equal(r.columns["sample_index"], ref.columns["sample_index"]), suffix
        np.testing.assert_allclose(
            r.columns["acceleration"], ref.columns["acceleration"], rtol=1e-12
        )
    gz = tmp_path / "c.asc.gz"
    gz.write_bytes(gzip.compress((tmp_path / "c.asc").read_bytes()))
    r = replay_file(gz, ReplayOptions(hop=50))
    assert np.array_equal(r.columns["acceleration"], ref.columns["acceleration"])


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled_scan", "python_scan"])
def test_bulk_serial_decode_is_the_live_decoder(tmp_path, compiled, monkeypatch):
    """Frame for frame, record for record, counter for counter (with the compiled frame
    scan, and with the pure-Python one used when numba is not installed)."""
    import accel_rt.replay.decode as dec_mod

    if not compiled:
        monkeypatch.setattr(dec_mod, "_SCANNER", None)
    counts, dt, units = _capture(tmp_path, 4000)
    units.insert(50, (units[50][0], [Output(1, 2, 3, 0.5, 0.25, 2)]))
    recs = []
    rng = np.random.default_rng(0)
    for k, (_, fr) in enumerate(units):
        data = bytearray(b"".join(encode_serial(f) for f in fr))
        if k % 37 == 5:
            data[int(rng.integers(len(data)))] ^= 1 << int(rng.integers(8))
        if k % 53 == 7:
            data = b"\xa5\x5a\x02junk" + data
        if k % 11 == 3:  # a read that ends mid-frame
            cut = int(rng.integers(1, len(data)))
            recs += [bytes(data[:cut]), bytes(data[cut:])]
            continue
        recs.append(bytes(data))
    recs.append(b"\xa5\x5a\x02\x00\x30")  # cut off by the end of the capture
    live = SerialDecoder()
    want = []
    for r, chunk in enumerate(recs):
        want += [(r, it) for it in live.feed(chunk)]
    want += [(len(recs) - 1, it) for it in live.flush()]
    bulk = SerialBulkDecoder()
    ends = np.cumsum([len(c) for c in recs])
    got = bulk.decode(b"".join(recs), ends)
    got += [(len(recs) - 1, it) for it in bulk.flush()]
    assert bulk.fast_frames > 300 and bulk.slow_records > 10

    def norm(it):
        return (
            type(it).__name__,
            tuple(np.asarray(it.angles).tolist()) if hasattr(it, "angles") else it,
        )

    assert [(r, norm(i)) for r, i in got] == [(r, norm(i)) for r, i in want]
    assert bulk.stats() == live.stats.as_dict()


def test_serial_capture_in_pieces_equals_one_piece(tmp_path, monkeypatch):
    """A long capture is decoded in pieces (a frame may be cut between two): the same
    estimates, flags and counters as in one piece."""
    import accel_rt.replay.capture_input as src

    counts, dt, units = _capture(tmp_path, 6000)
    recs = []
    for _, fr in units:
        data = b"".join(encode_serial(f) for f in fr)
        cut = len(data) // 3  # every frame split over two reads
        recs += [data[:cut], data[cut:]]
    from accel_rt.drivers import SerialCapture

    path = tmp_path / "pieces.artcap"
    cap = SerialCapture(path)
    for k, r in enumerate(recs):
        cap.put(1000.0 + k * 1e-3, r)
    cap.close()
    one = replay_file(path, ReplayOptions())
    monkeypatch.setattr(src, "SEGMENT_BYTES", 777)  # pieces cut inside frames
    many = replay_file(path, ReplayOptions())
    for k in one.columns.keys():
        assert np.array_equal(one.columns[k], many.columns[k]), k
    assert one.summary["decoder"] == many.summary["decoder"]
    assert one.summary["pipeline"] == many.summary["pipeline"]
    assert len(one) > 3000
