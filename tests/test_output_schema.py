"""One output schema, one clock, full precision: the live --csv of a run against the
emulator and the replay CSV of its capture are the same bytes; the live JSON lines carry
the same fields; the replay CSV text does not depend on optional packages."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from accel_rt.cli import main
from accel_rt.drivers.sinks import COLUMNS as LIVE_COLUMNS
from accel_rt.drivers.sinks import csv_text
from accel_rt.replay import ReplayOptions, replay_file, synth, write_csv
from accel_rt.replay.engine import COLUMNS

CFG = '[estimator]\nwindow = 200\ncompensation = "refined"\nmax_gap = 20\n'


def test_one_column_tuple():
    assert LIVE_COLUMNS == COLUMNS


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """`accel-rt run` against `accel-rt emulate` (both subprocesses, a real pty)."""
    d = tmp_path_factory.mktemp("live")
    (d / "c.toml").write_text(CFG)
    link = d / "sensor"
    emu = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "accel_rt.cli",
            "emulate",
            "--config",
            str(d / "c.toml"),
            "--link",
            str(link),
            "--duration",
            "30",
            "--quiet",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = emu.stdout.readline()
        assert str(link) in line, line + emu.stderr.read()
        host = subprocess.run(
            [
                sys.executable,
                "-m",
                "accel_rt.cli",
                "run",
                "--serial",
                str(link),
                "--config",
                str(d / "c.toml"),
                "--capture",
                str(d / "c.artcap"),
                "--csv",
                str(d / "live.csv"),
                "--jsonl",
                str(d / "live.jsonl"),
                "--duration",
                "3",
                "--summary-json",
                str(d / "s.json"),
            ],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        emu.terminate()
        try:
            emu.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            emu.kill()
    assert host.returncode == 0, host.stderr
    return d


def test_live_csv_equals_replay_csv(live_run):
    d = live_run
    assert (
        main(
            [
                "replay",
                str(d / "c.artcap"),
                "--config",
                str(d / "c.toml"),
                "--csv",
                str(d / "replay.csv"),
            ]
        )
        == 0
    )
    live = (d / "live.csv").read_bytes()
    rep = (d / "replay.csv").read_bytes()
    n = live.count(b"\n") - 1
    s = json.loads((d / "s.json").read_text())
    assert n == s["outputs"] > 1000
    assert live == rep  # `diff live.csv replay.csv` is empty
    from accel_rt.drivers.capture import scan_capture

    sc = scan_capture((d / "c.artcap").read_bytes(), "c.artcap")
    assert (s["capture_records"], s["capture_bytes"]) == (len(sc.offs), sum(sc.lens))
    assert s["capture_records_lost"] == 0 and not sc.defects()


def test_live_jsonl_has_the_csv_fields(live_run):
    d = live_run
    recs = [json.loads(x) for x in (d / "live.jsonl").read_text().splitlines()]
    outs = [r for r in recs if r["type"] == "output"]
    rows = list(csv.DictReader((d / "live.csv").open()))
    assert len(outs) == len(rows)
    assert list(outs[0])[1 : 1 + len(COLUMNS)] == list(COLUMNS)
    for k in COLUMNS:  # the same values (shortest round-trip text in both)
        assert [str(r[k]) for r in outs] == [x[k] for x in rows], k
    t = np.array([r["time"] for r in outs])
    assert abs(t[-1] - time.time()) < 120  # Unix time of the host receive
    assert np.all(np.diff(t) >= 0)


def test_replay_csv_text_without_pyarrow(tmp_path, monkeypatch):
    """The CSV text is Python's repr of each float whether or not pyarrow is there."""
    import accel_rt.replay.report as report

    (tmp_path / "c.toml").write_text("[estimator]\nwindow = 200\n")
    counts, dt = synth.angles(1500, seed=3)
    synth.write_serial_capture(tmp_path / "a.artcap", synth.frames(counts, dt, 10))
    r = replay_file(tmp_path / "a.artcap", ReplayOptions(config=str(tmp_path / "c.toml")))
    write_csv(r, tmp_path / "a.csv")
    monkeypatch.setattr(report, "have_pyarrow", lambda: False)
    write_csv(r, tmp_path / "b.csv")
    a = (tmp_path / "a.csv").read_text()
    assert a == (tmp_path / "b.csv").read_text()
    row = a.splitlines()[1].split(",")
    c = r.columns
    want = [str(int(c["sample_index"][0]))] + [
        repr(float(c[k][0])) if k not in ("flags", "missing", "mismatch") else str(int(c[k][0]))
        for k in COLUMNS[1:]
    ]
    assert row == want
    assert np.array_equal(
        r.columns["phase"], np.array([float(x.split(",")[7]) for x in a.splitlines()[1:]])
    )


def test_csv_text_round_trips_and_marks_non_finite():
    cols = {k: np.array([0.1, 7.3e-06, -0.0, np.nan, np.inf]) for k in COLUMNS}
    for k in ("sample_index", "flags", "missing"):
        cols[k] = np.arange(5)
    rows = csv_text(cols).splitlines()
    assert rows[1].split(",")[1:3] == ["7.3e-06", "7.3e-06"]
    assert rows[2].split(",")[1] == "-0.0"
    assert rows[3].split(",")[1] == "nan" and rows[4].split(",")[1] == "inf"
    x = np.random.default_rng(0).standard_normal(1000) * 1e-7
    cols = dict(
        cols,
        time=x,
        sample_index=np.arange(1000),
        flags=np.zeros(1000, int),
        missing=np.zeros(1000, int),
    )
    cols = {k: (v if len(v) == 1000 else np.resize(v, 1000)) for k, v in cols.items()}
    back = np.array([float(r.split(",")[1]) for r in csv_text(cols).splitlines()])
    assert np.array_equal(back, x)


def test_csv_bytes_through_pyarrow_equal_the_python_text():
    pytest.importorskip("pyarrow")
    from accel_rt.drivers.sinks import csv_bytes

    rng = np.random.default_rng(5)
    n = 50000

    def col():
        v = rng.standard_normal(n) * 10.0 ** rng.integers(-12, 20, n)
        sp = rng.random(n)
        v[sp < 0.02] = 0.0
        v[(sp > 0.02) & (sp < 0.03)] = -0.0
        v[(sp > 0.03) & (sp < 0.04)] = np.nan
        m = (sp > 0.04) & (sp < 0.05)
        v[m] = np.round(v[m])
        m = (sp > 0.05) & (sp < 0.06)
        v[m] = rng.integers(1, 9, m.sum()) * 10.0 ** rng.integers(-9, -3, m.sum())
        m = (sp > 0.06) & (sp < 0.07)
        v[m] = np.inf * np.sign(v[m])
        m = (sp > 0.07) & (sp < 0.1)
        v[m] = rng.integers(-(10**15), 10**15, m.sum()) / 10.0 ** rng.integers(0, 18, m.sum())
        return v

    cols = {k: col() for k in COLUMNS}
    for k in ("sample_index", "flags", "missing"):
        cols[k] = rng.integers(-(10**12), 10**12, n)
    assert csv_bytes(cols) == csv_text(cols).encode()
    assert csv_bytes(cols, 100, 9000) == csv_text(cols, 100, 9000).encode()
