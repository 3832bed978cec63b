"""Failures at the output end of `accel-rt run` are loud, counted and exact: a full disk
(a small tmpfs, RLIMIT_FSIZE) under --capture, --csv, --jsonl; output paths refused at
start; the summary's counts equal what the files hold."""

from __future__ import annotations

import csv
import io
import json
import os
import resource
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from accel_rt.cli import main
from accel_rt.drivers.capture import scan_capture
from accel_rt.emulator import raw_pty
from accel_rt.replay.engine import COLUMNS
from firmware_protocol import (
    DeviceInfo,
    InfoFlags,
    Request,
    SampleBlock,
    SerialDecoder,
    encode_serial,
)

K = 200
TOML = f'[estimator]\nwindow = {K}\nbasis = "linear"\ncompensation = "paper"\nmax_gap = 20\n'


def frames(n_frames: int, per: int) -> list[bytes]:
    n = n_frames * per
    t = np.arange(n) * 1e-3
    x = np.rint((0.098 + 0.03 * np.sin(2 * np.pi * 5 * t)) / 1e-9).astype(np.int64)
    out = [encode_serial(DeviceInfo(1, 1_000_000, flags=InfoFlags.BOOT))]
    out += [
        encode_serial(SampleBlock(i, tuple(int(c) for c in x[i : i + per])))
        for i in range(0, n, per)
    ]
    return out


class Device:
    """A sensor on a raw pty we feed ourselves: waits for the host's Request, then writes
    ``chunks`` every ``period`` s; collects what the host sends back."""

    def __init__(self, chunks, period: float) -> None:
        self.master, self.slave, self.name = raw_pty()
        self.chunks, self.period = chunks, period
        self.stop = threading.Event()
        self.sent = threading.Event()
        self._rx = threading.Thread(target=self._read, daemon=True)
        self._tx = threading.Thread(target=self._write, daemon=True)
        self.requested = threading.Event()
        self._rx.start()
        self._tx.start()

    def _read(self) -> None:
        dec = SerialDecoder()
        while not self.stop.is_set():
            if select.select([self.master], [], [], 0.05)[0]:
                try:
                    data = os.read(self.master, 65536)
                except OSError:
                    return
                if any(isinstance(f, Request) for f in dec.feed(data)):
                    self.requested.set()

    def _write(self) -> None:
        if not self.requested.wait(60):
            return
        for c in self.chunks:
            if self.stop.is_set():
                return
            os.write(self.master, c)
            time.sleep(self.period)
        self.sent.set()

    def close(self) -> None:
        self.stop.set()
        self._rx.join(1)
        self._tx.join(1)
        os.close(self.master)
        os.close(self.slave)


class Stderr(io.TextIOBase):
    """sys.stderr stand-in that remembers when each line was written."""

    def __init__(self) -> None:
        self.lines: list = []
        self._buf = ""

    def write(self, s: str) -> int:
        self._buf += s
        *done, self._buf = self._buf.split("\n")
        now = time.monotonic()
        self.lines += [(now, ln) for ln in done if ln.strip()]
        return len(s)

    def isatty(self) -> bool:
        return False

    def text(self) -> str:
        return "\n".join(ln for _, ln in self.lines) + self._buf


def run_inprocess(args, device: Device, monkeypatch):
    err = Stderr()
    monkeypatch.setattr(sys, "stderr", err)
    t0 = time.monotonic()
    rc = main(args)
    return rc, err, t0, time.monotonic()


@pytest.fixture
def tmpfs(tmp_path):
    """A 64 KiB tmpfs: a real full disk."""
    d = tmp_path / "full"
    d.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(d)], capture_output=True, text=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def csv_rows(path) -> list:
    with open(path, newline="") as f:
        r = csv.reader(f)
        assert tuple(next(r)) == COLUMNS
        rows = list(r)
    assert all(len(x) == len(COLUMNS) for x in rows), "a cut row in the file"
    return rows


def jsonl_records(path) -> list:
    with open(path) as f:
        return [json.loads(line) for line in f]  # every line whole


