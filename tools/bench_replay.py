"""Replay throughput: accel-rt replay vs bare ``can.LogReader`` iteration, same file, same run.

    python tools/bench_replay.py [--samples 1000000] [--dir /tmp/accel-rt-bench]
                                 [--per-frame 256] [--formats artcap,blf,asc] [--repeat 3]
                                 [--messages]

Generates (once, cached in --dir) a capture of N samples of the emulator's physics (the
default instrument: 1 kHz, 5 Hz swing, white + AR(1) noise) framed by the protocol: a raw
serial capture (.artcap, --per-frame samples per frame, one record per frame, written by
the runtime's SerialCapture) and classic-CAN logs (.blf, .asc: one sample per message, the
default instrument's CAN framing, written by python-can's writers through CanCapture).
Then, per file, the best of --repeat runs of: bare ``can.LogReader`` iteration (CAN logs)
and ``replay_file`` (read + decode + pipeline + summary, default bulk path; a .blf's
classic containers as arrays, ``--messages``: also through python-can's message
objects). A first line gives the load and the machine's speed in this run (the
estimator's ``process`` over 1 M samples); the last, the load at the end and the two
figures against their goals (issue 15).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from accel_rt.replay import ReplayOptions, replay_file, synth  # noqa: E402


def generate(d: Path, n: int, per_frame: int, formats) -> dict:
    d.mkdir(parents=True, exist_ok=True)
    npy = d / f"angles_{n}.npy"
    if npy.exists():
        counts, dt = np.load(npy), 1e-3
    else:
        t = time.perf_counter()
        counts, dt = synth.angles(n, seed=7)
        np.save(npy, counts)
        print(f"physics: {n} samples in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    files = {}
    for fmt in formats:
        name = f"bench_{n}_{per_frame}.artcap" if fmt == "artcap" else f"bench_{n}.{fmt}"
        p = d / name
        if not p.exists():
            t = time.perf_counter()
            if fmt == "artcap":
                synth.write_serial_capture(p, synth.frames(counts, dt, per_frame))
            else:
                synth.write_can_capture(p, synth.frames(counts, dt, 1, mask=0xFFFF))
            print(f"wrote {p} in {time.perf_counter() - t:.1f} s", file=sys.stderr)
        files[fmt] = p
    return files


def _timed(f, *args) -> float:
    t = time.perf_counter()
    f(*args)
    return time.perf_counter() - t


def bare(p: Path) -> tuple[float, int]:
    import can

    t = time.perf_counter()
    n = 0
    for _ in can.LogReader(str(p)):
        n += 1
    return time.perf_counter() - t, n


def replay_messages(p: Path, opt):
    """The replay through python-can's message objects (``CanLogInput.columns`` off):
    the .blf path before its containers were read as arrays."""
    from accel_rt.replay.sources import CanLogInput

    CanLogInput.columns = False
    try:
        return replay_file(p, opt)
    finally:
        CanLogInput.columns = True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--dir", default="/tmp/accel-rt-bench")
    ap.add_argument("--per-frame", type=int, default=256)
    ap.add_argument("--formats", default="artcap,blf,asc")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--messages",
        action="store_true",
        help="also time a .blf's replay through python-can's message objects (the "
        "path before MessageColumns)",
    )
    a = ap.parse_args(argv)
    load0 = os.getloadavg()
    files = generate(Path(a.dir), a.samples, a.per_frame, a.formats.split(","))
    # the machine's speed in this run (a shared VM varies by up to 2× from hour to hour):
    # the default estimator's own vectorized process() over 1 M samples, best of 3
    from accel_rt.config import load_config
    from accel_rt.replay.engine import replay_estimator

    est = replay_estimator(load_config(None))
    x = np.random.default_rng(0).normal(size=1_000_000) * 1e-6
    ref = min(_timed(est.process, x) for _ in range(3))
    print(
        f"python {platform.python_version()}, {os.cpu_count()} cores, load average "
        f"{load0[0]:.2f} at the start\n"
        f"machine reference: WindowEstimator.process over 1 M samples {ref:.3f} s "
        f"(0.13-0.15 s when this machine runs at its usual speed)"
    )
    print(
        f"{'file':<28} {'MB':>6} {'bare LogReader':>16} {'replay':>16} {'ratio':>6} "
        f"{'M samples/s':>12} {'estimates':>10}",
        flush=True,
    )
    # a bar over the runs on a TTY only (stderr; tqdm's disable=None): logs stay clean
    bar = tqdm(total=len(files) * a.repeat, unit=" run", leave=False, disable=None)
    goals = []
    for fmt, p in files.items():
        bar.set_description_str(p.name)
        mb = p.stat().st_size / 1e6
        tb = tr = float("inf")
        nb = 0
        res = None
        tm = float("inf")
        for _ in range(a.repeat):
            if fmt != "artcap":
                t, nb = bare(p)
                tb = min(tb, t)
            t = time.perf_counter()
            res = replay_file(p, ReplayOptions())
            tr = min(tr, time.perf_counter() - t)
            if a.messages and fmt == "blf":
                t = time.perf_counter()
                replay_messages(p, ReplayOptions())
                tm = min(tm, time.perf_counter() - t)
            bar.update()
        ns = res.summary["pipeline"]["samples_in"]
        if fmt == "artcap":
            bare_s = "—"
            ratio = "—"
        else:
            bare_s = f"{nb / tb / 1e3:.0f} k msg/s"
            ratio = f"{tb / tr:.0%}"
        bar.write(
            f"{p.name:<28} {mb:6.1f} {bare_s:>16} {ns / tr / 1e3:>11.0f} k/s "
            f"{ratio:>6} {ns / tr / 1e6:12.2f} {len(res):10d}",
            file=sys.stdout,
        )
        if tm < float("inf"):
            bar.write(
                f"{'  (message objects)':<28} {'':6} {'':>16} {ns / tm / 1e3:>11.0f} k/s "
                f"{tb / tm:>6.0%} {ns / tm / 1e6:12.2f}",
                file=sys.stdout,
            )
        if fmt == "blf":
            goals.append(f".blf replay / bare LogReader {tb / tr:.0%} (goal ≥ 90 %)")
        elif fmt == "artcap":
            goals.append(f".artcap {ns / tr / 1e6:.2f} M samples/s (goal ≥ 10)")
    bar.close()
    load1 = os.getloadavg()
    print(f"load average {load1[0]:.2f} at the end; " + "; ".join(goals))
    return 0


if __name__ == "__main__":
    sys.exit(main())
