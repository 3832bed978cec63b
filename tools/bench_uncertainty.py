#!/usr/bin/env python3
"""Are the calibration's uncertainties honest? Monte Carlo on seeded accel_rt.sim records.

Three checks (issue 14, item 3), each printed as a markdown table:

1. ``fit_noise`` recovers ρ of white + AR(1) noise, negative ρ included: ρ ∈ {−0.9, −0.5,
   −0.2, 0.5, 0.95, 0.99}, records of σ_AS = 1e-6 rad, σ_d = 2e-6 rad, 1000 s at
   δ0 = 1 ms (target: every |Δρ| ≤ 0.02). Also the instrument-sized noise of
   docs/CALIBRATION.md (σ_d = 5e-7 rad, 200 s), and records that cannot separate the two
   terms (what the fit does with them).
2. The estimator built from ``--keep-autocovariance`` (``NoiseResult.noise_model
   ("measured")``): for each static record (200 s, σ_AS = 1e-6, σ_d = 5e-7 rad, ρ = 0.95
   and 0.99), a ``WindowEstimator`` (5 Hz, K = 1000) on that autocovariance; its true
   std of α̂_H under the true R, √(d_H R d_Hᵀ), and a sampled Monte Carlo std (fresh
   noise, windows K apart), against its reported σ (target: mean std/σ in
   [0.97, 1.03]). The Bartlett-tapered sample autocovariance used before is shown beside.
3. ``fit_ringdown`` under coloured noise: RMS of (error/σ) of ω and ξ over RECORDS
   ring-down records (10 s, 5 Hz, 2°, ξ = 1e-3) with white + AR(1) noise, AR(1) alone
   and white alone (target: within [0.85, 1.15]); the former HAC sandwich beside the
   first.

    python tools/bench_uncertainty.py              # ≈ 10 min on a loaded 2-core machine
    python tools/bench_uncertainty.py --quick      # fewer seeds and records
"""

from __future__ import annotations

import argparse
import math
import time
from contextlib import contextmanager

import numpy as np

from accel_rt import sim
from accel_rt.estimation import (
    AR1Noise,
    AutocovarianceNoise,
    WhiteNoise,
    WindowEstimator,
    calibration,
    fit_noise,
    fit_ringdown,
)

D0 = 1e-3
F = 5.0
W = 2 * np.pi * F


def rho_rows(seeds):
    print("## 1. ρ recovery by `fit_noise` (white + AR(1), Whittle ML)\n")
    print(
        "| record | true ρ | terms fitted | max \\|Δρ\\| | mean σ_ρ | RMS Δρ/σ_ρ "
        "| max \\|Δσ_d\\|/σ_d | fit s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    setups = [("σ_d = 2e-6, 1000 s", 2e-6, 1_000_000), ("σ_d = 5e-7, 200 s", 5e-7, 200_000)]
    for label, sd, n in setups:
        for rho in (-0.9, -0.5, -0.2, 0.5, 0.95, 0.99):
            err, sig, ed, kinds, el = [], [], [], [], []
            for seed in seeds:
                rec = sim.simulate(
                    n,
                    D0,
                    W,
                    acceleration=0.3,
                    k_alpha=100.0,
                    lsb=1e-9,
                    sigma_white=1e-6,
                    sigma_ar1=sd,
                    rho=rho,
                    seed=4000 + seed,
                )
                t0 = time.perf_counter()
                try:
                    r = fit_noise(rec.angle, D0, allan=False)
                except ValueError:
                    kinds.append("refused")
                    continue
                finally:
                    el.append(time.perf_counter() - t0)
                kinds.append(r.terms)
                err.append(r.rho - rho)
                sig.append(r.rho_stderr)
                ed.append(abs(r.sigma_ar1 / sd - 1))
            tally = ", ".join(f"{kinds.count(k)}× {k}" for k in dict.fromkeys(kinds))
            if err:
                z = [e / s for e, s in zip(err, sig, strict=True) if s > 0]
                zr = f"{math.sqrt(np.mean(np.square(z))):.2f}" if z else "—"
                print(
                    f"| {label} | {rho:+g} | {tally} | {max(np.abs(err)):.4f} | "
                    f"{np.mean(sig):.4f} | {zr} | {max(ed):.1%} | {np.mean(el):.2f} |",
                    flush=True,
                )
            else:
                print(
                    f"| {label} | {rho:+g} | {tally} | — | — | — | — | {np.mean(el):.2f} |",
                    flush=True,
                )
    print()


def separation_rows(seeds):
    print("## 1b. Records that cannot separate white from AR(1)\n")
    print("| record | outcome over the seeds |")
    print("|---|---|")
    cases = [
        ("white only σ = 1e-6, 50 s", dict(sigma_white=1e-6), 50_000),
        ("AR(1) only σ_d = 1e-6, ρ = 0.9, 50 s", dict(sigma_ar1=1e-6, rho=0.9), 50_000),
        ("AR(1) only σ_d = 1e-6, ρ = −0.7, 50 s", dict(sigma_ar1=1e-6, rho=-0.7), 50_000),
        (
            "σ_AS = 1e-6 + σ_d = 5e-7, ρ = −0.2, 20 s",
            dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=-0.2),
            20_000,
        ),
        (
            "σ_AS = 1e-6 + σ_d = 5e-7, ρ = 0.95, 4 s",
            dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=0.95),
            4_000,
        ),
    ]
    for label, noise, n in cases:
        kinds = []
        for seed in seeds:
            rec = sim.simulate(n, D0, W, lsb=1e-9, seed=5000 + seed, **noise)
            try:
                kinds.append(fit_noise(rec.angle, D0, allan=False).terms)
            except ValueError as exc:
                kinds.append("refused" if "cannot separate" in str(exc) else "error")
        tally = ", ".join(f"{kinds.count(k)}× {k}" for k in dict.fromkeys(kinds))
        print(f"| {label} | {tally} |", flush=True)
    print()


