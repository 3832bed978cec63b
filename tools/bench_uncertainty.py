#!/usr/bin/env python3
"""Are the calibration's uncertainties honest? Monte Carlo on seeded accel_rt.sim records.

The three Monte Carlo figures of issue 14's "Done when" (item 3), each printed against its
target with a PASS/FAIL column, then gathered in one table at the end (exit status 1 if
any figure fails):

1. ``fit_noise`` (what ``accel-rt calibrate noise`` runs) recovers ρ of white + AR(1)
   noise, negative ρ included: ρ ∈ {−0.9, −0.5, −0.2, 0.5, 0.95, 0.99} on records of
   σ_AS = 1e-6 rad, σ_d = 2e-6 rad, 1000 s at δ0 = 1 ms — long enough that ±0.02 is
   ≥ 3 σ_ρ at every ρ (σ_ρ ≤ 0.0061, at ρ = −0.2) — target: every |Δρ| ≤ 0.02 with both
   terms fitted. Beside it (not graded; full run only) the instrument-sized noise of
   docs/CALIBRATION.md (σ_d = 5e-7 rad, 200 s), and records that cannot separate the two
   terms (what the fit does with them).
2. The estimator built from ``--keep-autocovariance`` (``NoiseResult.noise_model
   ("measured")``): for each static record (200 s, σ_AS = 1e-6, σ_d = 5e-7 rad, ρ = 0.95
   and 0.99), a ``WindowEstimator`` (5 Hz, K = 1000) on that autocovariance; its true
   std of α̂_H under the true R, √(d_H R d_Hᵀ), and a sampled Monte Carlo std (fresh
   noise, WINDOWS windows K apart per record), against its reported σ — target: both in
   [0.97, 1.03]. The Bartlett-tapered sample autocovariance of before is shown beside.
3. ``fit_ringdown`` under coloured noise: RMS over RECORDS ring-down records (10 s, 5 Hz,
   2°, ξ = 1e-3) of (fitted − true)/σ for ω and ξ, with white + AR(1) noise (ρ = 0.95,
   0.99), AR(1) alone and white alone — target: within [0.85, 1.15]. An honest σ gives
   an RMS whose sampling sd is ≈ 1/√(2·RECORDS) (0.07 for 100 records, 0.13 for 30);
   each noise case has its own seeds, so the rows are independent.

    python tools/bench_uncertainty.py              # ≈ 25 min of one idle core
    python tools/bench_uncertainty.py --quick      # 2 seeds, 10 + 30 records: ≈ 6 min
    python tools/bench_uncertainty.py --only ringdown --cases 0,1   # one part
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from accel_rt import sim
from accel_rt.estimation import (
    AR1Noise,
    AutocovarianceNoise,
    WhiteNoise,
    WindowEstimator,
    fit_noise,
    fit_ringdown,
)

D0 = 1e-3
F = 5.0
W = 2 * np.pi * F
RHOS = (-0.9, -0.5, -0.2, 0.5, 0.95, 0.99)

FIGURES: list[tuple[str, str, str, bool]] = []  # (figure, target, value, pass)


def _grade(figure, target, value, ok):
    FIGURES.append((figure, target, value, bool(ok)))
    return "PASS" if ok else "FAIL"


def _inside(v, lo, hi):
    return lo <= v <= hi


def _noise_record(n, sd, rho, seed):
    return sim.simulate(
        n,
        D0,
        W,
        acceleration=0.3,
        k_alpha=100.0,
        lsb=1e-9,
        sigma_white=1e-6,
        sigma_ar1=sd,
        rho=rho,
        seed=seed,
    )


def rho_rows(seeds, informational):
    print("## 1. ρ recovery by `fit_noise` (white + AR(1), Whittle ML)\n")
    print(
        f"{len(seeds)} seeded records per ρ; graded: every record within ±0.02 with both "
        "terms fitted.\n"
    )
    print(
        "| record | true ρ | terms fitted | max \\|Δρ\\| | mean σ_ρ | RMS Δρ/σ_ρ "
        "| max \\|Δσ_d\\|/σ_d | fit s | ±0.02 |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    setups = [("σ_d = 2e-6, 1000 s", 2e-6, 1_000_000, True)]
    if informational:
        setups.append(("σ_d = 5e-7, 200 s", 5e-7, 200_000, False))
    for label, sd, n, graded in setups:
        for rho in RHOS:
            err, sig, ed, kinds, el = [], [], [], [], []
            for seed in seeds:
                rec = _noise_record(n, sd, rho, 4000 + seed)
                t0 = time.process_time()
                try:
                    r = fit_noise(rec.angle, D0, allan=False)
                except ValueError:
                    kinds.append("refused")
                    continue
                finally:
                    el.append(time.process_time() - t0)
                kinds.append(r.terms)
                err.append(r.rho - rho)
                sig.append(r.rho_stderr)
                ed.append(abs(r.sigma_ar1 / sd - 1))
            tally = ", ".join(f"{kinds.count(k)}× {k}" for k in dict.fromkeys(kinds))
            worst = max(np.abs(err)) if err else math.inf
            if graded:
                ok = worst <= 0.02 and kinds.count("white+ar1") == len(kinds)
                verdict = _grade(
                    f"ρ = {rho:+g} ({label}, {len(seeds)} records): max |Δρ|",
                    "≤ 0.02",
                    f"{worst:.4f}",
                    ok,
                )
            else:
                verdict = "—"
            if err:
                z = [e / s for e, s in zip(err, sig, strict=True) if s > 0]
                zr = f"{math.sqrt(np.mean(np.square(z))):.2f}" if z else "—"
                print(
                    f"| {label} | {rho:+g} | {tally} | {worst:.4f} | {np.mean(sig):.4f} | "
                    f"{zr} | {max(ed):.1%} | {np.mean(el):.2f} | {verdict} |",
                    flush=True,
                )
            else:
                print(
                    f"| {label} | {rho:+g} | {tally} | — | — | — | — | {np.mean(el):.2f} "
                    f"| {verdict} |",
                    flush=True,
                )
    print("\n(fit s: CPU seconds per fit.)\n")


def separation_rows(seeds):
    print("## 1b. Records that cannot separate white from AR(1) (not graded)\n")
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
        f"the sampled Monte Carlo std/σ pooled over {records} records × {windows} windows "
        f"(K apart, fresh noise; its sampling sd ≈ {1 / math.sqrt(2 * records * windows):.3f})."
        " Graded: the model + tapered deviation (what `--keep-autocovariance` writes), "
        "both figures in [0.97, 1.03].\n"
    )
    print(
        "| ρ | autocovariance | records | lags | mean std/σ | min | max | "
        "sampled MC std/σ | [0.97, 1.03] |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for rho in (0.95, 0.99):
        true = WhiteNoise(1e-6) + AR1Noise(5e-7, rho)
        R = true.covariance(K)
        out = {"Bartlett-tapered sample (before)": [], "model + tapered deviation": []}
        mc = {k: [] for k in out}
        lags = {}
        rng = np.random.default_rng(77)
        for seed in range(records):
            rec = _noise_record(200_000, 5e-7, rho, 6000 + seed)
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
            exact, sampled = float(np.mean(v)), math.sqrt(np.mean(mc[kind]))
            if kind.startswith("model"):
                verdict = " / ".join(
                    _grade(
                        f"--keep-autocovariance, ρ = {rho:g}: {name} std/σ(α_H) "
                        f"({records} records)",
                        "[0.97, 1.03]",
                        f"{val:.4f}",
                        _inside(val, 0.97, 1.03),
                    )
                    for name, val in (("exact", exact), ("sampled MC", sampled))
                )
            else:
                verdict = "—"
            print(
                f"| {rho:g} | {kind} | {records} | {lags[kind]} | {exact:.4f} | "
                f"{min(v):.4f} | {max(v):.4f} | {sampled:.4f} | {verdict} |",
                flush=True,
            )
    print()


RINGDOWN_CASES = [
    # (label, noise, seed base): each case draws its own noise (a shared seed would give
    # the white and the AR(1) cases the same normals, and correlated rows)
    (
        "σ_AS = 1e-6 + AR(1) σ_d = 5e-7, ρ = 0.95",
        dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=0.95),
        7000,
    ),
    (
        "σ_AS = 1e-6 + AR(1) σ_d = 5e-7, ρ = 0.99",
        dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=0.99),
        17000,
    ),
    ("AR(1) σ_d = 1e-6, ρ = 0.95", dict(sigma_ar1=1e-6, rho=0.95), 27000),
    ("white σ_AS = 1e-6", dict(sigma_white=1e-6), 37000),
]


def ringdown_rows(records, only_cases=None):
    xi = 1e-3
    print("## 3. Ring-down uncertainties under coloured noise\n")
    print(
        f"{records} records per noise, 10 s at δ0 = 1 ms, 5 Hz, 2°, ξ = 1e-3, 1e-9 rad LSB; "
        "RMS over the records of (fitted − true)/σ (1 when σ is honest; with "
        f"{records} records its sampling sd is ≈ {1 / math.sqrt(2 * records):.2f}, so an "
        f"honest σ still falls outside [0.85, 1.15] in ≈ "
        f"{math.erfc(0.15 * math.sqrt(records)):.0%} of the figures). "
        "Graded: both in [0.85, 1.15].\n"
    )
    print("| noise | RMS Δω/σ_ω | | RMS Δξ/σ_ξ | | mean σ_ω/ω | mean σ_ξ/ξ | RMS Δα_H/σ | fit s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, (label, noise, base) in enumerate(RINGDOWN_CASES):
        if only_cases is not None and i not in only_cases:
            continue
        zw, zx, za, sw, sx, el = [], [], [], [], [], []
        for k in range(records):
            rec = sim.simulate(
                10_000,
                D0,
                W,
                amplitude=np.deg2rad(2.0),
                phase=0.37 * k,
                xi=xi,
                acceleration=0.3,
                k_alpha=100.0,
                lsb=1e-9,
                seed=base + k,
                **noise,
            )
            t0 = time.process_time()
            r = fit_ringdown(rec.angle, D0, t=rec.t, frequency_check=False)
            el.append(time.process_time() - t0)
            zw.append((r.omega - W) / r.omega_stderr)
            zx.append((r.xi - xi) / r.xi_stderr)
            za.append((r.alpha_h - rec.alpha_h[0]) / r.alpha_h_stderr)
            sw.append(r.omega_stderr / W)
            sx.append(r.xi_stderr / xi)
        rw, rx = (math.sqrt(np.mean(np.square(z))) for z in (zw, zx))
        gw, gx = (
            _grade(
                f"ring-down, {label} ({records} records): RMS Δ{name}/σ",
                "[0.85, 1.15]",
                f"{v:.3f}",
                _inside(v, 0.85, 1.15),
            )
            for name, v in (("ω", rw), ("ξ", rx))
        )
        print(
            f"| {label} | {rw:.3f} | {gw} | {rx:.3f} | {gx} | {np.mean(sw):.3g} | "
            f"{np.mean(sx):.3g} | {math.sqrt(np.mean(np.square(za))):.3f} | "
            f"{np.mean(el):.2f} |",
            flush=True,
        )
    print("\n(RMS Δα_H/σ: the constant level, not graded; fit s: CPU seconds per fit.)\n")


def summary():
    print("## Done-when figures (issue 14, item 3)\n")
    print("| figure | target | measured | |")
    print("|---|---|---|---|")
    for figure, target, value, ok in FIGURES:
        print(f"| {figure} | {target} | {value} | {'PASS' if ok else 'FAIL'} |")
    failed = sum(not ok for *_, ok in FIGURES)
    print(f"\n{len(FIGURES) - failed} of {len(FIGURES)} figures pass.")
    return failed


def main():
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        epilog="Exit status 1 when a graded figure fails.",
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="2 seeds per ρ, 10 static records, 30 ring-down records (the least that "
        "still grades every figure)",
    )
    ap.add_argument(
        "--records", type=int, help="ring-down records per noise (default 100; quick 30)"
    )
    ap.add_argument("--seeds", type=int, help="records per ρ in section 1 (default 5; quick 2)")
    ap.add_argument(
        "--static-records",
        type=int,
        help="static records per ρ in section 2 (default 30; quick 10)",
    )
    ap.add_argument(
        "--cases",
        help="ring-down: noise cases to run, e.g. 0,2 (default all; rows of one table, "
        "to run in parallel processes)",
    )
    ap.add_argument("--only", choices=("rho", "measured", "ringdown"), help="run one section")
    args = ap.parse_args()
    t0 = time.perf_counter()
    seeds = range(args.seeds or (2 if args.quick else 5))
    records = args.records or (30 if args.quick else 100)
    static = args.static_records or (10 if args.quick else 30)
    if records < 30:
        ap.error("--records: the ring-down figure needs at least 30 records")
    if args.only in (None, "rho"):
        rho_rows(seeds, informational=not args.quick)
        separation_rows(seeds)
    if args.only in (None, "measured"):
        measured_rows(static, 1000)
    if args.only in (None, "ringdown"):
        ringdown_rows(
            records, None if args.cases is None else {int(c) for c in args.cases.split(",")}
        )
    failed = summary()
    print(f"\n({time.perf_counter() - t0:.0f} s wall)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
