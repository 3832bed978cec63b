"""Benchmark 1 of the estimation issue: bias of α̂_H against the exact pendulum of eq. (1).

For every configuration f ∈ {2, 5, 10} Hz, K ∈ {1000, 1234, 3210}, A ∈ {0.5°, 1°, 2°},
ξ ∈ {0, 1e-3, 1e-2} (δ0 = 1 ms, noise-free) a window of truth is

    x_i = α_H + sim.swing(t_i, A, φ, ω, ξ),   t_i = i·δ0, i = 1..K,   α_H = 0.01 rad,

for the 12 phases φ = k·2π/12, and each method's bias is its α̂_H minus α_H; the table
shows the worst |bias| over the phases. Methods:

* ``none``      WindowEstimator, linear basis, no compensation (the GLS fit of model 2);
* ``paper``     the same with compensation="paper" (eq. 17, linear basis, as in the article);
* ``ref-lin``   compensation="refined", basis="linear";
* ``ref-damp``  compensation="refined", basis="damped";
* ``mean``      the plain window mean;
* ``sine4``     IEEE-1057 four-parameter sine fit (offset, cos, sin, frequency), the standard
                iterative least-squares fit started from the known ω; its offset is α̂_H;
* ``butter``    causal 4th-order Butterworth low-pass, cutoff f/10 (scipy.signal.butter,
                sosfilt), output at the window's last sample. The filter is started in
                the steady state of a constant equal to the first history sample
                (sosfilt_zi) and run over ``L`` samples of history and then the window;
                ``L`` is chosen so that its slowest pole has decayed by e^-40. History
                (t = (1−L)δ0 … 0) is the same swing continued backward in time: the exact
                undamped elliptic solution with the window's state at t = 0; for ξ > 0 the
                history is that undamped swing (the damped one grows without bound
                backward in time), i.e. the swing decays from t = 0 on.
* ``ode-nls``   nonlinear least squares on the ODE model (scipy.optimize.least_squares,
                method "lm") over (α_H, A, φ, ω, ξ), the swing integrated from eq. (1) by
                DOP853 (rtol 1e-12) with its variational equations for an exact Jacobian;
                state at t = 0 is (A sin φ, A ω cos φ); start: GLS damped-basis fit for
                α_H, A, φ and the a-priori ω, ξ. The accuracy ceiling; it is expensive, so
                it runs on a stated subset of the phases (``--nls-phases``).

All methods above are given the true ω and ξ (``sine4`` and ``ode-nls`` start from them and
estimate their own). A last table repeats one configuration with a slightly wrong a-priori
ξ or ω, to show what that exactness is worth.

Run: python tools/bench_accuracy.py           (full grid, a few minutes)
     python tools/bench_accuracy.py --quick   (small subset, < 1 min)
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import scipy.signal as ss
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares
from tqdm import tqdm

from accel_rt import sim
from accel_rt.estimation import WhiteNoise, WindowEstimator

DELTA0 = 1e-3
ALPHA_H = 0.01  # rad, the true constant deflection
N_PHASES = 12
METHODS = ("none", "paper", "ref-lin", "ref-damp", "mean", "sine4", "butter", "ode-nls")

FULL = dict(
    freqs=(2.0, 5.0, 10.0),
    windows=(1000, 1234, 3210),
    amps_deg=(0.5, 1.0, 2.0),
    xis=(0.0, 1e-3, 1e-2),
)
QUICK = dict(freqs=(5.0,), windows=(1000, 1234), amps_deg=(0.5, 2.0), xis=(0.0, 1e-3, 1e-2))


# -- baselines -----------------------------------------------------------------------------
def sine_fit_4param(x, t, omega0, max_iter=100, tol=1e-13):
    """IEEE-1057 four-parameter sine fit x ≈ a·cos ωt + b·sin ωt + c; returns (c, ω, iters).

    Starts with the three-parameter fit at ω0, then Gauss–Newton in (a, b, c, Δω) until the
    relative frequency step is below ``tol``.
    """
    w = omega0
    cw, sw = np.cos(w * t), np.sin(w * t)
    a, b, c = np.linalg.lstsq(np.column_stack([cw, sw, np.ones_like(t)]), x, rcond=None)[0]
    for it in range(1, max_iter + 1):
        cw, sw = np.cos(w * t), np.sin(w * t)
        M = np.column_stack([cw, sw, np.ones_like(t), t * (-a * sw + b * cw)])
        a, b, c, dw = np.linalg.lstsq(M, x, rcond=None)[0]
        w += dw
        if abs(dw) <= tol * omega0:
            return c, w, it
    return c, w, max_iter


class Butterworth:
    """Causal 4th-order low-pass, cutoff f/10, with the history length it needs to settle."""

    def __init__(self, f, order=4, ratio=10.0):
        self.sos = ss.butter(order, f / ratio, fs=1.0 / DELTA0, output="sos")
        poles = ss.sos2zpk(self.sos)[1]
        slowest = float(np.min(-np.log(np.abs(poles))))  # decay per sample
        self.history = int(math.ceil(40.0 / slowest))
        self.zi = ss.sosfilt_zi(self.sos)

    def outputs(self, stream):
        zi = self.zi * stream[0]
        return ss.sosfilt(self.sos, stream, zi=zi)[0]


class OdeSwingFit:
    """least_squares on α_H + θ(t_i; A, φ, ω, ξ), θ from eq. (1) with sensitivities."""

    def __init__(self, t, x, rtol=1e-12):
        self.t, self.x, self.rtol = t, x, rtol
        self._key = None

    @staticmethod
    def _rhs(_, y, omega, xi):
        th, v = y[0], y[1]
        s, c = math.sin(th), math.cos(th)
        w2, k = omega * omega, 2.0 * xi * omega
        out = [v, -k * v - w2 * s]
        # sensitivities to θ0, v0, ω, ξ: dS/dt = J·S + ∂f/∂p, J = [[0, 1], [−ω² cos θ, −k]]
        for j in range(4):
            sth, sv = y[2 + 2 * j], y[3 + 2 * j]
            out.append(sv)
            out.append(-w2 * c * sth - k * sv)
        out[7] += -2.0 * xi * v - 2.0 * omega * s
        out[9] += -2.0 * omega * v
        return out

    def _solve(self, p):
        key = p.tobytes()
        if key == self._key:
            return self._sol
        _, A, phi, omega, xi = p
        th0, v0 = A * math.sin(phi), A * omega * math.cos(phi)
        y0 = [th0, v0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]
        sol = solve_ivp(
            self._rhs,
            (0.0, self.t[-1]),
            y0,
            method="DOP853",
            t_eval=self.t,
            args=(omega, xi),
            rtol=self.rtol,
            atol=1e-16,
        )
        if not sol.success:
            raise RuntimeError(sol.message)
        self._key, self._sol = key, sol.y
        return sol.y

    def fun(self, p):
        return p[0] + self._solve(p)[0] - self.x

    def jac(self, p):
        y = self._solve(p)
        _, A, phi, omega, _ = p
        s_th0, s_v0, s_w, s_xi = y[2], y[4], y[6], y[8]
        J = np.empty((self.t.size, 5))
        J[:, 0] = 1.0
        J[:, 1] = s_th0 * math.sin(phi) + s_v0 * omega * math.cos(phi)
        J[:, 2] = s_th0 * A * math.cos(phi) - s_v0 * A * omega * math.sin(phi)
        J[:, 3] = s_w + s_v0 * A * math.cos(phi)
        J[:, 4] = s_xi
        return J

    def fit(self, p0):
        r = least_squares(
            self.fun,
            np.asarray(p0, dtype=float),
            jac=self.jac,
            method="lm",
            x_scale="jac",
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
            max_nfev=60,
        )
        return r.x, r.nfev


def paper_eq17(est, x):
    """Eq. (17) computed directly from the linear fit: Δα_H = d_H·h(Â, φ̂)."""
    d_h = est.weights[0]
    z = est.weights @ x
    A, phi = math.hypot(z[1], z[2]), math.atan2(z[2], z[1])
    t = np.arange(1, x.size + 1) * DELTA0
    w, xi = est.omega, est.xi if est.basis == "linear" else 0.0
    th = w * t + phi
    h = (
        A**3 / 192 * np.sin(3 * th)
        - A**3 / 16 * w * t * np.cos(th)
        - A * xi * w * t * np.sin(th)
        + A * est.delta_omega * t * np.cos(th)
    )
    return float(d_h @ h)


# -- the grid ------------------------------------------------------------------------------
def run(cfg, nls_phases, verbose=True):
    phases = np.arange(N_PHASES) * 2 * np.pi / N_PHASES
    nls_idx = np.linspace(0, N_PHASES, nls_phases, endpoint=False).astype(int)
    kmax = max(cfg["windows"])
    t_all = np.arange(1, kmax + 1) * DELTA0
    rows, precompute, nls_times, nls_nfev = [], [], [], []
    eq17_err = 0.0
    # a bar over the configurations on a TTY only (stderr; tqdm's disable=None)
    bar = tqdm(
        total=len(cfg["freqs"]) * len(cfg["xis"]) * len(cfg["amps_deg"]) * len(cfg["windows"]),
        unit=" config",
        leave=False,
        disable=None if verbose else True,
    )
    for f in cfg["freqs"]:
        omega = 2 * np.pi * f
        bw = Butterworth(f)
        t_hist = np.arange(1 - bw.history, 1) * DELTA0
        for xi in cfg["xis"]:
            ests = {}
            for K in cfg["windows"]:
                lin = WindowEstimator(
                    omega,
                    DELTA0,
                    K,
                    noise=WhiteNoise(1e-6),
                    xi=xi,
                    basis="linear",
                    compensation="paper",
                )
                t0 = time.perf_counter()
                rl = WindowEstimator(
                    omega,
                    DELTA0,
                    K,
                    noise=WhiteNoise(1e-6),
                    xi=xi,
                    basis="linear",
                    compensation="refined",
                )
                t1 = time.perf_counter()
                rd = WindowEstimator(
                    omega,
                    DELTA0,
                    K,
                    noise=WhiteNoise(1e-6),
                    xi=xi,
                    basis="damped",
                    compensation="refined",
                )
                t2 = time.perf_counter()
                dn = WindowEstimator(
                    omega,
                    DELTA0,
                    K,
                    noise=WhiteNoise(1e-6),
                    xi=xi,
                    basis="damped",
                    compensation="none",
                )
                ests[K] = (lin, rl, rd, dn)
                precompute.append(
                    (f, K, xi, t1 - t0, t2 - t1, rl.refined_fit_error, rd.refined_fit_error)
                )
            for A_deg in cfg["amps_deg"]:
                A = np.deg2rad(A_deg)
                swings = np.array([sim.swing(t_all, A, p, omega, xi) for p in phases])
                # Butterworth: settled history + window, one filter run per phase for all K.
                hist = np.array([sim.swing(t_hist, A, p, omega, 0.0) for p in phases])
                bw_out = np.array(
                    [
                        bw.outputs(ALPHA_H + np.concatenate([h, s]))
                        for h, s in zip(hist, swings, strict=True)
                    ]
                )
                for K in cfg["windows"]:
                    lin, rl, rd, dn = ests[K]
                    t = t_all[:K]
                    bias = {m: [] for m in METHODS}
                    for k in range(N_PHASES):
                        x = ALPHA_H + swings[k, :K]
                        r = lin.estimate(x)
                        bias["none"].append(r.alpha_h - ALPHA_H)
                        bias["paper"].append(r.alpha_0h - ALPHA_H)
                        eq17_err = max(eq17_err, abs(r.delta_alpha_h - paper_eq17(lin, x)))
                        bias["ref-lin"].append(rl.estimate(x).alpha_0h - ALPHA_H)
                        bias["ref-damp"].append(rd.estimate(x).alpha_0h - ALPHA_H)
                        bias["mean"].append(x.mean() - ALPHA_H)
                        bias["sine4"].append(sine_fit_4param(x, t, omega)[0] - ALPHA_H)
                        bias["butter"].append(bw_out[k, bw.history + K - 1] - ALPHA_H)
                        if k in nls_idx:
                            r0 = dn.estimate(x)
                            p0 = (r0.alpha_h, r0.amplitude, r0.phase, omega, xi)
                            t0 = time.perf_counter()
                            pz, nfev = OdeSwingFit(t, x).fit(p0)
                            nls_times.append(time.perf_counter() - t0)
                            nls_nfev.append(nfev)
                            bias["ode-nls"].append(pz[0] - ALPHA_H)
                    worst = {m: float(np.max(np.abs(v))) for m, v in bias.items()}
                    rows.append(dict(f=f, K=K, A=A_deg, xi=xi, **worst))
                    bar.set_postfix_str(f"f={f:g} Hz K={K} A={A_deg:g}° ξ={xi:g}", refresh=False)
                    bar.update()
    bar.close()
    return rows, precompute, nls_times, nls_nfev, eq17_err


# -- sensitivity to the a-priori ω, ξ ------------------------------------------------------
SENS_METHODS = ("none", "paper", "ref-lin", "ref-damp", "ref-robust", "sine4", "ode-nls")
# (true ξ, a-priori ξ given to the estimators, relative error of the a-priori ω)
SENS_CASES = (
    (1e-2, 1e-2, 0.0),
    (1e-2, 0.99e-2, 0.0),
    (1e-3, 0.99e-3, 0.0),
    (0.0, 0.0, 1e-4),
    (1e-2, 1e-2, 1e-4),
)


def sensitivity(nls_phases, f=5.0, K=1234, A_deg=2.0):
    """Same windows, but the estimators are given a slightly wrong ξ or ω (Δω not told)."""
    phases = np.arange(N_PHASES) * 2 * np.pi / N_PHASES
    nls_idx = np.linspace(0, N_PHASES, nls_phases, endpoint=False).astype(int)
    t = np.arange(1, K + 1) * DELTA0
    A = np.deg2rad(A_deg)
    omega_e = 2 * np.pi * f  # what the estimators are told
    rows = []
    for xi_t, xi_e, eps in tqdm(
        SENS_CASES, desc="sensitivity", unit=" case", leave=False, disable=None
    ):
        omega_t = omega_e * (1.0 + eps)
        mk = dict(noise=WhiteNoise(1e-6), xi=xi_e)
        lin = WindowEstimator(omega_e, DELTA0, K, basis="linear", compensation="paper", **mk)
        rl = WindowEstimator(omega_e, DELTA0, K, basis="linear", compensation="refined", **mk)
        rd = WindowEstimator(omega_e, DELTA0, K, basis="damped", compensation="refined", **mk)
        rr = WindowEstimator(
            omega_e, DELTA0, K, basis="damped", compensation="refined", robust=True, **mk
        )
        dn = WindowEstimator(omega_e, DELTA0, K, basis="damped", compensation="none", **mk)
        bias = {m: [] for m in SENS_METHODS}
        for k, p in enumerate(phases):
            x = ALPHA_H + sim.swing(t, A, p, omega_t, xi_t)
            r = lin.estimate(x)
            bias["none"].append(r.alpha_h - ALPHA_H)
            bias["paper"].append(r.alpha_0h - ALPHA_H)
            bias["ref-lin"].append(rl.estimate(x).alpha_0h - ALPHA_H)
            bias["ref-damp"].append(rd.estimate(x).alpha_0h - ALPHA_H)
            bias["ref-robust"].append(rr.estimate(x).alpha_0h - ALPHA_H)
            bias["sine4"].append(sine_fit_4param(x, t, omega_e)[0] - ALPHA_H)
            if k in nls_idx:
                r0 = dn.estimate(x)
                pz, _ = OdeSwingFit(t, x).fit((r0.alpha_h, r0.amplitude, r0.phase, omega_e, xi_e))
                bias["ode-nls"].append(pz[0] - ALPHA_H)
        rows.append((xi_t, xi_e, eps, {m: float(np.max(np.abs(v))) for m, v in bias.items()}))
    return rows


def print_sensitivity(rows, f=5.0, K=1234, A_deg=2.0):
    print()
    print(
        f"Sensitivity to the a-priori parameters (f = {f:g} Hz, K = {K}, A = {A_deg:g}°, "
        "worst over the phases as above; Δω not told to the estimators):"
    )
    print()
    print("| true ξ | a-priori ξ | ω error | " + " | ".join(SENS_METHODS) + " |")
    print("|" + "---|" * (3 + len(SENS_METHODS)))
    for xi_t, xi_e, eps, worst in rows:
        print(
            f"| {xi_t:g} | {xi_e:g} | {eps:g} | "
            + " | ".join(fmt(worst[m]) for m in SENS_METHODS)
            + " |"
        )


def fmt(v):
    return f"{v:.1e}"


def print_report(rows, precompute, nls_times, nls_nfev, eq17_err, nls_phases, cfg):
    print()
    print(
        f"Worst |bias of α̂_H| (rad) over {N_PHASES} phases φ = k·2π/12; δ0 = 1 ms, "
        f"α_H = {ALPHA_H} rad, noise-free."
    )
    print(
        f"ode-nls: worst over {nls_phases} of the 12 phases "
        f"(k = {', '.join(str(int(k)) for k in np.linspace(0, 12, nls_phases, endpoint=False))})"
        " per configuration."
    )
    print()
    head = "| f Hz | K | A ° | ξ | " + " | ".join(METHODS) + " |"
    print(head)
    print("|" + "---|" * (4 + len(METHODS)))
    for r in rows:
        print(
            f"| {r['f']:g} | {r['K']} | {r['A']:g} | {r['xi']:g} | "
            + " | ".join(fmt(r[m]) for m in METHODS)
            + " |"
        )
    print()
    print("Worst |bias| (rad) per method, by damping:")
    print()
    xis = cfg["xis"]
    print("| method | " + " | ".join(f"ξ = {x:g}" for x in xis) + " | whole grid |")
    print("|" + "---|" * (2 + len(xis)))
    for m in METHODS:
        by = [max(r[m] for r in rows if r["xi"] == x) for x in xis]
        print(f"| {m} | " + " | ".join(fmt(v) for v in by) + f" | {fmt(max(r[m] for r in rows))} |")
    print()
    ref = max(max(r["ref-lin"], r["ref-damp"]) for r in rows)
    ref_lo = max(max(r["ref-lin"], r["ref-damp"]) for r in rows if r["xi"] <= 1e-3)
    paper = max(r["paper"] for r in rows)
    paper_lo = max(r["paper"] for r in rows if r["xi"] <= 1e-3)
    ok1, ok2 = ref <= 1e-8, ref_lo <= 1e-9
    print(
        f"worst refined bias (both bases), whole grid: {ref:.2e} rad  "
        f"(target ≤ 1e-8: {'PASS' if ok1 else 'FAIL'})"
    )
    print(
        f"worst refined bias (both bases), ξ ≤ 1e-3:   {ref_lo:.2e} rad  "
        f"(target ≤ 1e-9: {'PASS' if ok2 else 'FAIL'})"
    )
    print(f"worst paper bias, whole grid:                {paper:.2e} rad")
    print(f"worst paper bias, ξ ≤ 1e-3:                  {paper_lo:.2e} rad")
    print(
        f"paper vs eq. (17) computed directly (d_H·h from Â, φ̂): max |difference| = "
        f"{eq17_err:.1e} rad"
    )
    nt = np.array(nls_times)
    print(
        f"ode-nls: {nt.size} fits, time per window median {np.median(nt):.2f} s, "
        f"max {nt.max():.2f} s, total {nt.sum():.0f} s; evaluations median "
        f"{int(np.median(nls_nfev))}, max {max(nls_nfev)}"
    )
    print()
    print(
        "Refined precompute (WindowEstimator construction, s) and the fit's own floor "
        "refined_fit_error (rad):"
    )
    print()
    print("| f Hz | K | ξ | linear s | damped s | fit err linear | fit err damped |")
    print("|---|---|---|---|---|---|---|")
    for f, K, xi, tl, td, el, ed in precompute:
        print(f"| {f:g} | {K} | {xi:g} | {tl:.3f} | {td:.3f} | {el:.1e} | {ed:.1e} |")
    tp = np.array([(p[3], p[4]) for p in precompute])
    print()
    print(
        f"refined precompute: median {np.median(tp):.3f} s, max {tp.max():.3f} s "
        f"over {tp.size} estimators"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick",
        action="store_true",
        help="f = 5 Hz, K ∈ {1000, 1234}, A ∈ {0.5°, 2°}, ξ ∈ {0, 1e-3, 1e-2}, ode-nls on 1 phase",
    )
    ap.add_argument(
        "--nls-phases",
        type=int,
        default=None,
        help="phases per configuration for ode-nls (default 2; 1 with --quick)",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress bar (shown on a TTY)")
    ap.add_argument(
        "--sensitivity-only",
        action="store_true",
        help="only the table of sensitivity to the a-priori ω, ξ",
    )
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    nls_phases = args.nls_phases or (1 if args.quick else 2)
    if not 1 <= nls_phases <= N_PHASES:
        ap.error(f"--nls-phases = {nls_phases}: must be in 1..{N_PHASES}")
    t0 = time.perf_counter()
    if args.sensitivity_only:
        print_sensitivity(sensitivity(nls_phases))
        return
    out = run(cfg, nls_phases, verbose=not args.quiet)
    sens = sensitivity(nls_phases)
    print_report(*out, nls_phases, cfg)
    print_sensitivity(sens)
    print()
    print(f"total runtime {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
