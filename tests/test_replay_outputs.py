"""Replay outputs: CSV/Parquet columns, the Output frames as a CAN log and on a bus, the
plot, the Allan deviation against allantools, deterministic parallel runs."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from accel_rt.cli import main
from accel_rt.replay import (
    COLUMNS,
    ReplayOptions,
    acceleration_adev,
    replay_file,
    replay_files,
    synth,
    write_csv,
)
from firmware_protocol import CanDecoder, Output

CFG = "[estimator]\nwindow = 200\n"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    (d / "cfg.toml").write_text(CFG)
    counts, dt = synth.angles(3000, seed=9)
    synth.write_serial_capture(d / "a.artcap", synth.frames(counts, dt, 10))
    synth.write_can_capture(d / "b.blf", synth.frames(counts[:2500], dt, 1, mask=0xFFFF))
    return d


def test_csv_columns_and_lossless_values(files, tmp_path):
    r = replay_file(files / "a.artcap", ReplayOptions(config=str(files / "cfg.toml")))
    out = tmp_path / "e.csv"
    write_csv(r, out)
    rows = list(csv.DictReader(out.open()))
    assert tuple(rows[0]) == COLUMNS
    assert len(rows) == len(r) == 3000 - 200 + 1
    for k in ("acceleration", "alpha_h", "phase", "time"):
        assert np.array_equal(np.array([float(x[k]) for x in rows]), r.columns[k]), k
    assert {int(x["flags"]) for x in rows} == {2}  # TRACKING


def test_parquet(files, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    out = tmp_path / "e.parquet"
    assert (
        main(
            [
                "replay",
                str(files / "a.artcap"),
                "--config",
                str(files / "cfg.toml"),
                "--parquet",
                str(out),
            ]
        )
        == 0
    )
    t = pq.read_table(out)
    assert tuple(t.column_names) == COLUMNS and t.num_rows == 2801


def test_can_log_of_output_frames(files, tmp_path):
    import can

    out = tmp_path / "out.blf"
    assert (
        main(
            [
                "replay",
                str(files / "b.blf"),
                "--config",
                str(files / "cfg.toml"),
                "--can-log",
                str(out),
                "--hop",
                "10",
            ]
        )
        == 0
    )
    r = replay_file(files / "b.blf", ReplayOptions(config=str(files / "cfg.toml"), hop=10))
    dec = CanDecoder()
    frames = [f for m in can.LogReader(str(out)) for f in dec.feed(m) if type(f) is Output]
    assert len(frames) == len(r)
    got = np.array([f.acceleration_nms2 for f in frames]) * 1e-9
    np.testing.assert_allclose(got, r.columns["acceleration"], atol=1e-9)
    assert [f.flags for f in frames] == r.columns["flags"].tolist()


def test_publish_on_a_virtual_bus_at_recorded_pace(files):
    import can

    rx = can.Bus(interface="virtual", channel="replay-test", receive_own_messages=False)
    try:
        rc = main(
            [
                "replay",
                str(files / "b.blf"),
                "--config",
                str(files / "cfg.toml"),
                "--hop",
                "250",
                "--publish",
                "--realtime",
                "-i",
                "virtual",
                "-c",
                "replay-test",
            ]
        )
        assert rc == 0
        got = []
        while (m := rx.recv(0.2)) is not None:
            got.append(m)
    finally:
        rx.shutdown()
    dec = CanDecoder()
    outs = [f for m in got for f in dec.feed(m) if type(f) is Output]
    assert len(outs) == (2500 - 200) // 250 + 1


def test_plot_and_allan_deviation(files, tmp_path):
    pytest.importorskip("matplotlib")
    allantools = pytest.importorskip("allantools")
    png = tmp_path / "p.png"
    assert (
        main(
            [
                "replay",
                str(files / "a.artcap"),
                "--config",
                str(files / "cfg.toml"),
                "--plot",
                str(png),
            ]
        )
        == 0
    )
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    r = replay_file(files / "a.artcap", ReplayOptions(config=str(files / "cfg.toml")))
    ad = acceleration_adev(r)
    tau, dev, _, _ = allantools.oadev(
        r.columns["acceleration"], rate=1 / r.delta0, data_type="freq", taus=ad.tau
    )
    np.testing.assert_allclose(tau, ad.tau)
    np.testing.assert_allclose(dev, ad.adev, rtol=1e-9)


def test_several_files_in_parallel_are_deterministic(files, tmp_path):
    opt = ReplayOptions(config=str(files / "cfg.toml"))
    paths = [files / "a.artcap", files / "b.blf", files / "a.artcap"]
    one = replay_files(paths, opt, jobs=1)
    two = replay_files(paths, opt, jobs=2)
    assert [p for p, *_ in one] == [str(p) for p in paths] == [p for p, *_ in two]
    for (_, r1, *_), (_, r2, *_) in zip(one, two, strict=True):
        for k in COLUMNS:
            assert np.array_equal(r1.columns[k], r2.columns[k])
    d = tmp_path / "out"
    assert (
        main(
            [
                "replay",
                str(files / "a.artcap"),
                str(files / "b.blf"),
                "--config",
                str(files / "cfg.toml"),
                "--csv",
                str(d),
                "--summary-json",
                str(d),
            ]
        )
        == 0
    )
    assert sorted(p.name for p in d.iterdir()) == [
        "a.artcap.csv",
        "a.artcap.summary.json",
        "b.blf.csv",
        "b.blf.summary.json",
    ]


def test_summary_counts(files, capsys):
    assert main(["replay", str(files / "b.blf"), "--config", str(files / "cfg.toml")]) == 0
    err = capsys.readouterr().err
    assert "b.blf (can, fast): read" in err and "2301 estimates" in err
    assert "jitter rms" in err and "gaps 0" in err
