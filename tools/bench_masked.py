"""Masked windows: bias of α̂_0H after compensation, full-window map vs MaskedCompensation.

A window with g = 50 missing samples is estimated by exact GLS on the samples present
(``MaskedSolver``). Before issue 14 its Δα_H was the full window's refined map evaluated
at the masked states; now it is the masked window's own (``estimate_many(..., delta=True)``,
the path ``SlidingEstimator`` takes). Truth: exact swings of eq. (1) (``accel_rt.sim.swing``:
Jacobi-elliptic for ξ = 0, DOP853 rtol 1e-12 otherwise), noise-free, α_H = 0.098 rad,
amplitudes 0.5°, 1°, 1.5°, 2°, 8 window phases (windows at 8 offsets over one period of
one long swing per amplitude), the gap at 6 positions from the first sample to the last.
The default instrument of accel_rt/config.py (f = 5 Hz, δ0 = 1 ms, white + AR(1) noise,
damped basis, robust, refined) at K = 2000 and K = 500, ξ ∈ {0, 1e-3, 1e-2}.

Cost: time per masked window of ``estimate_many`` without and with the compensation, in
the same run, interleaved (the shared machine's speed varies 2–3×; the load is printed).

Run: python tools/bench_masked.py            (≈ 1 min on the shared 2-core machine)
     python tools/bench_masked.py --windows 500
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from accel_rt import sim
from accel_rt.config import DEFAULT
from accel_rt.estimation.compensation import MaskedCompensation
from accel_rt.stream.masked import MaskedSolver

ALPHA_H = 0.098
GAP = 50
AMPLITUDES_DEG = (0.5, 1.0, 1.5, 2.0)
N_PHASES = 8


def run(K: int, xi: float, repeats: int):
    est = DEFAULT.build_estimator(window=K, xi=xi)
    t0 = time.perf_counter()
    solver = MaskedSolver(est)
    _ = solver.rinv
    build = time.perf_counter() - t0
    t0 = time.perf_counter()  # the compensation model's share of that build, alone
    MaskedCompensation(est._compensate, solver.D, solver.A, solver._solve)
    model = time.perf_counter() - t0
    period = int(round(2 * np.pi / (est.omega * est.delta0)))
    offsets = (np.arange(N_PHASES) * period) // N_PHASES
    n = K + int(offsets[-1])
    t = np.arange(1, n + 1) * est.delta0
    X = np.stack(
        [
            ALPHA_H + sim.swing(t, np.deg2rad(a), 0.0, est.omega, xi)[o : o + K]
            for a in AMPLITUDES_DEG
            for o in offsets
        ]
    )
    positions = sorted({0, 200, K // 3, K // 2 - GAP // 2, K - GAP - 200, K - GAP})
    before, after = [], []
    t_plain = t_comp = 0.0
    for p in positions:
        masks = [np.arange(p, p + GAP)] * X.shape[0]
        for _ in range(repeats):  # interleaved, so both see the same machine
            a = time.perf_counter()
            Z, _, ok = solver.estimate_many(X, masks)
            b = time.perf_counter()
            Z2, _, ok2, delta = solver.estimate_many(X, masks, delta=True)
            c = time.perf_counter()
            t_plain += b - a
            t_comp += c - b
        assert ok.all() and ok2.all() and np.array_equal(Z, Z2)
        before.append(Z[:, 0] - est.compensate(Z[:, 1], Z[:, 2]) - ALPHA_H)
        after.append(Z[:, 0] - delta - ALPHA_H)
    before, after = np.concatenate(before), np.concatenate(after)
    n_win = len(positions) * X.shape[0] * repeats
    comp = solver.compensation
    return dict(
        before_worst=np.max(np.abs(before)),
        before_rms=np.sqrt(np.mean(before**2)),
        after_worst=np.max(np.abs(after)),
        after_rms=np.sqrt(np.mean(after**2)),
        us_plain=1e6 * t_plain / n_win,
        us_comp=1e6 * t_comp / n_win,
        n=before.size,
        order=comp.order,
        terms=comp.columns.shape[1],
        fit=comp.fit_error,
        build=build,
        model=model,
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, nargs="+", default=[2000, 500])
    ap.add_argument("--xi", type=float, nargs="+", default=[0.0, 1e-3, 1e-2])
    ap.add_argument("--repeats", type=int, default=3, help="timing repeats per gap position")
    args = ap.parse_args(argv)
    print(
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; gap {GAP} "
        f"samples at 6 positions, amplitudes {AMPLITUDES_DEG}°, {N_PHASES} phases"
    )
    print(
        "| K | ξ | windows | worst before | RMS before | worst after | RMS after | "
        "terms (order) | µs/window plain | µs/window compensated | solver build s | "
        "of which model s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    worst = 0.0
    for K in args.windows:
        for xi in args.xi:
            r = run(K, xi, args.repeats)
            worst = max(worst, r["after_worst"])
            print(
                f"| {K} | {xi:g} | {r['n']} | {r['before_worst']:.2e} | "
                f"{r['before_rms']:.2e} | {r['after_worst']:.2e} | {r['after_rms']:.2e} | "
                f"{r['terms']} ({r['order']}) | {r['us_plain']:.0f} | {r['us_comp']:.0f} | "
                f"{r['build']:.2f} | {r['model']:.2f} |",
                flush=True,
            )
    print(
        f"worst masked bias after compensation: {worst:.2e} rad (target ≤ 1e-8: "
        f"{'PASS' if worst <= 1e-8 else 'FAIL'})"
    )


if __name__ == "__main__":
    main()
