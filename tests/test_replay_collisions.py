"""Replay outputs never lose or collide (issue 11, point 4): several inputs' outputs are
named after their paths relative to the inputs' common parent; a pattern that maps two
inputs to one file, an output on an input, a missing or unwritable directory and
``--can-log *.db`` are refused with one sentence before any replay (exit 2)."""

from __future__ import annotations

import json

import pytest

from accel_rt.cli import main
from accel_rt.replay import synth


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    """x/s.blf and y/s.blf: same name, different recordings."""
    root = tmp_path_factory.mktemp("in")
    for sub, seed in (("x", 3), ("y", 4)):
        (root / sub).mkdir()
        counts, dt = synth.angles(2600, seed=seed)
        synth.write_can_capture(root / sub / "s.blf", synth.frames(counts, dt, 1, mask=0xFFFF))
    return root


def _lines(err: str) -> list:
    assert "Traceback" not in err
    return [ln for ln in err.splitlines() if ln.startswith("accel-rt replay:")]


def _refused(capsys, *argv) -> str:
    assert main(["replay", *map(str, argv)]) == 2
    (line,) = _lines(capsys.readouterr().err)
    return line


def test_same_named_inputs_get_distinct_outputs(two, tmp_path, capsys):
    x, y = two / "x" / "s.blf", two / "y" / "s.blf"
    out = tmp_path / "out"
    assert (
        main(
            ["replay", str(x), str(y), "--csv", str(out), "--summary-json", str(out), "--jobs", "2"]
        )
        == 0
    )
    assert _lines(capsys.readouterr().err) == []
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == [
        "x/s.blf.csv",
        "x/s.blf.summary.json",
        "y/s.blf.csv",
        "y/s.blf.summary.json",
    ]
    for src in (x, y):
        one = tmp_path / f"one_{src.parent.name}.csv"
        assert main(["replay", str(src), "--csv", str(one)]) == 0
        got = (out / src.parent.name / "s.blf.csv").read_text()
        assert got == one.read_text() and len(got.splitlines()) > 500
    assert (out / "x" / "s.blf.csv").read_text() != (out / "y" / "s.blf.csv").read_text()
    s = json.loads((out / "y" / "s.blf.summary.json").read_text())
    assert s["defects"] == [] and s["estimates"] > 500
    # a {relpath} pattern: the same names, under an existing directory
    pat = tmp_path / "pat"
    pat.mkdir()
    assert main(["replay", str(x), str(y), "--csv", f"{pat}/{{relpath}}.csv"]) == 0
    assert (pat / "x" / "s.blf.csv").read_text() == (out / "x" / "s.blf.csv").read_text()
    assert (pat / "y" / "s.blf.csv").exists()


def test_a_colliding_pattern_is_refused_before_any_replay(two, tmp_path, capsys):
    x, y = two / "x" / "s.blf", two / "y" / "s.blf"
    out = tmp_path / "o"
    out.mkdir()
    line = _refused(capsys, x, y, "--csv", f"{out}/{{name}}.csv")
    assert f"{x} and {y} would both write --csv {out}/s.blf.csv" in line
    assert "{relpath}" in line
    assert list(out.iterdir()) == []  # nothing was replayed or written
    # across output kinds: two options on one path
    line = _refused(capsys, x, "--csv", tmp_path / "a.out", "--parquet", tmp_path / "a.out")
    assert "--csv and --parquet would both write" in line
    # the same input twice
    line = _refused(capsys, x, x, "--csv", out)
    assert f"{x} is given twice" in line
    # an output on an input
    line = _refused(capsys, x, "--summary-json", x)
    assert "would overwrite an input" in line
    assert x.read_bytes()[:4] == b"LOGG"


def test_output_paths_are_checked_at_start(two, tmp_path, capsys):
    x = two / "x" / "s.blf"
    line = _refused(capsys, x, "--can-log", tmp_path / "out.db")
    assert "SQLite" in line and ".blf" in line and "drops frames" in line
    assert not (tmp_path / "out.db").exists()
    line = _refused(capsys, x, "--can-log", tmp_path / "out.xyz")
    assert "no writer" in line
    line = _refused(capsys, x, "--csv", tmp_path / "nope" / "e.csv")
    assert f"the directory {tmp_path / 'nope'} does not exist" in line
    line = _refused(capsys, x, "--plot", "/proc/e.png")
    assert "the directory /proc is not writable" in line
    f = tmp_path / "plain"
    f.write_text("")
    line = _refused(capsys, x, two / "y" / "s.blf", "--csv", f)
    assert "is a file" in line
    d = tmp_path / "adir"
    d.mkdir()
    line = _refused(capsys, x, "--csv", d)
    assert "is a directory" in line
