"""Where ``compensation="paper"`` is worse than no compensation (issue 14, item 4).

Eq. (17) keeps first-order Taylor terms in ξ and in the nonlinearity around (ω, ξ = 0).
With the damped basis the decay is modelled by the basis, and eq. (17)'s frequency-drift
term −(A³/16)·ωt·cos θ is then projected through a d_H that no longer annihilates t·cos ωt
(with ``robust=True`` the robust columns already absorb the true drift, so the term is
pure error). This script measures, for the damped basis (and, as a control, the linear
one), the worst |bias| of α̂_H over 12 window phases of an exact 2° swing of eq. (1)
(DOP853, rtol 1e-12, noise-free; default noise model of accel_rt/config.py for R),
with "none" and with "paper", over f ∈ {2, 5, 10} Hz, K ∈ {500, 1000, 1234, 2000, 3210},
ξ on a log grid, robust off/on, and prints per row the ratio paper/none, the smallest ξωT0
at which paper is no better than none (ratio ≥ 1) and at which it is clearly worse
(ratio > 1.2). ``accel_rt.estimation.diagnostics`` takes its warning thresholds
(``PAPER_DAMPED_LIMIT``) from the summary lines printed at the end.

Run: python tools/bench_paper_boundary.py            (36 min at load ≈ 12, 2 shared cores)
     python tools/bench_paper_boundary.py --quick    (f = 5 Hz only)
"""

from __future__ import annotations

import argparse
import itertools
import time
import warnings

import numpy as np

from accel_rt.config import DEFAULT
from accel_rt.estimation import WindowEstimator
from accel_rt.estimation.compensation import paper_compensation, pendulum_swings

DELTA0 = 1e-3
AMPLITUDE = np.deg2rad(2.0)
XIS = (1e-5, 3e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2)


def worst_biases(f, K, xi, basis, robust):
    """(worst |bias| none, worst |bias| paper) over 12 phases of an exact 2° swing."""
    omega = 2 * np.pi * f
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = WindowEstimator(
            omega,
            DELTA0,
            K,
            DEFAULT.noise.model(),
            xi=xi,
            basis=basis,
            compensation="none",
            robust=robust,
        )
    paper = paper_compensation(
        est.weights[0], est.design.time, omega, xi, 0.0, include_xi=(basis == "linear")
    )
    period = int(np.ceil(2 * np.pi / (omega * DELTA0)))
    t = np.arange(K + period) * DELTA0
    swing = pendulum_swings([AMPLITUDE], omega, xi, t)[0]
    r = est.process(swing)
    pick = np.linspace(0, period, 12, endpoint=False).astype(int)
    h, c, s = r.alpha_h[pick], r.alpha_c[pick], r.alpha_s[pick]
    return float(np.max(np.abs(h))), float(np.max(np.abs(h - paper(c, s))))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="f = 5 Hz only")
    args = ap.parse_args(argv)
    freqs = (5,) if args.quick else (2, 5, 10)
    t0 = time.perf_counter()
    crossing, clearly, worst = {}, {}, {}
    print("ratio = worst |bias| paper / worst |bias| none at each ξ (A = 2°, δ0 = 1 ms)")
    print(
        "basis   f   K    robust  "
        + " ".join(f"{x:>7.0e}" for x in XIS)
        + "   first ξωT0: ratio ≥ 1, > 1.2"
    )
    for basis, f, K, robust in itertools.product(
        ("damped", "linear"), freqs, (500, 1000, 1234, 2000, 3210), (False, True)
    ):
        ratios, first, first2 = [], None, None
        key = (basis, robust)
        for xi in XIS:
            none, paper = worst_biases(f, K, xi, basis, robust)
            q = paper / none
            ratios.append(q)
            x = xi * 2 * np.pi * f * K * DELTA0
            if first is None and q >= 1:
                first = x
            if first2 is None and q > 1.2:
                first2 = x
            worst[key] = max(worst.get(key, 0.0), q)
        for table, v in ((crossing, first), (clearly, first2)):
            if v is not None:
                table[key] = min(table.get(key, np.inf), v)
        marks = [f"{v:.3g}" if v is not None else "never" for v in (first, first2)]
        print(
            f"{basis:7s} {f:2d} {K:5d}  {robust!s:6s}  "
            + " ".join(f"{q:7.2g}" for q in ratios)
            + f"   {marks[0]}, {marks[1]}",
            flush=True,
        )
    print()
    for basis, robust in itertools.product(("damped", "linear"), (False, True)):
        key = (basis, robust)
        v, v2 = (
            f"{t[key]:.3g}" if key in t else f"never (ξ ≤ {XIS[-1]:g})" for t in (crossing, clearly)
        )
        print(
            f"basis={basis}, robust={robust!s:5s}: smallest ξωT0 with paper ≥ none {v}, "
            f"with paper > 1.2 × none {v2}; largest ratio {worst[key]:.3g}"
        )
    print(f"elapsed {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
