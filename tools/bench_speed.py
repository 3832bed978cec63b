"""Benchmark 3 of the estimation issue: speed of WindowEstimator.process.

Prints samples/s of ``process`` (with compensation) for K ∈ {500, 2000, 10 000}, measured in
the same run as scipy.signal.oaconvolve applied once per weight row and as a per-window
``D @ x`` loop, and the weight precompute time for each noise model at K = 20 000.
Each figure is the best of several repeats (the machine is shared; the best is the
least disturbed). Run: python tools/bench_speed.py [--samples N] [--repeats R]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.signal as ss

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
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    n = args.samples
    omega, delta0 = 2 * np.pi * 5.0, 1e-3
    i = np.arange(n)
    x = 0.01 + np.deg2rad(1.0) * np.sin(omega * delta0 * i + 0.3) + 1e-6 * rng.standard_normal(n)
    noises = {
        "white": WhiteNoise(1e-6),
        "white+AR(1)": WhiteNoise(1e-6) + AR1Noise(5e-7, rho=0.95),
    }
    print(f"process(): N = {n} samples, f = 5 Hz, δ0 = 1 ms (best of {args.repeats})")
    print(f"{'K':>6} {'noise':>12} {'mode':>8} {'process MS/s':>13} {'oaconv/row MS/s':>16} "
          f"{'loop MS/s':>10} {'vs oaconv':>10} {'vs loop':>8}")
    for K in (500, 2000, 10_000):
        for name, noise in noises.items():
            for mode in ("paper", "refined"):
                est = WindowEstimator(omega, delta0, K, noise=noise, compensation=mode)
                t_proc = best_time(lambda est=est: est.process(x), args.repeats)
                D = est.weights
                t_oa = best_time(
                    lambda D=D: [ss.oaconvolve(x, r[::-1], mode="valid") for r in D],
                    args.repeats,
                )
                # Per-window loop over a slice (it is slow), scaled to N windows.
                m = 20_000
                xs = x[: m + K - 1]

                def loop(est=est, xs=xs, m=m, K=K):
                    D = est.weights
                    out = np.empty((3, m))
                    for j in range(m):
                        out[:, j] = D @ xs[j:j + K]
                    return out

                t_loop = best_time(loop, 1) * (n - K + 1) / m
                nw = n - K + 1
                print(f"{K:>6} {name:>12} {mode:>8} {nw / t_proc / 1e6:>13.2f} "
                      f"{nw / t_oa / 1e6:>16.2f} {nw / t_loop / 1e6:>10.3f} "
                      f"{t_oa / t_proc:>9.2f}x {t_loop / t_proc:>7.0f}x")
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
            1e-12 * 0.97**lags * np.cos(0.05 * lags) + 1e-12 * (lags == 0)),
    }
    for name, noise in models.items():
        t = best_time(lambda noise=noise: WindowEstimator(omega, delta0, K, noise=noise,
                                                          compensation="none"), 2)
        print(f"  {name:<26} {t:7.3f} s")


if __name__ == "__main__":
    main()
