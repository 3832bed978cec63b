"""Saturation: samples/s through the pipeline objects, input as fast as possible.

    python tools/bench_pipeline.py [--seconds 20] [--window 2000]

Serial bytes (pre-encoded, in memory) → SerialDecoder → Pipeline.feed → Output frames →
encode_serial, for several frame sizes and read sizes (how much arrives per read: one
frame, or a burst), default instrument (K = 2000, white + AR(1) noise, refined
compensation), hop 1 and 10; plus the masked-gap path. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from accel_rt.config import DEFAULT, replace  # noqa: E402
from accel_rt.stream import Pipeline  # noqa: E402
from firmware_protocol import (  # noqa: E402
    DeviceInfo,
    InfoFlags,
    SampleBlock,
    SerialDecoder,
    encode_serial,
)


def stream(n, per_frame, gap_every=0):
    t = np.arange(n) * 1e-3
    x = np.rint((0.098 + 0.03 * np.sin(2 * np.pi * 5 * t)) / 1e-9).astype(np.int64)
    frames = [encode_serial(DeviceInfo(1, 1_000_000, flags=InfoFlags.BOOT))]
    for k, i in enumerate(range(0, n, per_frame)):
        if gap_every and k % gap_every == gap_every - 1:
            continue
        frames.append(encode_serial(SampleBlock(i, tuple(int(c) for c in x[i : i + per_frame]))))
    return frames


def run_case(est, per_frame, frames_per_read, hop, n, gap_every=0, seconds=5.0):
    frames = stream(n, per_frame, gap_every)
    reads = [
        b"".join(frames[i : i + frames_per_read]) for i in range(0, len(frames), frames_per_read)
    ]
    best = 0.0
    t_end = time.perf_counter() + seconds
    while True:
        dec = SerialDecoder()
        pipe = Pipeline(est, hop=hop, max_gap=50)
        outs = 0
        t0 = time.perf_counter()
        for r in reads:
            items = list(dec.feed(r))
            est_ = pipe.feed(items, 0.0)
            if len(est_):
                outs += len(b"".join(encode_serial(f) for f in pipe.outputs(est_))) and len(est_)
        dt = time.perf_counter() - t0
        best = max(best, pipe.stats.samples_used / dt)
        if time.perf_counter() > t_end:
            break
    return best, outs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=int, default=2000)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--seconds", type=float, default=4.0, help="per case (best of repeats)")
    a = ap.parse_args()
    cfg = replace(DEFAULT, estimator=replace(DEFAULT.estimator, window=a.window))
    est = cfg.build_estimator()
    print(
        f"python {platform.python_version()} on {platform.machine()}, numpy "
        f"{np.__version__}; K = {a.window}, compensation {cfg.estimator.compensation}, "
        f"{a.samples} samples per run, best of repeats over {a.seconds:g} s\n"
    )
    print("| samples/frame | frames/read | hop | gaps | samples/s | µs/sample |")
    print("| ---: | ---: | ---: | --- | ---: | ---: |")
    cases = [
        (1, 1, 1, 0),
        (10, 1, 1, 0),
        (10, 1, 10, 0),
        (10, 100, 1, 0),
        (256, 1, 1, 0),
        (256, 40, 1, 0),
        (256, 40, 10, 0),
        (10, 1, 10, 50),
    ]
    for per_frame, fpr, hop, gap in cases:
        n = a.samples if per_frame > 1 else a.samples // 5
        rate, _ = run_case(est, per_frame, fpr, hop, n, gap, a.seconds)
        g = f"10 lost every {gap} frames" if gap else "none"
        print(
            f"| {per_frame} | {fpr} | {hop} | {g} | {rate / 1e3:,.0f} k | {1e6 / rate:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
