"""``accel-rt demo``: the estimator on a simulated instrument, scored against the truth.

Until the emulator and the streaming runtime exist, the demo drives the estimator directly
from ``accel_rt.sim``: the nonlinear, damped pendulum with sensor noise, fed block by block
as it would arrive.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from .. import __version__, sim
from ..estimation import COMPENSATIONS, AR1Noise, WhiteNoise, WindowEstimator

G = 9.80665
NAME = "demo"
HELP = "run the estimator on a simulated instrument and score it"


def add_arguments(d):
    d.add_argument("--duration", type=float, default=10.0, help="simulated seconds (10)")
    d.add_argument("--frequency", type=float, default=5.0, help="swing frequency f, Hz (5)")
    d.add_argument("--delta0", type=float, default=1e-3, help="sample interval δ0, s (1e-3)")
    d.add_argument("--window", type=int, default=2000, help="window K, samples (2000)")
    d.add_argument("--xi", type=float, default=1e-3, help="damping ξ (1e-3)")
    d.add_argument("--amplitude", type=float, default=2.0, help="initial swing, degrees (2)")
    d.add_argument("--g", type=float, default=1.0, help="true acceleration in g (1)")
    d.add_argument("--k-alpha", type=float, default=100.0,
                   help="scale factor K_α, m/s² per rad (100)")
    d.add_argument("--sigma-white", type=float, default=1e-6, help="sensor noise σ_AS, rad")
    d.add_argument("--sigma-ar1", type=float, default=5e-7, help="AR(1) disturbance σ_d, rad")
    d.add_argument("--rho", type=float, default=0.95, help="AR(1) correlation ρ")
    d.add_argument("--compensation", choices=COMPENSATIONS, default="refined")
    d.add_argument("--seed", type=int, default=1)


def run(args) -> int:
    f, delta0, K = args.frequency, args.delta0, args.window
    omega = 2 * np.pi * f
    k_alpha = args.k_alpha
    n = int(round(args.duration / delta0))
    if n < K + 1:
        print(f"accel-rt demo: --duration {args.duration} s gives {n} samples, fewer than "
              f"one window of {K}; use a longer duration", file=sys.stderr)
        return 2
    accel_true = G * args.g
    noise = WhiteNoise(args.sigma_white) + AR1Noise(args.sigma_ar1, args.rho)
    t0 = time.perf_counter()
    est = WindowEstimator(omega, delta0, K, noise=noise, xi=args.xi, basis="damped",
                          compensation=args.compensation, k_alpha=k_alpha)
    t_pre = time.perf_counter() - t0
    rec = sim.simulate(n, delta0, omega, amplitude=np.deg2rad(args.amplitude), phase=0.3,
                       xi=args.xi, acceleration=accel_true, k_alpha=k_alpha,
                       sigma_white=args.sigma_white, sigma_ar1=args.sigma_ar1, rho=args.rho,
                       lsb=1e-9, seed=args.seed)
    print(f"accel-rt {__version__} demo: simulated instrument, f = {f:g} Hz, δ0 = "
          f"{delta0 * 1e3:g} ms, K = {K}, ξ = {args.xi:g}, swing {args.amplitude:g}°, "
          f"compensation = {args.compensation}")
    print(f"weights precomputed in {t_pre * 1e3:.1f} ms; σ(a) per window = "
          f"{est.sigma_alpha_h * abs(k_alpha):.3e} m/s² (CRLB, eq. 10)")
    # Feed the samples as they would arrive: one block per simulated second.
    block = max(1, int(round(1.0 / delta0)))
    history = rec.angle[:0]
    errors = []
    t_proc = 0.0
    for start in range(0, n, block):
        chunk = rec.angle[start:start + block]
        history = np.concatenate([history[-(K - 1):], chunk])
        if history.size < K:
            print(f"  t = {(start + chunk.size) * delta0:6.1f} s  warming up "
                  f"({history.size}/{K} samples)")
            continue
        t1 = time.perf_counter()
        out = est.process(history)
        t_proc += time.perf_counter() - t1
        err = out.acceleration - accel_true
        errors.append(err)
        print(f"  t = {(start + chunk.size) * delta0:6.1f} s  a = {out.acceleration[-1]:.9f} "
              f"± {out.sigma_acceleration[-1]:.1e} m/s²  swing {np.rad2deg(out.amplitude[-1]):.4f}°"
              f"  Δα_H = {out.delta_alpha_h[-1]:+.2e} rad")
    err = np.concatenate(errors)
    print(f"report over {err.size} windows (true a = {accel_true:.9f} m/s²):")
    print(f"  bias {err.mean():+.3e}  RMS {np.sqrt(np.mean(err**2)):.3e}  max |err| "
          f"{np.max(np.abs(err)):.3e} m/s²   (CRLB σ {est.sigma_alpha_h * abs(k_alpha):.3e})")
    print(f"  estimator throughput {err.size / max(t_proc, 1e-9) / 1e6:.2f} M windows/s")
    return 0
