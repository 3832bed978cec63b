#!/usr/bin/env python3
"""Calibration recovery errors against record length, on accel_rt.sim records with truth.

Ring-down: f = 5 Hz, δ0 = 1 ms, initial swing 2°, ξ ∈ {1e-3, 1e-2}, sensor noise
σ_AS = 1e-6 rad + AR(1) σ_d = 5e-7 rad, ρ = 0.95, 1e-9 rad LSB; SEEDS records per length.
Static: the same noise, no swing. Printed: worst and RMS errors over the seeds, the mean
reported standard uncertainty, and the targets of issue 7 (ω 1e-5 relative, ξ 2 %,
σ_AS and σ_d 3 %, ρ 0.01).

    python tools/bench_calibration.py            # ≈ 1–2 min on one core
    python tools/bench_calibration.py --quick    # fewer lengths and seeds
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from tqdm import tqdm

from accel_rt import sim
from accel_rt.estimation import fit_noise, fit_ringdown

D0 = 1e-3
F = 5.0
NOISE = dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=0.95)


def _bar(total: int, what: str):
    """A bar over the fits on a TTY only (stderr; tqdm's disable=None): logs stay clean."""
    return tqdm(total=total, desc=what, unit=" fit", leave=False, disable=None)


def _row(bar, text: str) -> None:
    bar.write(text, file=sys.stdout)
    sys.stdout.flush()


def ringdown_rows(lengths, seeds, xis):
    w = 2 * np.pi * F
    print("## Ring-down (f = 5 Hz, 2°, δ0 = 1 ms)\n")
    print(
        "| ξ | length s | periods | max |Δω/ω| | mean σ_ω/ω | max |Δξ/ξ| | mean σ_ξ/ξ "
        "| c (1/16 = 0.0625) ± σ, mean | fit s |"
    )
    print("|---|---|---|---|---|---|---|---|---|", flush=True)
    bar = _bar(len(xis) * len(lengths) * len(seeds), "ring-down")
    for xi in xis:
        for T in lengths:
            n = int(round(T / D0))
            ew, sw, ex, sx, cs, css, el = [], [], [], [], [], [], []
            for seed in seeds:
                rec = sim.simulate(
                    n,
                    D0,
                    w,
                    amplitude=np.deg2rad(2.0),
                    phase=0.37 * seed,
                    xi=xi,
                    acceleration=0.3,
                    k_alpha=100.0,
                    lsb=1e-9,
                    seed=1000 + seed,
                    **NOISE,
                )
                t0 = time.perf_counter()
                r = fit_ringdown(rec.angle, D0, t=rec.t)
                el.append(time.perf_counter() - t0)
                bar.update()
                ew.append(abs(r.omega / w - 1))
                sw.append(r.omega_stderr / w)
                ex.append(abs(r.xi / xi - 1))
                sx.append(r.xi_stderr / xi)
                if r.frequency_check is not None:
                    cs.append(r.frequency_check.coefficient)
                    css.append(r.frequency_check.coefficient_stderr)
            c = f"{np.mean(cs):.4f} ± {np.mean(css):.4f}" if cs else "—"
            _row(
                bar,
                f"| {xi:g} | {T:g} | {F * T:.0f} | {max(ew):.1e} | {np.mean(sw):.1e} "
                f"| {max(ex):.1e} | {np.mean(sx):.1e} | {c} | {np.mean(el):.2f} |",
            )
    bar.close()
    print()


def noise_rows(lengths, seeds):
    print("## Static record (σ_AS = 1e-6, σ_d = 5e-7 rad, ρ = 0.95, δ0 = 1 ms)\n")
    print(
        "| length s | samples | max |Δσ_AS|/σ_AS | mean σ/σ_AS | max |Δσ_d|/σ_d | mean σ/σ_d "
        "| max |Δρ| | mean σ_ρ | fit s |"
    )
    print("|---|---|---|---|---|---|---|---|---|", flush=True)
    bar = _bar(len(lengths) * len(seeds), "noise")
    for T in lengths:
        n = int(round(T / D0))
        es, ss, ed, sd, er, sr, el = [], [], [], [], [], [], []
        for seed in seeds:
            rec = sim.simulate(
                n,
                D0,
                2 * np.pi * F,
                acceleration=0.3,
                k_alpha=100.0,
                lsb=1e-9,
                seed=2000 + seed,
                **NOISE,
            )
            t0 = time.perf_counter()
            r = fit_noise(rec.angle, D0)
            el.append(time.perf_counter() - t0)
            bar.update()
            es.append(abs(r.sigma_white / 1e-6 - 1))
            ss.append(r.sigma_white_stderr / 1e-6)
            ed.append(abs(r.sigma_ar1 / 5e-7 - 1))
            sd.append(r.sigma_ar1_stderr / 5e-7)
            er.append(abs(r.rho - 0.95))
            sr.append(r.rho_stderr)
        _row(
            bar,
            f"| {T:g} | {n} | {max(es):.2%} | {np.mean(ss):.2%} | {max(ed):.2%} | "
            f"{np.mean(sd):.2%} | {max(er):.4f} | {np.mean(sr):.4f} | {np.mean(el):.2f} |",
        )
    bar.close()
    print()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer lengths and seeds")
    ap.add_argument("--seeds", type=int, help="records per length (default 5; quick 3)")
    args = ap.parse_args()
    n_seeds = args.seeds or (3 if args.quick else 5)
    seeds = range(n_seeds)
    t0 = time.perf_counter()
    rd_lengths = (3, 5, 10) if args.quick else (3, 5, 10, 20, 40)
    st_lengths = (10, 50, 200) if args.quick else (5, 10, 20, 50, 100, 200, 400)
    print(f"{n_seeds} seeded records per row; errors are the worst over them.\n")
    ringdown_rows(rd_lengths, seeds, (1e-3, 1e-2))
    noise_rows(st_lengths, range(2 * n_seeds))
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
