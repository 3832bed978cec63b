"""A real rotated recording from ``accel-rt run`` against the emulator (serial pty and
slcan on a pty): at least four pieces, replayed from the first name to the live run's
CSV byte for byte (the one output schema, docs/RUNTIME.md)."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from accel_rt.drivers.capture import read_capture


def _emulate(tmp_path, transport):
    link = tmp_path / "dev"
    em = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "accel_rt.cli",
            "emulate",
            "--transport",
            transport,
            "--duration",
            "4",
            "--host-timeout",
            "30",
            "--link",
            str(link),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    t_end = time.monotonic() + 30
    while not link.exists() and time.monotonic() < t_end:
        time.sleep(0.05)
    assert link.exists(), em.stderr.read() if em.poll() is not None else "no pty"
    return em, link


def _cli(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "accel_rt.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.parametrize(
    "transport,source,name,max_bytes",
    [
        ("serial-pty", ["--serial"], "c.artcap", 6000),
        ("slcan-pty", ["-i", "slcan", "-c"], "c.blf", 4096),
        ("slcan-pty", ["-i", "slcan", "-c"], "c.log", 40000),
    ],
    ids=["serial", "slcan-blf", "slcan-log"],
)
def test_rotated_live_capture_replays_to_the_live_csv_byte_for_byte(
    tmp_path, transport, source, name, max_bytes
):
    em, link = _emulate(tmp_path, transport)
    rot = tmp_path / "rot"
    rot.mkdir()
    live_csv = tmp_path / "live.csv"
    try:
        run = _cli(
            "run",
            *source,
            link,
            "--capture",
            rot / name,
            "--capture-max-bytes",
            max_bytes,
            "--csv",
            live_csv,
            "--duration",
            5.5,
        )
    finally:
        em.wait(timeout=30)
    assert run.returncode == 0, run.stderr
    pieces = sorted(p.name for p in rot.iterdir())
    assert len(pieces) >= 4, pieces
    assert pieces[-1] == name and pieces[0] == name.replace(".", ".000001.")  # sorted order
    if name.endswith(".artcap"):  # the summary counts what the files hold
        held = sum(1 for p in rot.iterdir() for _ in read_capture(p))
        assert f"capture_records={held} " in run.stderr
    rep_csv = tmp_path / "replay.csv"
    rep = _cli("replay", rot / name, "--csv", rep_csv)
    assert rep.returncode == 0, rep.stderr
    live, replay = live_csv.read_bytes(), rep_csv.read_bytes()
    assert live.count(b"\n") > 2000
    if name.endswith(".log"):
        # canutils .log keeps timestamps in µs: the time column matches to that, every
        # other column byte for byte
        a, b = (np.genfromtxt(x, delimiter=",", names=True) for x in (live_csv, rep_csv))
        assert np.abs(a["time"] - b["time"]).max() <= 1e-6
        cut = [[r.split(b",", 2)[::2] for r in x.splitlines()] for x in (live, replay)]
        assert cut[0] == cut[1]
        return
    assert live == replay  # `diff live.csv replay.csv` is empty (.artcap, .blf)
    # the folder is the same one recording
    rep2 = _cli("replay", rot, "--csv", tmp_path / "dir.csv")
    assert rep2.returncode == 0, rep2.stderr
    assert (tmp_path / "dir.csv").read_bytes() == live
