"""Masked windows compensated exactly (issue 14, item 5).

Truth independent of the package: eq. (1) integrated here with scipy's solve_ivp (DOP853,
rtol 1e-12) from a state (A sin φ, Aω cos φ) — not the released-from-rest swings the
compensation is trained on — and the masked GLS by a dense solve with R restricted to
the samples present. The worst |α̂_0H − α_H| of windows with a 50-sample gap must stay
≤ 1e-8 rad at 2° (the full-window map left up to 4.3e-8)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from accel_rt.config import DEFAULT
from accel_rt.stream.masked import MaskedSolver
from accel_rt.stream.sliding import SlidingEstimator

ALPHA_H = 0.098  # rad: 9.8 m/s² through the default K_α = 100
GAP = 50
_CACHE = {}


def _pendulum(amp, phase, omega, xi, n, delta0):
    """Samples 1..n of eq. (1) at i·δ0 from the state (A sin φ, Aω cos φ) at t = 0."""

    def rhs(_, y):
        return [y[1], -2 * xi * omega * y[1] - omega**2 * math.sin(y[0])]

    t = np.arange(n + 1) * delta0
    sol = solve_ivp(
        rhs,
        (0.0, t[-1]),
        [amp * math.sin(phase), amp * omega * math.cos(phase)],
        method="DOP853",
        t_eval=t,
        rtol=1e-12,
        atol=1e-15,
    )
    assert sol.success
    return sol.y[0][1:]


def _solver(K, xi):
    key = (K, xi)
    if key not in _CACHE:
        est = DEFAULT.build_estimator(window=K, xi=xi)
        _CACHE[key] = est, MaskedSolver(est)
    return _CACHE[key]


def _dense_masked_weights(est, missing):
    """Weights of GLS on the samples present with R restricted to them (dense solves)."""
    present = np.setdiff1d(np.arange(est.window), missing)
    H = est.design.matrix()[present]
    R = est.noise.covariance(est.window)[np.ix_(present, present)]
    RiH = np.linalg.solve(R, H)
    return present, np.linalg.solve(H.T @ RiH, RiH.T)[:3]


@pytest.mark.parametrize("K, xi", [(500, 0.0), (500, 1e-3), (500, 1e-2), (2000, 1e-3)])
def test_masked_bias_after_compensation_is_below_1e8(K, xi):
    est, solver = _solver(K, xi)
    period = int(2 * math.pi / (est.omega * est.delta0))
    offsets = np.arange(4) * (period // 4 + 7)  # windows at four phases of each swing
    swings = {
        a: ALPHA_H + _pendulum(math.radians(a), 0.3 * a, est.omega, xi, K + offsets[-1], est.delta0)
        for a in (2.0, 1.0)
    }
    worst_full_map = worst = 0.0
    for start in (0, K // 3, K - GAP):
        M = np.arange(start, start + GAP)
        present, W = _dense_masked_weights(est, M)
        for sw in swings.values():
            for o in offsets:
                x = sw[o : o + K]
                z_ref = W @ x[present]
                z, _, delta = solver.estimate(x, M, delta=True)
                np.testing.assert_allclose(z, z_ref, rtol=0, atol=1e-12)
                worst = max(worst, abs(z_ref[0] - delta - ALPHA_H))
                worst_full_map = max(
                    worst_full_map, abs(z_ref[0] - est.compensate(z_ref[1], z_ref[2]) - ALPHA_H)
                )
    assert worst <= 1e-8, worst
    if xi > 0 or K == 2000:
        # the test can fail: the full-window map on masked states misses the mark
        assert worst_full_map > 1e-8, worst_full_map


def test_sliding_gap_windows_are_compensated_and_batch_invariant():
    """End to end through SlidingEstimator (the hook where masked windows are finished):
    every window holding the gap is within 1e-8 of the truth, clean windows are what
    WindowEstimator.process gives, and the floats do not depend on the push sizes."""
    K, xi = 500, 1e-3
    est, _ = _solver(K, xi)
    n = 3 * K
    x = ALPHA_H + _pendulum(math.radians(2.0), 0.7, est.omega, xi, n, est.delta0)
    valid = np.ones(n, dtype=bool)
    valid[K + 100 : K + 100 + GAP] = False
    runs = []
    for block in (n, 37):
        s = SlidingEstimator(est)
        parts = [s.push(a, x[a : a + block], valid[a : a + block]) for a in range(0, n, block)]
        runs.append(
            {
                f: np.concatenate([getattr(p, f) for p in parts])
                for f in ("index", "alpha_0h", "delta_alpha_h", "missing")
            }
        )
    for r in runs[1:]:
        for f in r:
            np.testing.assert_array_equal(r[f], runs[0][f])
    r = runs[0]
    deg = r["missing"] > 0
    assert deg.sum() == K + GAP - 1
    # the windows that hold the gap only run out of the truth's swing slowly (decay)
    assert np.max(np.abs(r["alpha_0h"][deg] - ALPHA_H)) <= 1e-8
    clean = est.process(x)
    j = r["index"][~deg] - (K - 1)
    np.testing.assert_allclose(r["alpha_0h"][~deg], clean.alpha_0h[j], rtol=0, atol=1e-12)


@pytest.mark.parametrize("mode", ["paper", "none"])
def test_other_modes_keep_the_full_window_closed_form(mode):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # paper + damped warns (tested elsewhere)
        est = DEFAULT.build_estimator(window=300, compensation=mode)
    solver = MaskedSolver(est)
    assert solver.compensation is None
    x = ALPHA_H + _pendulum(math.radians(2.0), 0.2, est.omega, 1e-3, 300, est.delta0)
    z, _, delta = solver.estimate(x, np.arange(10, 60), delta=True)
    assert delta == est.compensate(float(z[1]), float(z[2]))


def test_long_windows_fit_the_model_in_pieces(monkeypatch):
    """Past _MASKED_CHUNK_FLOATS the training windows are fitted piece by piece (P·s of
    all of them would be 400 MB at K = 10⁵): the same model as in one piece."""
    import accel_rt.estimation.compensation as compensation

    est = DEFAULT.build_estimator(window=300)
    whole = MaskedSolver(est).compensation
    monkeypatch.setattr(compensation, "_MASKED_CHUNK_FLOATS", 300 * 37)
    pieces = MaskedSolver(est).compensation
    assert pieces.order == whole.order
    np.testing.assert_allclose(
        pieces.columns, whole.columns, rtol=0, atol=1e-9 * np.abs(whole.columns).max()
    )