def _bartlett(r):
    """The former `--keep-autocovariance`: the sample autocovariance, Bartlett-tapered."""
    L = int(min(max(math.ceil(20 * r.correlation_time / D0), 16), r.autocovariance.size))
    return r.autocovariance[:L] * (1.0 - np.arange(L) / L)


def measured_rows(records, windows):
    K = 1000
    print("## 2. Estimator from the measured autocovariance (`--keep-autocovariance`)\n")
    print(
        f"WindowEstimator(5 Hz, δ0 = 1 ms, K = {K}, compensation none) on the "
        "autocovariance of each 200 s static record (σ_AS = 1e-6, σ_d = 5e-7 rad); "
        "std/σ = √(d_H R_true d_Hᵀ) / reported σ(α_H) per record (mean, min, max), and "
        f"the sampled Monte Carlo std/σ pooled over {windows} windows (K apart, fresh "
        "noise) per record.\n"
    )
    print("| ρ | autocovariance | records | lags | mean std/σ | min | max | sampled MC std/σ |")
    print("|---|---|---|---|---|---|---|---|")
    for rho in (0.95, 0.99):
        true = WhiteNoise(1e-6) + AR1Noise(5e-7, rho)
        R = true.covariance(K)
        out = {"Bartlett-tapered sample (before)": [], "model + tapered deviation": []}
        mc = {k: [] for k in out}
        lags = {}
        rng = np.random.default_rng(77)
        for seed in range(records):
            rec = sim.simulate(
                200_000,
                D0,
                W,
                acceleration=0.3,
                k_alpha=100.0,
                lsb=1e-9,
                sigma_white=1e-6,
                sigma_ar1=5e-7,
                rho=rho,
                seed=6000 + seed,
            )
            r = fit_noise(rec.angle, D0, allan=False)
            fresh = sim.white_noise(windows * K, 1e-6, rng) + sim.ar1_noise(
                windows * K, 5e-7, rho, rng
            )
            for kind, acov in (
                ("Bartlett-tapered sample (before)", _bartlett(r)),
                ("model + tapered deviation", r.measured_autocovariance()),
            ):
                est = WindowEstimator(
                    W, D0, K, noise=AutocovarianceNoise(acov), compensation="none"
                )
                d = est.weights[0]
                out[kind].append(math.sqrt(d @ R @ d) / est.sigma_alpha_h)
                a_h = fresh.reshape(windows, K) @ d  # α_H = 0: the estimates are errors
                mc[kind].append(float(np.mean(a_h**2)) / est.sigma_alpha_h**2)
                lags[kind] = acov.size
        for kind, v in out.items():
            print(
                f"| {rho:g} | {kind} | {records} | {lags[kind]} | {np.mean(v):.4f} | "
                f"{min(v):.4f} | {max(v):.4f} | {math.sqrt(np.mean(mc[kind])):.4f} |",
                flush=True,
            )
    print()