def capture_records(files) -> tuple[int, int]:
    n = b = 0
    for p in files:
        s = scan_capture(Path(p).read_bytes(), str(p))
        # a record cut by the full disk may end the file (the writer does not cut it
        # back); it is not counted as held
        assert not s.damaged, s.defects()
        n += len(s.offs)
        b += sum(s.lens)
    return n, b


def run_device(tmp_path, dev, monkeypatch, duration, *outputs):
    """``accel-rt run`` on the Device's pty for ``duration`` s (health every 0.2 s) with
    ``outputs`` (the output options), the Device closed after: (rc, err, t_end)."""
    try:
        rc, err, _, t_end = run_inprocess(
            [
                "run",
                "--serial",
                dev.name,
                "--config",
                str(tmp_path / "c.toml"),
                "--duration",
                str(duration),
                "--health-period",
                "0.2",
                *map(str, outputs),
            ],
            dev,
            monkeypatch,
        )
    finally:
        dev.close()
    return rc, err, t_end


def by_output(summary) -> dict:
    return {o["output"]: o for o in summary["outputs_written"]}


def said_while_running(err: Stderr, name: str, t_end: float) -> float:
    hits = [
        t
        for t, ln in err.lines
        if "cannot write" in ln and name in ln and "estimating goes on" in ln
    ]
    assert hits, err.text()
    assert hits[0] < t_end - 0.3, "the failure was said only at the end"
    return hits[0]


def test_csv_on_a_full_disk(tmp_path, tmpfs, monkeypatch):
    (tmp_path / "c.toml").write_text(TOML)
    dev = Device(frames(300, 10), 0.004)  # 3000 samples, 2801 estimates in ~1.2 s
    rc, err, t_end = run_device(
        tmp_path,
        dev,
        monkeypatch,
        2.5,
        "--csv",
        str(tmpfs / "o.csv"),
        "--jsonl",
        str(tmp_path / "o.jsonl"),
        "--summary-json",
        str(tmp_path / "s.json"),
    )
    assert rc == 3, err.text()
    said_while_running(err, str(tmpfs / "o.csv"), t_end)
    s = json.load(open(tmp_path / "s.json"))
    out = by_output(s)
    rows = csv_rows(tmpfs / "o.csv")
    assert s["outputs"] == 3000 - K + 1
    assert out["csv"]["rows"] == len(rows) > 0
    assert out["csv"]["rows_lost"] == s["outputs"] - len(rows) > 0
    assert out["csv"]["write_errors"] >= 1 and "No space left" in out["csv"]["error"]
    assert [int(r[0]) for r in rows] == list(range(K - 1, K - 1 + len(rows)))
    # the other sink kept every estimate
    recs = jsonl_records(tmp_path / "o.jsonl")
    outs = [r for r in recs if r["type"] == "output"]
    assert len(outs) == s["outputs"] == out["jsonl"]["rows"] and out["jsonl"]["rows_lost"] == 0
    health = [r for r in recs if r["type"] == "health"]
    assert any(h["output_error"] and "o.csv" in h["output_error"] for h in health)
    assert health[-1]["output_errors"] >= 1
    assert s["output_failed"] is True
    text = err.text()
    assert (
        f"csv {tmpfs / 'o.csv'}: {len(rows)} rows written, {out['csv']['rows_lost']} lost" in text
    )
    assert "exit status 3" in text and "Traceback" not in text


def test_jsonl_on_a_full_disk(tmp_path, tmpfs, monkeypatch):
    (tmp_path / "c.toml").write_text(TOML)
    dev = Device(frames(300, 10), 0.004)
    rc, err, t_end = run_device(
        tmp_path,
        dev,
        monkeypatch,
        2.5,
        "--jsonl",
        str(tmpfs / "o.jsonl"),
        "--csv",
        str(tmp_path / "o.csv"),
        "--summary-json",
        str(tmp_path / "s.json"),
    )
    assert rc == 3, err.text()
    said_while_running(err, str(tmpfs / "o.jsonl"), t_end)
    s = json.load(open(tmp_path / "s.json"))
    out = by_output(s)
    outs = [r for r in jsonl_records(tmpfs / "o.jsonl") if r["type"] == "output"]
    assert out["jsonl"]["rows"] == len(outs) > 0
    assert out["jsonl"]["rows_lost"] == s["outputs"] - len(outs) > 0
    rows = csv_rows(tmp_path / "o.csv")
    assert len(rows) == s["outputs"] == 3000 - K + 1 == out["csv"]["rows"]


