"""The one evaluator's cost on one core, in thread CPU time (robust on a loaded machine).

Prints, for 1 M samples, the samples/s of the evaluator alone (``SlidingEstimator``'s
evaluator over a ring holding every sample), of the finishing alone (``finish_states``, or
``accel_rt.stream.plan.finish`` on older checkouts) and of ``process`` — everything on one
thread (the two-thread split off), timed with ``time.thread_time`` so that other processes
on a shared machine change the figures less than wall-clock time does. Public names only
(plus the thread-count knob), so the same script measures an older checkout with
``PYTHONPATH=<checkout>`` for a before/after in one run.

Run: python tools/bench_evaluator.py [--samples N] [--repeats R]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from accel_rt.config import load_config
from accel_rt.estimation import AR1Noise, AutocovarianceNoise, WhiteNoise, WindowEstimator
from accel_rt.stream.sliding import SlidingEstimator

try:
    import accel_rt.estimation.evaluate as knobs

    NEW = True
except ImportError:  # before the one evaluator
    import accel_rt.stream.plan as knobs

    NEW = False


def cpu(fn, repeats):
    fn()
    best = np.inf
    for _ in range(repeats):
        t = time.thread_time()
        fn()
        best = min(best, time.thread_time() - t)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    knobs._POOL_WORKERS = 1  # one thread: thread CPU time is the whole cost
    n = args.samples
    omega, d0 = 2 * np.pi * 5, 1e-3
    x = (
        0.01
        + 0.017 * np.sin(omega * d0 * np.arange(n))
        + 1e-6 * np.random.default_rng(0).standard_normal(n)
    )
    lags = np.arange(30)
    acov = AutocovarianceNoise(1e-12 * 0.9**lags + 1e-12 * (lags == 0))
    cases = {
        "white K2000 refined": WindowEstimator(
            omega, d0, 2000, WhiteNoise(1e-6), compensation="refined"
        ),
        "white+AR(1) K2000 refined": WindowEstimator(
            omega, d0, 2000, WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95), compensation="refined"
        ),
        "default instrument": load_config(None).build_estimator(),
        "autocovariance K500": WindowEstimator(omega, d0, 500, acov, compensation="refined"),
        "autocovariance K2000": WindowEstimator(omega, d0, 2000, acov, compensation="refined"),
    }
    print(f"{n} samples, one thread, thread CPU time, best of {args.repeats}: MS/s")
    print(f"{'':28} {'evaluator':>10} {'finishing':>10} {'process':>10}")
    for name, est in cases.items():
        K = est.window
        se = SlidingEstimator(est, capacity=n + K)
        se.ring.write(x, True, 0)
        ev = se.evaluator if NEW else se.plan

        def windows(ev=ev, K=K):
            ev.restart()
            return ev.windows(0, n - K)

        z = windows()

        def fin(est=est, z=z):
            return est.finish_states(z) if NEW else knobs.finish(est, z)

        r = args.repeats
        print(
            f"{name:28} {n / cpu(windows, r) / 1e6:>10.2f} {n / cpu(fin, r) / 1e6:>10.2f} "
            f"{n / cpu(lambda est=est: est.process(x), r) / 1e6:>10.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
