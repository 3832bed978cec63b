"""Time the replay CSV writer (``accel_rt.replay.write_csv``) on 1 M rows, with pyarrow's
vectorized casts and with Python's repr only, and check both give the same bytes.

    python tools/bench_output_csv.py [--samples 1002000]
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile
import time

import accel_rt.drivers.sinks as sinks
from accel_rt.replay import ReplayOptions, replay_file, synth, write_csv


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=1_002_000)
    args = ap.parse_args()
    d = pathlib.Path(tempfile.mkdtemp())
    (d / "c.toml").write_text("[estimator]\nwindow = 2000\n")
    counts, dt = synth.angles(args.samples, seed=1)
    synth.write_serial_capture(d / "a.artcap", synth.frames(counts, dt, 10))
    r = replay_file(d / "a.artcap", ReplayOptions(config=str(d / "c.toml")))
    have = sinks._pyarrow() is not None
    if have:
        t = time.perf_counter()
        write_csv(r, d / "pa.csv")
        print(f"{len(r)} rows, with pyarrow: {time.perf_counter() - t:.2f} s")
    real = sinks._pyarrow
    sinks._pyarrow = lambda: None
    try:
        t = time.perf_counter()
        write_csv(r, d / "py.csv")
        print(f"{len(r)} rows, Python repr only: {time.perf_counter() - t:.2f} s")
    finally:
        sinks._pyarrow = real
    if have:
        same = (d / "pa.csv").read_bytes() == (d / "py.csv").read_bytes()
        print(f"same bytes: {same}")


if __name__ == "__main__":
    main()
