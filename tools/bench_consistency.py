"""Model consistency of the window χ² (issue 14): is χ² = rᵀR⁻¹r honest, and what does it see?

    python tools/bench_consistency.py            # full run (≈ 15–25 min on 2 loaded cores)
    python tools/bench_consistency.py --quick    # a short run (≈ 2 min): smaller counts

Seeded; every figure is printed. Instruments: "default" = ``load_config(None)
.build_estimator()`` (K = 2000, damped basis, refined compensation, robust columns: p = 5,
dof = 1995) and "plain" (the same with ``basis="linear", robust=False,
compensation="none"``: p = 3, dof = 1997).

1. Clean data with the right R. The signal is what the basis models exactly: a level
   plus a swing of amplitude U(0.5°, 2°) and random phase, damped with the configured ξ
   (default) or undamped (plain); it is renewed every block of ``BLOCK`` disjoint windows
   and each block is processed as a stream of its own (a renewed swing inside a stream
   would be a real mismatch). Noise drawn exactly from R: white σ = 1e-6; AR(1) σ = 1e-6,
   ρ = 0.95 and 0.99 (stationary start); white 1e-6 + AR(1) 5e-7, ρ = 0.95 (the
   default); "measured": the AutocovarianceNoise that ``fit_noise(...).noise_model(
   "measured")`` (= ``accel-rt calibrate noise --keep-autocovariance``) builds from a
   static record of the default noise, with the data drawn from THAT autocovariance
   (circulant embedding, exact for lags < half the block). χ² of the disjoint windows
   (hop = K: independent) gives the mean χ²/dof (±1σ of that mean: √(2/dof/n)) and the
   false-alarm rate at the default ``mismatch_p`` and at 1e-3, 1e-2 (Poisson 95 %
   interval of the count); every window of each block (hop 1) gives the all-window rate,
   whose standard error is taken over the blocks (windows of one block are correlated,
   blocks are independent). ``process()`` is the path; where it has no χ² (general
   noise, or the plain instrument's direct plan at ρ = 0.99) ``estimate()`` window by
   window is used and the column "path" says so. "proc−est" is the largest relative
   difference between the two paths on the same windows (sliding sums against the
   direct residual).
2. A level step of 10·σ_x in the angle (σ_x = √R₀₀, the noise σ of one sample) at every
   position inside the window: a stream of 3K samples with the step at sample 1.5K, all
   K windows that contain it, over several seeds.
3. The emulator's kicks: ``accel_rt.emulator.physics.Physics`` on a scenario with random
   kicks (Poisson, U(0, 2°), the emulator's own generator), the default noise and
   instrument, the nonlinear damped pendulum integrated by the emulator: flagged share of
   the windows that contain a kick, and χ²/dof and alarms of the windows that do not.
4. R wrong by 20 % in σ (configured σ = 1.2 σ_true and σ_true/1.2): mean χ²/dof (expect
   1/1.44 = 0.694 and 1.44) and the share of windows flagged; for white + AR(1) also
   5 %, 2 % and 1 % off (how well R must be known for the false-alarm budget).
5. Cost: ``process(x)`` with χ² against ``process(x, chi2=False)`` (best of interleaved
   repeats in the same run), and for the measured autocovariance ``process(x,
   chi2=True)`` (dense, O(K²) a window) per window.
6. Precision floor: the relative difference proc−est of the sliding χ² against the
   direct residual as σ shrinks under a 2° swing (Q1 − Q2 cancels the swing's energy),
   and the bound ``chi2.sliding_relative_error`` predicts (a worst case over ~1e4
   windows; the build warns when it exceeds a tenth of χ²'s spread).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from dataclasses import replace

import numpy as np
from scipy.signal import lfilter
from scipy.stats import chi2 as chi2_law

from accel_rt.config import load_config
from accel_rt.estimation import AR1Noise, AutocovarianceNoise, WhiteNoise
from accel_rt.estimation.calibration import fit_noise
from accel_rt.estimation.chi2 import sliding_relative_error
from accel_rt.estimation.diagnostics import AccuracyWarning
from accel_rt.estimation.noise import SumNoise

BLOCK = 32  # disjoint windows per independently drawn stream


# -- noise drawn exactly from R -------------------------------------------------------------
def _ar1(sigma, rho, n, rng):
    w = sigma * math.sqrt(1.0 - rho * rho) * rng.standard_normal(n)
    return lfilter([1.0], [1.0, -rho], w, zi=[rho * sigma * rng.standard_normal()])[0]


class _Circulant:
    """Stationary Gaussian noise with a given autocovariance (lags < n/2 exact) by
    circulant embedding; the embedding's spectrum must be ≥ 0 (checked)."""

    def __init__(self, acov: np.ndarray, n: int) -> None:
        if acov.size >= n // 2:
            raise ValueError("circulant embedding: block shorter than twice the lags")
        c = np.zeros(n)
        c[: acov.size] = acov
        c[n - acov.size + 1 :] = acov[:0:-1]
        lam = np.fft.rfft(c).real
        if lam.min() < -1e-9 * lam.max():
            raise ValueError(f"circulant embedding not nonnegative ({lam.min():.3g})")
        self.sqrt_lam = np.sqrt(np.clip(lam, 0.0, None))
        self.n = n

    def draw(self, rng) -> np.ndarray:
        n = self.n
        m = self.sqrt_lam.size
        z = rng.standard_normal(m) + 1j * rng.standard_normal(m)
        z[0] = z[0].real * math.sqrt(2.0)
        if n % 2 == 0:
            z[-1] = z[-1].real * math.sqrt(2.0)
        # irfft(λ^½·z)·√(n/2): covariance exactly the circulant c
        return np.fft.irfft(self.sqrt_lam * z, n) * math.sqrt(n / 2.0)


