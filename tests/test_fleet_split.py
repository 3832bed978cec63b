"""One long serial capture cut in time (issue 17, item 2): pieces replayed in parallel and
stitched give the plain replay's result BIT FOR BIT — every column, the Output frames,
every counter of the summary — also with a masked gap at a cut, a restart inside a
piece's warm-up, a run of invalid samples across a cut, and a restart the planner did
not know of (the cuts are then re-run as one piece, and still exact). A piece placed
off the lcm(C, ⌊K/2⌋, hop) grid is only within ~1e-16 (the grid is what makes it exact).
The pieces run in this process (``run_local``), in a process pool (``--jobs``) and on a
real LocalCluster, whose output files are compared byte for byte with the plain replay's.

K = 256 here, so L = lcm(8192, 128, 1) = 8192 samples: 50 000 samples make 4 pieces."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from accel_rt.cli import main
from accel_rt.config import load_config
from accel_rt.replay import ReplayOptions, engine, replay_file, synth
from accel_rt.replay.split import (
    _joins,
    alignment,
    parse_split,
    plan_split,
    replay_piece,
    replay_split,
    run_local,
    split_pieces,
)
from firmware_protocol import SampleBlock

CFG = "[estimator]\nwindow = 256\nmax_gap = 20\n"
N = 50_000
L = 8192
K = 256
CLOCK = ("elapsed_s", "samples_per_s")


def _write(path: Path, drop=(), invalid=(), n=N, seed=11) -> Path:
    """A capture of n samples in frames of 10 (each record cut in two: frames cross
    records); ``drop`` [lo, hi) sample ranges lost (a gap), ``invalid`` ranges flagged
    invalid."""
    counts, dt = synth.angles(n, seed=seed)
    status = np.ones(n, np.int64)
    for lo, hi in invalid:
        status[lo:hi] = 0
    units = synth.frames(counts, dt, 10, status=status)
    keep = []
    for t, fr in units:
        fr = [
            f
            for f in fr
            if not (type(f) is SampleBlock and any(lo <= f.first_index < hi for lo, hi in drop))
        ]
        if fr:
            keep.append((t, fr))
    synth.write_serial_capture(path, keep, split=33)
    return path


@pytest.fixture(scope="module")
def d(tmp_path_factory):
    d = tmp_path_factory.mktemp("split")
    (d / "cfg.toml").write_text(CFG)
    return d


def _opt(d, **kw):
    return ReplayOptions(config=str(d / "cfg.toml"), **kw)


def _same(a, b) -> None:
    """Bit for bit: every column and the summary (less its wall clock)."""
    assert set(a.columns) == set(b.columns)
    for k in a.columns:
        x, y = np.asarray(a.columns[k]), np.asarray(b.columns[k])
        assert x.dtype == y.dtype and x.shape == y.shape, k
        assert np.array_equal(x, y, equal_nan=True), k
    sa = {k: v for k, v in a.summary.items() if k not in CLOCK}
    sb = {k: v for k, v in b.summary.items() if k not in CLOCK}
    assert json.dumps(sa, sort_keys=False) == json.dumps(sb, sort_keys=False)


def test_alignment_is_the_evaluator_grid(d):
    cfg = load_config(str(d / "cfg.toml"))
    est = engine.replay_estimator(cfg)
    assert alignment(est, 1) == L  # C = 8192, B = 128
    assert alignment(est, 3) == 3 * L
    dflt = engine.replay_estimator(load_config(None))  # K = 2000: B = 1000
    assert alignment(dflt, 1) == 1_024_000


def test_split_options():
    assert parse_split("auto") == "auto" and parse_split("off") == "off"
    assert parse_split("1") == "off" and parse_split("4") == 4
    with pytest.raises(ValueError, match="--split x"):
        parse_split("x")
    assert split_pieces("auto", 4, 1)[0] == 4
    assert split_pieces("auto", 2, 2)[0] == 0  # as many workers as recordings: whole
    assert split_pieces(3, 1, 5) == (3, 0)


def test_clean_capture_bit_for_bit_with_outputs(d):
    p = _write(d / "clean.artcap")
    opt = _opt(d, keep_outputs=True)
    plain = replay_file(p, opt)
    plan, why = plan_split(p, opt, 4)
    assert plan is not None, why
    assert len(plan.specs) == 4
    res, info = replay_split(p, opt, run_local, 4)
    assert info == {"pieces": 4, "planned": 4, "reseeded": 0, "merged": 0}
    _same(plain, res)
    # the Output frames, sequence numbers included (the CAN log's content)
    assert res.outputs == plain.outputs
    # the pieces' owned estimates do not overlap and leave none out
    assert len(res) == len(plain) == plain.summary["estimates"]


def test_gaps_and_invalid_runs_at_the_cuts(d):
    """A masked gap just after an aligned position (in a warm-up), one at the owned
    record, a run of invalid samples across a cut, a restart (a gap > max_gap) inside a
    warm-up: every cut still holds, and the counters add up exactly."""
    A = 2 * L  # the second cut's aligned position (i0 = 0)
    drop = [(A - 30, A - 20), (A + K + 40, A + K + 50), (3 * L + 60, 3 * L + 160)]
    invalid = [(4 * L + K - 5, 4 * L + K + 12)]
    p = _write(d / "gaps.artcap", drop=drop, invalid=invalid)
    opt = _opt(d)
    plain = replay_file(p, opt)
    s = plain.summary
    assert s["gaps"] == 3 and s["restarts"] >= 2 and s["pipeline"]["samples_invalid"] == 17
    res, info = replay_split(p, opt, run_local, 5)
    assert info["pieces"] == 5 and info["merged"] == 0
    _same(plain, res)


def test_restart_unknown_to_the_planner_is_rerun(d):
    """A long gap early on: every later piece's position guess is wrong; its cut fails
    the check (the window's position differs); it is re-run seeded by the restart the piece
    before saw — exact, no cut given up."""
    p = _write(d / "early.artcap", drop=[(3000, 3100)])
    opt = _opt(d)
    plain = replay_file(p, opt)
    res, info = replay_split(p, opt, run_local, 4)
    assert info["reseeded"] >= 1 and info["merged"] == 0
    _same(plain, res)


def test_off_grid_piece_is_close_but_not_exact(d):
    """The grid is what makes it exact: pieces told a position 5 samples off (their
    chunks and edge blocks 5 samples off the sequential ones) agree to ~1e-16 relative,
    not bit for bit; the check at the cuts refuses them (the window's position)."""
    p = d / "clean.artcap"
    opt = _opt(d)
    plain = replay_file(p, opt)
    plan, _ = plan_split(p, opt, 4)
    parts = [
        replay_piece(s if s.seed is None else replace(s, seed=s.seed - 5), opt) for s in plan.specs
    ]
    a = np.concatenate([r["columns"]["acceleration"] for r in parts])
    b = plain.columns["acceleration"]
    assert a.shape == b.shape
    assert not np.array_equal(a, b)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=0)
    idx = np.concatenate([r["columns"]["sample_index"] for r in parts])
    assert np.array_equal(idx, plain.columns["sample_index"])
    assert not _joins(parts[0], parts[1])  # (the pieces after, 5 off alike, join)


def test_not_cut(d, tmp_path):
    opt = _opt(d)
    short = _write(tmp_path / "short.artcap", n=8_000)
    assert plan_split(short, opt, 4)[0] is None  # no multiple of L inside
    assert "read by read" in plan_split(d / "clean.artcap", _opt(d, exact=True), 4)[1]
    blf = tmp_path / "x.blf"
    counts, dt = synth.angles(3000, seed=1)
    synth.write_can_capture(blf, synth.frames(counts, dt, 1, mask=0xFFFF))
    assert "read from its start" in plan_split(blf, opt, 4)[1]


def _files(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): p for p in sorted(root.rglob("*")) if p.is_file()}


