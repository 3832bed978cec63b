"""Benchmark 2 of the estimation issue: Monte Carlo variance of α̂_H against eq. (10).

f = 5 Hz, δ0 = 1 ms, K = 1000. Each of ``--windows`` (default 50 000, at least 20 000)
independent windows is x_i = α_H + A·sin(ω t_i + φ) + δ_i (α_H = 0.01 rad, A = 1°,
φ = 0.3, t_i = i·δ0: the linear model, so the estimate is unbiased and the swing does not
enter its spread) with δ drawn afresh from the true noise model: white noise, AR(1) with
ρ ∈ {0.9, 0.99} (scipy.signal.lfilter along the window axis, first sample drawn from the
stationary law so every window is in steady state) and white + AR(1). Seeded.

* GLS: WindowEstimator built with the true noise model, compensation="none". Ratio
  std(α̂_H) / √covariance[0,0] (the CRLB of eq. 10), with its own statistical
  uncertainty 1/√(2(n−1)) (the relative standard error of a Gaussian sample std).
* OLS: the estimator built with WhiteNoise while the true noise is correlated. Its
  measured std against its theory √(d_H R_true d_Hᵀ) (METHOD.md §3) and against the CRLB
  of the GLS estimator: what ignoring the correlation costs.

α̂_H of a window is ``weights[0] @ x`` (what ``estimate`` computes; checked on the first
windows against ``estimate`` itself).

Run: python tools/bench_variance.py [--windows N] [--seed S]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.signal as ss

from accel_rt.estimation import AR1Noise, WhiteNoise, WindowEstimator

F_HZ, DELTA0, K = 5.0, 1e-3, 1000
ALPHA_H, AMP, PHASE = 0.01, float(np.deg2rad(1.0)), 0.3
CHUNK = 10_000

# name → list of components: ("white", σ) or ("ar1", σ, ρ)
CASES = {
    "white σ=1e-6": [("white", 1e-6)],
    "AR(1) σ=1e-6 ρ=0.9": [("ar1", 1e-6, 0.9)],
    "AR(1) σ=1e-6 ρ=0.99": [("ar1", 1e-6, 0.99)],
    "white 1e-6 + AR(1) 5e-7 ρ=0.95": [("white", 1e-6), ("ar1", 5e-7, 0.95)],
    "white 1e-6 + AR(1) 1e-6 ρ=0.99": [("white", 1e-6), ("ar1", 1e-6, 0.99)],
}


def noise_model(components):
    model = None
    for c in components:
        m = WhiteNoise(c[1]) if c[0] == "white" else AR1Noise(c[1], rho=c[2])
        model = m if model is None else model + m
    return model


def draw(components, n, rng):
    """n independent windows (n, K) of the noise, AR(1) parts started in steady state."""
    out = np.zeros((n, K))
    for c in components:
        if c[0] == "white":
            out += c[1] * rng.standard_normal((n, K))
        else:
            sigma, rho = c[1], c[2]
            e = rng.standard_normal((n, K))
            e[:, 1:] *= sigma * np.sqrt(1.0 - rho * rho)
            e[:, 0] *= sigma  # stationary variance σ² for the first sample
            out += ss.lfilter([1.0], [1.0, -rho], e, axis=1)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=20_240_601)
    args = ap.parse_args(argv)
    n = args.windows
    if n < 2:
        ap.error("--windows must be at least 2")
    t_start = time.perf_counter()
    omega = 2 * np.pi * F_HZ
    t = np.arange(1, K + 1) * DELTA0
    signal = ALPHA_H + AMP * np.sin(omega * t + PHASE)
    u = 1.0 / np.sqrt(2.0 * (n - 1))  # relative standard error of a sample std
    ols = WindowEstimator(omega, DELTA0, K, noise=WhiteNoise(1e-6), compensation="none")
    print(
        f"Monte Carlo: f = {F_HZ:g} Hz, δ0 = {DELTA0 * 1e3:g} ms, K = {K}, "
        f"n = {n} independent windows per case, seed = {args.seed}"
    )
    print(f"statistical uncertainty of each std ratio: 1/√(2(n−1)) = {u:.4f}")
    if n < 20_000:
        print(f"NOTE: n = {n} < 20 000, below the benchmark's requirement")
    print()
    gls_rows, ols_rows, checks = [], [], []
    for idx, (name, comps) in enumerate(CASES.items()):
        rng = np.random.default_rng([args.seed, idx])
        model = noise_model(comps)
        gls = WindowEstimator(omega, DELTA0, K, noise=model, compensation="none")
        d_gls, d_ols = gls.weights[0], ols.weights[0]
        crlb = float(np.sqrt(gls.covariance[0, 0]))
        R = model.covariance(K)
        ols_theory = float(np.sqrt(d_ols @ R @ d_ols))
        a_gls, a_ols = np.empty(n), np.empty(n)
        var0 = lag1 = 0.0
        for lo in range(0, n, CHUNK):
            hi = min(lo + CHUNK, n)
            noise = draw(comps, hi - lo, rng)
            var0 += float(np.sum(noise * noise))
            lag1 += float(np.sum(noise[:, 1:] * noise[:, :-1]))
            x = signal + noise
            a_gls[lo:hi] = x @ d_gls
            a_ols[lo:hi] = x @ d_ols
            if lo == 0:
                m = min(50, hi)
                checks.append(
                    max(
                        max(abs(gls.estimate(x[j]).alpha_h - a_gls[j]) for j in range(m)),
                        max(abs(ols.estimate(x[j]).alpha_h - a_ols[j]) for j in range(m)),
                    )
                )
        r = model.autocovariance(2)
        acov_ratio = (var0 / (n * K) / r[0], lag1 / (n * (K - 1)) / r[1] if r[1] else 0.0)
        s_gls, s_ols = float(np.std(a_gls, ddof=1)), float(np.std(a_ols, ddof=1))
        z_bias = (np.mean(a_gls) - ALPHA_H) / (s_gls / np.sqrt(n))
        gls_rows.append((name, crlb, s_gls, s_gls / crlb, z_bias, acov_ratio))
        ols_rows.append((name, ols_theory, s_ols, s_ols / ols_theory, ols_theory / crlb))

    print("GLS (estimator built with the true noise model): std(α̂_H) vs √covariance[0,0]")
    print()
    print(
        "| noise | √cov₀₀ (rad) | MC std (rad) | ratio ± u | in [0.98, 1.02] | "
        "mean-bias z | noise r₀, r₁ / model |"
    )
    print("|---|---|---|---|---|---|---|")
    ok_all = True
    for name, crlb, s, ratio, z, (a0, a1) in gls_rows:
        ok = 0.98 <= ratio <= 1.02
        ok_all &= ok
        r1 = f"{a1:.4f}" if a1 else "—"
        print(
            f"| {name} | {crlb:.4e} | {s:.4e} | {ratio:.4f} ± {u:.4f} | "
            f"{'yes' if ok else 'NO'} | {z:+.2f} | {a0:.4f}, {r1} |"
        )
    print()
    print(
        "OLS (estimator built with WhiteNoise) on the same windows: measured vs its theory "
        "√(d_H R_true d_Hᵀ), and its loss against the GLS CRLB"
    )
    print()
    print(
        "| noise | OLS theory (rad) | OLS MC std (rad) | MC / theory ± u | "
        "OLS theory / GLS CRLB | GLS efficiency gain (variance) |"
    )
    print("|---|---|---|---|---|---|")
    for name, th, s, ratio, loss in ols_rows:
        print(
            f"| {name} | {th:.4e} | {s:.4e} | {ratio:.4f} ± {u:.4f} | {loss:.3f} | "
            f"{loss * loss:.2f}× |"
        )
    print()
    worst = max(abs(r[3] - 1) for r in gls_rows)
    print(
        f"GLS std / CRLB: all cases within [0.98, 1.02]: {'PASS' if ok_all else 'FAIL'} "
        f"(largest |ratio − 1| = {worst:.4f})"
    )
    print(
        f"estimate() vs weights[0] @ x on the first 50 windows: max |difference| = "
        f"{max(checks):.1e} rad"
    )
    print(f"total runtime {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