def draw_noise(noise, n, rng, circulant=None) -> np.ndarray:
    if isinstance(noise, AutocovarianceNoise):
        return circulant.draw(rng)[:n]
    e = np.zeros(n)
    for part in noise.components():
        if isinstance(part, WhiteNoise):
            e += part.sigma * rng.standard_normal(n)
        elif isinstance(part, AR1Noise):
            e += _ar1(part.sigma, part.rho, n, rng)
        else:  # pragma: no cover
            raise TypeError(part)
    return e


def swing(est, n, rng, t0=0.0) -> np.ndarray:
    """Level + a swing the basis models exactly (damped by ξ for the damped basis)."""
    t = t0 + np.arange(n) * est.delta0
    xi = est.xi if est.basis == "damped" else 0.0
    amp = math.radians(rng.uniform(0.5, 2.0))
    wd = est.omega * math.sqrt(1.0 - xi * xi)
    return 0.01 + amp * np.exp(-xi * est.omega * t) * np.sin(wd * t + rng.uniform(0, 2 * np.pi))


def sigma_x(noise) -> float:
    return math.sqrt(float(noise.autocovariance(1)[0]))


# -- instruments and noises -----------------------------------------------------------------
def instruments(cfg):
    return {
        "default": dict(),
        "plain": dict(basis="linear", robust=False, compensation="none"),
    }


def measured_noise(rng, quick):
    """The estimator's R as calibrate noise --keep-autocovariance builds it from a static
    record of the default white + AR(1) noise."""
    n = 1 << (19 if quick else 21)
    x = 1e-6 * rng.standard_normal(n) + _ar1(5e-7, 0.95, n, rng)
    return fit_noise(x, 1e-3, allan=False).noise_model("measured")


def noises(rng, quick):
    return {
        "white": WhiteNoise(1e-6),
        "AR(1) ρ=0.95": AR1Noise(1e-6, 0.95),
        "AR(1) ρ=0.99": AR1Noise(1e-6, 0.99),
        "white+AR(1)": WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95),
        "measured": measured_noise(rng, quick),
    }


def scaled(noise, f):
    """The same R with every σ multiplied by f."""
    if isinstance(noise, AutocovarianceNoise):
        return AutocovarianceNoise(noise.acov * f * f)
    parts = []
    for p in noise.components():
        parts.append(replace(p, sigma=p.sigma * f))
    return parts[0] if len(parts) == 1 else SumNoise(tuple(parts))


def has_sliding_chi2(est) -> bool:
    return est.plan.sliding is not False and est.chi2_form.kind != "general"