def _compare_dirs(a: Path, b: Path) -> None:
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys()
    for k in fa:
        if k.endswith(".json") and "summary" in k and "fleet" not in k:
            ja, jb = json.loads(fa[k].read_text()), json.loads(fb[k].read_text())
            for c in CLOCK:
                ja.pop(c), jb.pop(c)
            assert ja == jb, k
        else:
            assert fa[k].read_bytes() == fb[k].read_bytes(), k


def _cli(d, out: Path, *extra) -> int:
    out.mkdir()
    return main(
        [
            "replay",
            str(d / "gaps.artcap"),
            "--config",
            str(d / "cfg.toml"),
            "--csv",
            str(out / "e.csv"),
            "--parquet",
            str(out / "e.parquet"),
            "--can-log",
            str(out / "e.blf"),
            "--summary-json",
            str(out / "e.summary.json"),
            "--fleet",
            str(out / "fleet"),
            "--no-progress",
            *extra,
        ]
    )


def test_cli_local_pool_and_cluster_byte_for_byte(d, tmp_path):
    """Every output file of ``--split 4`` on a --jobs pool and on a real LocalCluster
    is the plain replay's, byte for byte."""
    pytest.importorskip("pyarrow")
    pytest.importorskip("distributed")
    assert _cli(d, tmp_path / "plain", "--split", "off", "--jobs", "1") == 0
    assert _cli(d, tmp_path / "pool", "--split", "4", "--jobs", "2") == 0
    assert _cli(d, tmp_path / "dask", "--split", "4", "--cluster", "local:2") == 0
    _compare_dirs(tmp_path / "plain", tmp_path / "pool")
    _compare_dirs(tmp_path / "plain", tmp_path / "dask")