@contextmanager
def _hac_only():
    """fit_ringdown with the former uncertainties (Bartlett HAC, Andrews bandwidth)."""
    keep = calibration._residual_noise
    calibration._residual_noise = lambda r, idx: None
    try:
        yield
    finally:
        calibration._residual_noise = keep


def ringdown_rows(records, only_cases=None):
    xi = 1e-3
    if only_cases is None or 0 in only_cases:
        print("## 3. Ring-down uncertainties under coloured noise\n")
        print(
            f"{records} records, 10 s at δ0 = 1 ms, 5 Hz, 2°, ξ = 1e-3, 1e-9 rad LSB; "
            "RMS over the records of (fitted − true)/σ (1 when σ is honest; with "
            f"{records} records its sampling sd is ≈ {1 / math.sqrt(2 * records):.2f}).\n"
        )
        print("| noise | uncertainties | RMS Δω/σ_ω | RMS Δξ/σ_ξ | mean σ_ω/ω | mean σ_ξ/ξ |")
        print("|---|---|---|---|---|---|")
    cases = [
        (
            "σ_AS = 1e-6 + AR(1) σ_d = 5e-7, ρ = 0.95",
            dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=0.95),
        ),
        (
            "σ_AS = 1e-6 + AR(1) σ_d = 5e-7, ρ = 0.99",
            dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=0.99),
        ),
        ("AR(1) σ_d = 1e-6, ρ = 0.95", dict(sigma_ar1=1e-6, rho=0.95)),
        ("white σ_AS = 1e-6", dict(sigma_white=1e-6)),
    ]
    for i, (label, noise) in enumerate(cases):
        if only_cases is not None and i not in only_cases:
            continue
        # the former HAC sandwich only beside the first case (it costs a row of fits)
        hows = ("noise model of the residuals", "HAC (before)")[: 2 if i == 0 else 1]
        for how in hows:
            zw, zx, sw, sx = [], [], [], []
            for seed in range(records):
                rec = sim.simulate(
                    10_000,
                    D0,
                    W,
                    amplitude=np.deg2rad(2.0),
                    phase=0.37 * seed,
                    xi=xi,
                    acceleration=0.3,
                    k_alpha=100.0,
                    lsb=1e-9,
                    seed=7000 + seed,
                    **noise,
                )
                if how == "HAC (before)":
                    with _hac_only():
                        r = fit_ringdown(rec.angle, D0, t=rec.t, frequency_check=False)
                else:
                    r = fit_ringdown(rec.angle, D0, t=rec.t, frequency_check=False)
                zw.append((r.omega - W) / r.omega_stderr)
                zx.append((r.xi - xi) / r.xi_stderr)
                sw.append(r.omega_stderr / W)
                sx.append(r.xi_stderr / xi)
            print(
                f"| {label} | {how} | {math.sqrt(np.mean(np.square(zw))):.3f} | "
                f"{math.sqrt(np.mean(np.square(zx))):.3f} | {np.mean(sw):.2e} | "
                f"{np.mean(sx):.2e} |",
                flush=True,
            )
    print()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer seeds and records")
    ap.add_argument("--records", type=int, help="ring-down records per row (default 100; quick 30)")
    ap.add_argument("--seeds", type=int, help="records per row of section 1 (default 5; quick 3)")
    ap.add_argument(
        "--cases",
        help="ring-down: noise cases to run, e.g. 0,2 (default all; "
        "rows of one table, to run in parallel processes)",
    )
    ap.add_argument("--only", choices=("rho", "measured", "ringdown"), help="run one section")
    args = ap.parse_args()
    t0 = time.perf_counter()
    seeds = range(args.seeds or (3 if args.quick else 5))
    records = args.records or (30 if args.quick else 100)
    if args.only in (None, "rho"):
        rho_rows(seeds)
        separation_rows(seeds)
    if args.only in (None, "measured"):
        measured_rows(10 if args.quick else 30, 200 if args.quick else 400)
    if args.only in (None, "ringdown"):
        ringdown_rows(
            records, None if args.cases is None else {int(c) for c in args.cases.split(",")}
        )
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