def test_capture_on_a_full_disk(tmp_path, tmpfs, monkeypatch):
    (tmp_path / "c.toml").write_text(TOML)
    dev = Device(frames(250, 100), 0.006)  # 25000 samples, ~110 kB of capture in 1.5 s
    cap = tmpfs / "c.artcap"
    rc, err, t_end = run_device(
        tmp_path,
        dev,
        monkeypatch,
        3,
        "--capture",
        str(cap),
        "--jsonl",
        str(tmp_path / "o.jsonl"),
        "--summary-json",
        str(tmp_path / "s.json"),
    )
    assert rc == 3, err.text()
    said_while_running(err, str(cap), t_end)
    s = json.load(open(tmp_path / "s.json"))
    c = by_output(s)["capture"]
    n, b = capture_records(c["files"])
    assert (s["capture_records"], s["capture_bytes"]) == (c["records"], c["bytes"]) == (n, b)
    assert n > 0 and c["records_lost"] > 0 and c["bytes_lost"] > 0
    assert c["bytes"] + c["bytes_lost"] == s["decoder"]["bytes_in"]  # every byte read
    assert "No space left" in c["error"] and s["capture_write_errors"] >= 1
    # estimating went on: every estimate in the good sink
    outs = [r for r in jsonl_records(tmp_path / "o.jsonl") if r["type"] == "output"]
    assert len(outs) == s["outputs"] > 20000
    text = err.text()
    assert f"capture {cap}: {n} records ({b} bytes) written" in text


def _limit_fsize(nbytes: int):
    def pre():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))

    return pre


def test_capture_file_too_large_subprocess(tmp_path):
    """RLIMIT_FSIZE in the child: writes past 60 kB fail with EFBIG; the failure is on
    stderr while the process still runs; exit 3; the counts equal the file."""
    (tmp_path / "c.toml").write_text(TOML)
    dev = Device(frames(250, 100), 0.006)
    cap = tmp_path / "c.artcap"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "accel_rt.cli",
            "run",
            "--serial",
            dev.name,
            "--config",
            str(tmp_path / "c.toml"),
            "--duration",
            "3",
            "--capture",
            str(cap),
            "--summary-json",
            str(tmp_path / "s.json"),
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_limit_fsize(60_000),
    )
    said, lines = None, []
    try:
        for line in p.stderr:
            lines.append(line)
            if said is None and "cannot write" in line and str(cap) in line:
                said = p.poll() is None  # still running when it was said
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
        dev.close()
    err = "".join(lines)
    assert p.returncode == 3, err
    assert said is True, err
    assert "File too large" in err and "estimating goes on" in err
    s = json.load(open(tmp_path / "s.json"))
    n, b = capture_records([cap])
    assert (s["capture_records"], s["capture_bytes"]) == (n, b) and n > 0
    assert s["capture_records_lost"] > 0 and cap.stat().st_size <= 60_000
    assert s["outputs"] > 20000


def test_output_paths_refused_at_start(tmp_path, capsys):
    (tmp_path / "c.toml").write_text(TOML)
    master, slave, name = raw_pty()
    try:
        base = ["run", "--serial", name, "--config", str(tmp_path / "c.toml"), "--duration", "30"]
        nodir = tmp_path / "no-such-dir"
        cases = [
            (["--summary-json", str(nodir / "s.json")], "does not exist"),
            (["--csv", str(nodir / "o.csv")], "does not exist"),
            (["--capture", str(nodir / "c.artcap")], "does not exist"),
            (["--jsonl", str(nodir / "o.jsonl")], "does not exist"),
            (["--csv", str(tmp_path)], "is a directory"),
            (["--csv", "/dev/full"], "cannot write /dev/full: No space left on device"),
            (["--capture", "/dev/full"], "No space left on device"),
            (["--csv", str(tmp_path / "x"), "--jsonl", str(tmp_path / "x")], "same file"),
        ]
        for extra, why in cases:
            t0 = time.monotonic()
            rc = main(
                base + extra + ["--capture-max-bytes", "100000"]
                if "--capture" in extra
                else base + extra
            )
            err = capsys.readouterr().err
            assert rc == 2, (extra, err)
            assert err.count("\n") == 1 and why in err, (extra, err)
            assert "run summary" not in err and time.monotonic() - t0 < 5  # nothing run
        assert not nodir.exists() and not (tmp_path / "x").exists()
        assert os.listdir(tmp_path) == ["c.toml"]
    finally:
        os.close(master)
        os.close(slave)