# -- 1. clean data --------------------------------------------------------------------------
def clean_run(est, true_noise, n_win, n_proc, seed, circulant=None):
    """χ² of n_win disjoint windows by ``estimate()`` (the direct residual); the first
    n_proc of them also through ``process()`` (every window, hop 1) when it has a χ²."""
    K = est.window
    rng = np.random.default_rng(seed)
    sliding = has_sliding_chi2(est)
    est_c, proc_c, block_rates = [], [], {est.mismatch_p: [], 1e-3: []}
    n_all = 0
    thr3 = chi2_law.isf(1e-3, est.dof)
    for b in range(math.ceil(n_win / BLOCK)):
        n = BLOCK * K
        x = swing(est, n, rng) + draw_noise(true_noise, n, rng, circulant)
        e = np.array([est.estimate(x[j : j + K]).chi2 for j in range(0, n, K)])
        est_c.append(e)
        if sliding and b * BLOCK < n_proc:
            r = est.process(x)
            proc_c.append(r.chi2[::K])
            block_rates[est.mismatch_p].append(r.mismatch.mean())
            block_rates[1e-3].append((r.chi2 > thr3).mean())
            n_all += r.chi2.size
    c = np.concatenate(est_c)[:n_win]
    out = dict(n=c.size, mean=c.mean() / est.dof, sd_mean=math.sqrt(2.0 / est.dof / c.size))
    for p in (est.mismatch_p, 1e-3, 1e-2):
        out[p] = int((c > chi2_law.isf(p, est.dof)).sum())
    if proc_c:
        cp = np.concatenate(proc_c)
        ce = np.concatenate(est_c)[: cp.size]
        out["proc_n"] = cp.size
        out["proc_mean"] = cp.mean() / est.dof
        out["proc_est"] = float(np.max(np.abs(cp - ce) / ce))
        out["n_all"] = n_all
        for p, br in block_rates.items():
            br = np.array(br)
            se = br.std(ddof=1) / math.sqrt(br.size) if br.size > 1 else float("nan")
            out[("all", p)] = (br.mean(), se)
    return out


def poisson_interval(k):
    """Exact (Garwood) 95 % interval of a Poisson count k."""
    lo = chi2_law.ppf(0.025, 2 * k) / 2 if k > 0 else 0.0
    return lo, chi2_law.ppf(0.975, 2 * k + 2) / 2


def section_clean(cfg, nz, n_win, n_proc, quick, seed0):
    print(
        f"\n## 1. Clean data, right R: {n_win} disjoint windows a case by estimate() "
        f"(measured R: fewer, O(K²) a window), the first {n_proc} also by process() (hop 1)"
    )
    print(
        "instrument | noise          | windows | mean χ²/dof ± 1σ | alarms p=1e-4 (exp.) "
        "[rate, 95 % CI]            | p=1e-3 (exp.) | p=1e-2 (exp.) || process(): windows "
        "| mean χ²/dof | max|proc−est|/est | all-window rate p=1e-4 ± se | p=1e-3 ± se"
    )
    for iname, kw in instruments(cfg).items():
        for k, (name, noise) in enumerate(nz.items()):
            est = cfg.build_estimator(noise=noise, **kw)
            circ, n = None, n_win
            if isinstance(noise, AutocovarianceNoise):
                circ = _Circulant(noise.acov, BLOCK * est.window + (1 << 12))
                n = min(n_win, 1024 if quick else 2048)  # estimate() costs O(K²) here
            t = time.perf_counter()
            o = clean_run(
                est, noise, n, n_proc, seed0 + 100 * k + (0 if iname == "default" else 7), circ
            )
            dt = time.perf_counter() - t
            p = est.mismatch_p
            lo, hi = poisson_interval(o[p])
            line = (
                f"{iname:10s} | {name:14s} | {o['n']:7d} | {o['mean']:.4f} ± {o['sd_mean']:.4f} | "
                f"{o[p]:4d} ({p * o['n']:6.1f}) [{o[p] / o['n']:.1e}, {lo / o['n']:.1e}–"
                f"{hi / o['n']:.1e}] | {o[1e-3]:5d} ({1e-3 * o['n']:6.1f}) | "
                f"{o[1e-2]:5d} ({1e-2 * o['n']:6.1f}) || "
            )
            if "proc_n" in o:
                (r4, s4), (r3, s3) = o[("all", p)], o[("all", 1e-3)]
                line += (
                    f"{o['n_all']:9d} | {o['proc_mean']:.4f} | {o['proc_est']:.1e} | "
                    f"{r4:.1e} ± {s4:.1e} | {r3:.1e} ± {s3:.1e}"
                )
            else:
                line += "no sliding χ² in process() (general noise / direct plan)"
            print(line + f"   [{dt:.0f} s]", flush=True)


