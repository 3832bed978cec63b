"""Benchmark 3 of the estimation issue: speed of WindowEstimator.process.

Prints samples/s of ``process`` (with compensation) for K ∈ {500, 2000, 10 000}, measured in
the same run as scipy.signal.oaconvolve applied once per weight row and as a per-window
``D @ x`` loop; the default instrument (white + AR(1), damped basis, robust, refined:
``load_config(None).build_estimator()``) and general noise (``AutocovarianceNoise``: direct
sums) at K = 500 and 2000; every figure also as a fraction of memcpy speed (``np.copyto``
of the same N-sample array, measured in the same run); and the weight precompute time for
each noise model at K = 20 000. Each figure is the best of several repeats (the machine is
shared; the best is the least disturbed). Uses public names only, so the same script
measures an older checkout (``PYTHONPATH=<checkout>``) for a before/after in one run.

Run: python tools/bench_speed.py [--samples N] [--repeats R] [--no-baselines]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import scipy.signal as ss

from accel_rt.config import load_config
from accel_rt.estimation import AR1Noise, AutocovarianceNoise, WhiteNoise, WindowEstimator


def best_time(fn, repeats):
    fn()
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--no-baselines",
        action="store_true",
        help="skip the oaconvolve and per-window loop columns",
    )
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    n = args.samples
    omega, delta0 = 2 * np.pi * 5.0, 1e-3
    i = np.arange(n)
    x = 0.01 + np.deg2rad(1.0) * np.sin(omega * delta0 * i + 0.3) + 1e-6 * rng.standard_normal(n)
    dst = np.empty_like(x)
    t_copy = best_time(lambda: np.copyto(dst, x), max(args.repeats, 5))
    memcpy = n / t_copy
    import accel_rt

    root = os.path.dirname(os.path.dirname(os.path.abspath(accel_rt.__file__)))
    print(f"code: {root}, load average {os.getloadavg()[0]:.2f}")
    print(f"memcpy (np.copyto of the {n}-sample array): {memcpy / 1e6:.0f} MS/s")
    print(f"process(): N = {n} samples, f = 5 Hz, δ0 = 1 ms (best of {args.repeats})")

    def row(K, name, mode, est):
        t_proc = best_time(lambda est=est: est.process(x), args.repeats)
        nw = n - K + 1
        line = (
            f"{K:>6} {name:>16} {mode:>8} {nw / t_proc / 1e6:>13.2f} {nw / t_proc / memcpy:>9.2%}"
        )
        if args.no_baselines:
            print(line)
            return
        D = est.weights
        t_oa = best_time(
            lambda D=D: [ss.oaconvolve(x, r[::-1], mode="valid") for r in D], args.repeats
        )
        m = 20_000  # per-window loop over a slice (it is slow), scaled to N windows
        xs = x[: m + K - 1]

        def loop(D=D, xs=xs, m=m, K=K):
            out = np.empty((3, m))
            for j in range(m):
                out[:, j] = D @ xs[j : j + K]
            return out

        t_loop = best_time(loop, 1) * nw / m
        print(
            f"{line} {nw / t_oa / 1e6:>16.2f} {nw / t_loop / 1e6:>10.3f} "
            f"{t_oa / t_proc:>9.2f}x {t_loop / t_proc:>7.0f}x"
        )

    head = f"{'K':>6} {'noise':>16} {'mode':>8} {'process MS/s':>13} {'of memcpy':>9}"
    if not args.no_baselines:
        head += f" {'oaconv/row MS/s':>16} {'loop MS/s':>10} {'vs oaconv':>10} {'vs loop':>8}"
    print(head)
    noises = {
        "white": WhiteNoise(1e-6),
        "white+AR(1)": WhiteNoise(1e-6) + AR1Noise(5e-7, rho=0.95),
    }
    for K in (500, 2000, 10_000):
        for name, noise in noises.items():
            for mode in ("paper", "refined"):
                row(
                    K, name, mode, WindowEstimator(omega, delta0, K, noise=noise, compensation=mode)
                )
    default = load_config(None).build_estimator()
    row(default.window, "default instr.", default.compensation, default)
    lags = np.arange(30)
    acov = AutocovarianceNoise(1e-12 * 0.9**lags + 1e-12 * (lags == 0))
    for K in (500, 2000):
        row(
            K,
            "Autocovariance",
            "refined",
            WindowEstimator(omega, delta0, K, noise=acov, compensation="refined"),
        )
    print(
        "(default instr.: white+AR(1), damped basis, robust, refined, K = "
        f"{default.window}; Autocovariance: 30 lags, no sliding structure)"
    )
    print()
    print("weight precompute at K = 20 000 (f = 5 Hz, δ0 = 1 ms), compensation='none':")
    K = 20_000
    lags = np.arange(400)
    models = {
        "WhiteNoise": WhiteNoise(1e-6),
        "AR1Noise(ρ=0.95)": AR1Noise(1e-6, 0.95),
        "White+AR1(ρ=0.95)": WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95),
        "White+AR1+AR1": WhiteNoise(1e-6) + AR1Noise(5e-7, 0.9) + AR1Noise(3e-7, 0.99),
        "Autocovariance(400 lags)": AutocovarianceNoise(
            1e-12 * 0.97**lags * np.cos(0.05 * lags) + 1e-12 * (lags == 0)
        ),
    }
    for name, noise in models.items():
        t = best_time(
            lambda noise=noise: WindowEstimator(omega, delta0, K, noise=noise, compensation="none"),
            2,
        )
        print(f"  {name:<26} {t:7.3f} s")


if __name__ == "__main__":
    main()