def test_jsonl_dev_full_runs_and_exits_3(tmp_path, monkeypatch):
    """JSON lines has no header to probe at start: /dev/full fails at the first block."""
    (tmp_path / "c.toml").write_text(TOML)
    dev = Device(frames(100, 10), 0.004)
    rc, err, t_end = run_device(
        tmp_path, dev, monkeypatch, 1.5, "--jsonl", "/dev/full", "--csv", str(tmp_path / "o.csv")
    )
    assert rc == 3
    said_while_running(err, "/dev/full", t_end)
    assert "jsonl /dev/full: 0 rows written, 801 lost" in err.text()
    assert len(csv_rows(tmp_path / "o.csv")) == 1000 - K + 1


def test_two_failing_sinks_are_both_named(tmp_path, tmpfs, monkeypatch):
    (tmp_path / "c.toml").write_text(TOML)
    dev = Device(frames(300, 10), 0.004)
    rc, err, t_end = run_device(
        tmp_path,
        dev,
        monkeypatch,
        2.5,
        "--jsonl",
        "/dev/full",
        "--csv",
        str(tmpfs / "o.csv"),
        "--capture",
        str(tmp_path / "c.artcap"),
        "--summary-json",
        str(tmp_path / "s.json"),
    )
    assert rc == 3, err.text()
    said_while_running(err, "/dev/full", t_end)
    said_while_running(err, str(tmpfs / "o.csv"), t_end)
    s = json.load(open(tmp_path / "s.json"))
    out = by_output(s)
    assert out["jsonl"]["rows"] == 0 and out["jsonl"]["rows_lost"] == s["outputs"]
    assert out["csv"]["rows"] == len(csv_rows(tmpfs / "o.csv"))
    assert out["capture"]["records_lost"] == 0
    # every read arrived (a loaded machine may still have the last ones in flight at the
    # duration), and the file holds exactly what the summary counts
    assert capture_records(out["capture"]["files"])[0] == s["capture_records"] >= 280


def test_csv_directory_vanishes(tmp_path, monkeypatch):
    """The CSV's directory is removed mid-run: said, every row counted lost, exit 3;
    the capture (elsewhere) and the JSON lines keep everything."""
    import shutil

    (tmp_path / "c.toml").write_text(TOML)
    sub = tmp_path / "sub"
    sub.mkdir()
    dev = Device(frames(300, 10), 0.004)

    def remove():
        dev.requested.wait(30)
        time.sleep(0.6)  # some rows written, then the directory goes
        shutil.rmtree(sub)

    threading.Thread(target=remove, daemon=True).start()
    rc, err, t_end = run_device(
        tmp_path,
        dev,
        monkeypatch,
        2.5,
        "--csv",
        str(sub / "o.csv"),
        "--jsonl",
        str(tmp_path / "o.jsonl"),
        "--summary-json",
        str(tmp_path / "s.json"),
    )
    assert rc == 3, err.text()
    said_while_running(err, str(sub / "o.csv"), t_end)
    s = json.load(open(tmp_path / "s.json"))
    out = by_output(s)
    assert not sub.exists()
    assert out["csv"]["rows"] == 0 and out["csv"]["rows_lost"] == s["outputs"] == 2801
    assert "deleted" in out["csv"]["error"]
    assert out["jsonl"]["rows"] == 2801


def test_status_line_shows_the_output_failure():
    from accel_rt.drivers.sinks import format_status

    line = format_status(
        2, {"output_errors": 2, "output_error": "cannot write o.csv: No space left on device"}, 9.8
    )
    assert "OUTPUT FAILED (2): cannot write o.csv: No space left on device" in line
    assert "OUTPUT" not in format_status(2, {"output_errors": 0, "output_error": None}, 9.8)