# -- 2. steps -------------------------------------------------------------------------------
def section_steps(cfg, nz, seeds, seed0):
    print(
        f"\n## 2. A level step of 10·σ_x inside the window (all K windows that hold it, "
        f"{seeds} seeds)"
    )
    print("instrument | noise          | σ_x (rad) | windows | flagged | share   | missed windows")
    for iname, kw in instruments(cfg).items():
        for k, (name, noise) in enumerate(nz.items()):
            est = cfg.build_estimator(noise=noise, **kw)
            sliding = has_sliding_chi2(est)  # else estimate() window by window
            K = est.window
            rng = np.random.default_rng(seed0 + k)
            sx = sigma_x(noise)
            n, s = 3 * K, 3 * K // 2
            flagged = total = 0
            missed = []
            for _ in range(seeds):
                x = swing(est, n, rng) + draw_noise(noise, n, rng)
                x[s:] += 10.0 * sx
                j = np.arange(s - K + 1, s)  # the windows holding samples s−1 and s
                if sliding:
                    f = est.process(x).mismatch[j]
                else:
                    f = np.array([est.estimate(x[i : i + K]).mismatch for i in j])
                flagged += int(f.sum())
                total += j.size
                missed += list((s - j[~f]).tolist())  # samples before the step, 1 … K−1
            pos = "none"
            if missed:
                m = np.array(missed)
                head, tail = m[m < K // 2], K - m[m >= K // 2]
                pos = (
                    f"{m.size}, the step ≤ {head.max() if head.size else 0} samples after "
                    f"the start or ≤ {tail.max() if tail.size else 0} before the end"
                )
            print(
                f"{iname:10s} | {name:14s} | {sx:.2e} | {total:7d} | {flagged:7d} | "
                f"{flagged / total:.4f}  | {pos}{'' if sliding else ' (by estimate())'}",
                flush=True,
            )


# -- 3. the emulator's kicks ----------------------------------------------------------------
def section_kicks(cfg, duration, seed):
    from accel_rt.emulator.physics import Physics
    from accel_rt.emulator.scenario import load_scenario

    base = load_scenario(None, cfg)
    sc = replace(
        base,
        seed=seed,
        duration=duration,
        swing=replace(base.swing, kick_rate=0.2, kick_max_deg=2.0),
    )
    ph = Physics(sc)
    n = int(duration / cfg.instrument.delta0)
    blk = ph.block(n)
    x, t = blk.angle, blk.t
    kicks = np.array([k[0] for k in ph.kicks])
    amps = np.array([abs(k[1]) for k in ph.kicks])
    print(
        f"\n## 3. The emulator's kicks (Physics, {duration:g} s, kick_rate 0.2/s, "
        f"U(0, 2°), seed {seed}; default noise; {kicks.size} kicks; the nonlinear pendulum)"
    )
    f3 = 3.0 * cfg.instrument.frequency_hz
    variants = {
        "default": {},
        f"default + nuisance_hz=({f3:g},)": dict(nuisance_hz=(f3,)),
    }
    for vname, kw in variants.items():
        est = cfg.build_estimator(**kw)
        K = est.window
        r = est.process(x)
        nw = r.chi2.size
        # a window holds a kick when it has samples before and after it
        idx = np.searchsorted(t, kicks, side="left")  # the first sample after each kick
        contains = np.zeros(nw, dtype=bool)
        for i in idx:
            contains[max(0, i - K + 1) : min(nw, i)] = True
        f = r.mismatch
        print(f"{vname} (dof {est.dof}):")
        print(
            f"  windows holding a kick : {int(contains.sum()):7d}, flagged "
            f"{int(f[contains].sum()):7d} = {f[contains].mean():.4f}"
        )
        missed = []
        for i, a in zip(idx, amps, strict=True):
            w = np.arange(max(0, i - K + 1), min(nw, i))
            if w.size and not f[w].all():
                missed.append((a, int((~f[w]).sum())))
        if missed:
            print(
                "    kicks with missed windows (amplitude °, windows missed): "
                + ", ".join(f"({math.degrees(a):.3g}, {m})" for a, m in missed)
            )
        clean = ~contains
        c = r.chi2[clean] / est.dof
        amp_clean = r.amplitude[clean]
        print(
            f"  windows without a kick: {int(clean.sum()):7d}, mean χ²/dof {c.mean():.4f}, "
            f"flagged {f[clean].mean():.2e} (nominal {est.mismatch_p:.0e})"
        )
        for lo_deg, hi_deg in ((0, 1), (1, 2), (2, 3), (3, 4), (4, 10)):
            sel = (amp_clean >= math.radians(lo_deg)) & (amp_clean < math.radians(hi_deg))
            if sel.any():
                print(
                    f"    swing {lo_deg}–{hi_deg}°: {int(sel.sum()):7d} windows, mean χ²/dof "
                    f"{c[sel].mean():.4f}, flagged {f[clean][sel].mean():.2e}"
                )


# -- 4. R wrong by 20 % ---------------------------------------------------------------------
def section_wrong(cfg, nz, n_win, seed0):
    print(
        f"\n## 4. R wrong by 20 % (and a few %) in σ ({n_win} disjoint windows a case; "
        "default instrument)"
    )
    print("noise          | configured σ   | mean χ²/dof | expected | flagged share")
    for k, name in enumerate(("white", "AR(1) ρ=0.95", "white+AR(1)")):
        true = nz[name]
        factors = [1.2, 1 / 1.2]
        if name == "white+AR(1)":  # how far off may R be for the 0.1 % budget?
            factors += [1.05, 1 / 1.05, 1 / 1.02, 1 / 1.01]
        for f in factors:
            label = f"{f:.3g} σ_true" if f > 1 else f"σ_true / {1 / f:.3g}"
            expect = 1.0 / (f * f)
            est = cfg.build_estimator(noise=scaled(true, f))
            rng = np.random.default_rng(seed0 + k)
            K = est.window
            c, flags = [], []
            for _ in range(max(1, n_win // BLOCK)):  # estimate(): disjoint windows only
                x = swing(est, BLOCK * K, rng) + draw_noise(true, BLOCK * K, rng)
                for j in range(0, BLOCK * K, K):
                    e = est.estimate(x[j : j + K])
                    c.append(e.chi2 / est.dof)
                    flags.append(e.mismatch)
            c = np.array(c)
            print(
                f"{name:14s} | {label:14s} | {c.mean():.4f}      | {expect:.4f}   | "
                f"{np.mean(flags):.2e} ({int(np.sum(flags))} of {c.size})",
                flush=True,
            )


# -- 5. cost --------------------------------------------------------------------------------
def _best(fn, reps):
    best = math.inf
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def section_cost(cfg, nz, n, reps):
    print(f"\n## 5. Cost of χ² in process() ({n} samples, best of {reps} interleaved)")
    print("instrument | noise          | without (s) | with χ² (s) | ratio")
    rng = np.random.default_rng(5)
    for iname, kw in instruments(cfg).items():
        for name in ("white", "AR(1) ρ=0.95", "AR(1) ρ=0.99", "white+AR(1)"):
            noise = nz[name]
            est = cfg.build_estimator(noise=noise, **kw)
            if not has_sliding_chi2(est):
                print(f"{iname:10s} | {name:14s} | (direct plan: χ² only densely, on request)")
                continue
            x = swing(est, n, rng) + draw_noise(noise, n, rng)
            est.process(x[: 4 * est.window])  # compile / warm
            ta = tb = math.inf
            for _ in range(reps):  # interleaved: the machine's load varies
                ta = min(ta, _best(lambda e=est, x=x: e.process(x, chi2=False), 1))
                tb = min(tb, _best(lambda e=est, x=x: e.process(x), 1))
            print(f"{iname:10s} | {name:14s} | {ta:11.3f} | {tb:11.3f} | {tb / ta:.2f}", flush=True)
    noise = nz["measured"]
    est = cfg.build_estimator(noise=noise)
    m = 4 * est.window
    x = swing(est, m, rng) + 1e-6 * rng.standard_normal(m)
    est.process(x, chi2=True)
    ta = _best(lambda: est.process(x, chi2=False), reps)
    tb = _best(lambda: est.process(x, chi2=True), reps)
    w = m - est.window + 1
    te = _best(lambda: est.estimate(x[: est.window]), reps * 20)
    print(
        f"default    | measured ({noise.acov.size} lags) | {ta:.3f} s without, {tb:.3f} s with "
        f"χ² (dense) for {w} windows: {1e6 * (tb - ta) / w:.0f} µs a window for χ² "
        f"(ratio {tb / ta:.1f}); estimate() {1e6 * te:.0f} µs a window"
    )


# -- 6. precision floor ---------------------------------------------------------------------
def section_precision(cfg, seed):
    print("\n## 6. Precision of the sliding χ² (process) against the direct residual (estimate),")
    print("##    a 2° swing, white noise σ; K = 2000; worst relative difference over 16 windows")
    print(
        "instrument | σ (rad)  | A/σ     | worst |proc − est|/est | predicted bound at 2° | "
        "mean χ²/dof proc | est"
    )
    for iname, kw in instruments(cfg).items():
        for sig in (1e-5, 1e-6, 1e-7, 3e-8, 1e-8):
            noise = WhiteNoise(sig)
            with warnings.catch_warnings():  # the build warns below σ ≈ 2e-7: expected
                warnings.simplefilter("ignore", AccuracyWarning)
                est = cfg.build_estimator(noise=noise, **kw)
            bound = sliding_relative_error(
                math.radians(2.0), noise, est.omega * est.delta0, est.window, est.plan.chunk
            )
            K = est.window
            rng = np.random.default_rng(seed)
            n = 16 * K
            t = np.arange(n) * est.delta0
            xi = est.xi if est.basis == "damped" else 0.0
            A = math.radians(2.0)
            wd = est.omega * math.sqrt(1 - xi * xi)
            x = 0.01 + A * np.exp(-xi * est.omega * t) * np.sin(wd * t + 0.3)
            x = x + sig * rng.standard_normal(n)
            r = est.process(x)
            js = np.arange(0, n - K + 1, K)
            e = np.array([est.estimate(x[j : j + K]).chi2 for j in js])
            p = r.chi2[js]
            print(
                f"{iname:10s} | {sig:.0e}    | {A / sig:.1e} | "
                f"{np.max(np.abs(p - e) / e):.2e}             | {bound:.1e}               | "
                f"{p.mean() / est.dof:.4f}           | {e.mean() / est.dof:.4f}",
                flush=True,
            )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a short run (smaller counts)")
    ap.add_argument("--windows", type=int, default=None, help="disjoint windows a clean case")
    ap.add_argument("--seed", type=int, default=20261215)
    ap.add_argument(
        "--sections", default="123456", help="which sections to run (digits, default all)"
    )
    a = ap.parse_args(argv)
    n_win = a.windows or (4096 if a.quick else 100_000)
    cfg = load_config(None)
    rng = np.random.default_rng(a.seed)
    t0 = time.perf_counter()
    nz = noises(rng, a.quick)
    est = cfg.build_estimator()
    print(
        f"# bench_consistency: default instrument K = {est.window}, p = {est.window - est.dof}, "
        f"dof = {est.dof}, mismatch_p = {est.mismatch_p:g} (threshold χ²/dof = "
        f"{est.mismatch_threshold / est.dof:.4f}); measured R: {nz['measured']!r}; "
        f"seed {a.seed}{', --quick' if a.quick else ''}"
    )
    if "1" in a.sections:
        section_clean(cfg, nz, n_win, 1024 if a.quick else 8192, a.quick, a.seed)
    if "2" in a.sections:
        step_nz = {k: nz[k] for k in ("white", "AR(1) ρ=0.95", "AR(1) ρ=0.99", "white+AR(1)")}
        section_steps(cfg, step_nz, 4 if a.quick else 25, a.seed + 1)
    if "3" in a.sections:
        section_kicks(cfg, 120.0 if a.quick else 1200.0, a.seed % 1000 + 3)
    if "4" in a.sections:
        section_wrong(cfg, nz, 2048 if a.quick else 20000, a.seed + 4)
    if "5" in a.sections:
        section_cost(cfg, nz, 1 << (20 if a.quick else 22), 3 if a.quick else 5)
    if "6" in a.sections:
        section_precision(cfg, a.seed + 6)
    print(f"\n# done in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
