"""The live loop's I/O cost per frame at 1000 frames/s (the 10 kHz soak's rate): CPU of
``SerialSource.read`` (the reader thread), ``SerialSource.write`` of an Output frame
(publishing on the same port) and ``SerialCapture.put`` (with its writer thread), on a
real pty, each paced at 1 ms for --seconds.

    python tools/bench_live_io.py [--seconds 10] [--compare DIR]

``--compare DIR`` runs the same measurement, at the same time, with another checkout's
code (``PYTHONPATH=DIR``, e.g. ``git archive`` of an older commit): before/after in the
same hour on a shared machine, whose speed varies 2-3x with its load (printed).
"""

from __future__ import annotations

import argparse
import json
import os
import pty
import subprocess
import sys
import tempfile
import time
import tty
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _paced(f, seconds: float) -> tuple[float, int]:
    """CPU µs per call of f() called every 1 ms for ``seconds`` (the process's CPU:
    threads f starts count too)."""
    c0, t0, k = time.process_time(), time.monotonic(), 0
    while time.monotonic() - t0 < seconds:
        f()
        k += 1
        d = t0 + k * 1e-3 - time.monotonic()
        if d > 0:
            time.sleep(d)
    return (time.process_time() - c0) / k * 1e6, k


def measure(seconds: float) -> dict:
    from accel_rt.drivers import SerialCapture, SerialSource

    out = {}
    # read: a forked writer sends a 64-byte frame every 1 ms
    master, slave = pty.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    pid = os.fork()
    if pid == 0:  # the device side
        frame = bytes(range(64))
        t0, k = time.monotonic(), 0
        while time.monotonic() - t0 < seconds:
            os.write(master, frame)
            k += 1
            d = t0 + k * 1e-3 - time.monotonic()
            if d > 0:
                time.sleep(d)
        os._exit(0)
    src = SerialSource(os.ttyname(slave))
    src.open()
    c0, t0, n, reads = time.process_time(), time.monotonic(), 0, 0
    while time.monotonic() - t0 < seconds + 0.5:
        b = src.read()
        if b:
            n += len(b)
            reads += 1
    frames = n / 64
    out["read_us"] = (time.process_time() - c0) / max(frames, 1) * 1e6
    out["reads_per_frame"] = reads / max(frames, 1)
    os.waitpid(pid, 0)
    src.close()
    os.close(master)
    # write and capture: a forked reader drains the port
    master, slave = pty.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    pid = os.fork()
    if pid == 0:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2 * seconds + 2:
            try:
                os.read(master, 65536)
            except OSError:
                break
        os._exit(0)
    src = SerialSource(os.ttyname(slave))
    src.open()
    idle, _ = _paced(lambda: None, min(seconds, 3.0))
    w, _ = _paced(lambda: src.write(bytes(36)), seconds)
    with tempfile.TemporaryDirectory() as d:
        cap = SerialCapture(Path(d) / "c.artcap")
        chunk = bytes(64)
        c, _ = _paced(lambda: cap.put(time.time(), chunk), seconds)
        cap.close()
    src.close()
    os.kill(pid, 9)
    os.waitpid(pid, 0)
    out["write_us"] = w - idle
    out["capture_us"] = c - idle
    out["pacing_us"] = idle
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--compare", metavar="DIR", help="another checkout, measured alongside")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)  # the child's
    a = ap.parse_args(argv)
    if a.json:
        print(json.dumps(measure(a.seconds)))
        return 0
    load0 = os.getloadavg()[0]
    runs = {"this checkout": str(ROOT)}
    if a.compare:
        runs = {f"{a.compare}": a.compare, **runs}
    procs = {
        k: subprocess.Popen(
            [sys.executable, __file__, "--seconds", str(a.seconds), "--json"],
            env=dict(os.environ, PYTHONPATH=d),
            cwd=d,
            stdout=subprocess.PIPE,
            text=True,
        )
        for k, d in runs.items()
    }
    res = {k: json.loads(p.communicate()[0].splitlines()[-1]) for k, p in procs.items()}
    print(
        f"python {sys.version.split()[0]}, {os.cpu_count()} cores, load {load0:.2f} → "
        f"{os.getloadavg()[0]:.2f}; 1000 frames/s for {a.seconds:g} s each, CPU µs per frame"
    )
    print("| code | read (reader thread) | reads/frame | write (publish) | capture put+write |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for k, r in res.items():
        print(
            f"| {k} | {r['read_us']:.1f} | {r['reads_per_frame']:.2f} | {r['write_us']:.1f} "
            f"| {r['capture_us']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
