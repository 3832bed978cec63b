"""Design checks (issue 14, item 4): degenerate designs refused with their cause, paper
compensation warned about where it is measured worse than none — against independent
truths (a swing pushed through the weights; exact swings of eq. (1) by solve_ivp)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from accel_rt.config import DEFAULT, from_dict
from accel_rt.estimation import WhiteNoise, WindowEstimator
from accel_rt.estimation.design import Design
from accel_rt.estimation.diagnostics import (
    IDENTITY_ERROR_LIMIT,
    PAPER_DAMPED_LIMIT,
    AccuracyWarning,
    check_compensation,
    check_design,
)

DELTA0 = 1e-3


def _omega(f_delta0):
    return 2 * math.pi * f_delta0 / DELTA0


def test_degenerate_design_of_the_issue_is_refused_with_its_cause():
    # K = 7, f·δ0 = 0.005, robust: 0.035 of a period, columns nearly polynomials in t
    with pytest.raises(ValueError) as err:
        WindowEstimator(_omega(0.005), DELTA0, 7, robust=True)
    msg = str(err.value)
    assert "cannot separate" in msg and "swing cos" in msg and "level α_H" in msg
    assert "0.035 swing periods" in msg
    assert "lengthen the window to K ≥" in msg and "robust=False" in msg


def test_refusal_reflects_a_real_leak_of_the_swing_into_alpha_h():
    """Independent of the measures: push a 2° sinusoid through the weights the design
    yields. In exact arithmetic d_H·sin = 0; the refused design hands a large part to
    α̂_H, the accepted ones nothing measurable."""
    amp = math.radians(2.0)
    for K, robust, refused in ((7, True, True), (7, False, False), (2000, True, False)):
        d = Design(_omega(0.005), DELTA0, K, robust=robust)
        H = d.matrix()
        noise = WhiteNoise(1.0)
        RiH = noise.solve(H)
        B = H.T @ RiH
        D = np.linalg.solve(B, RiH.T)
        report = check_design(H, RiH, B, D, d, noise, refuse=False)
        assert report.refused == refused
        swing = amp * np.sin(d.omega * d.time + 0.3)
        leak = abs(D[0] @ swing)
        if refused:
            assert leak > amp * IDENTITY_ERROR_LIMIT
            assert "lengthen the window" in report.advice
        else:
            assert leak < 1e-12


def test_the_advice_is_checked_not_guessed():
    with pytest.raises(ValueError) as err:
        WindowEstimator(_omega(0.005), DELTA0, 7, robust=True)
    k_min = int(str(err.value).split("K ≥ ")[1].split()[0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the suggested window passes without a word
        WindowEstimator(_omega(0.005), DELTA0, k_min, robust=True)
        WindowEstimator(_omega(0.005), DELTA0, 7, robust=False)  # the other suggestion


def test_good_designs_pass_silently():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        est = DEFAULT.build_estimator(window=500)
        for kw in ({}, {"drift": True}, {"nuisance_hz": (50.0,)}, {"basis": "linear"}):
            e = WindowEstimator(_omega(0.005), DELTA0, 1000, robust=True, **kw)
            assert e.design_report.identity_error < 1e-12
            assert e.design_report.reason == ""
    assert est.design_report.condition < 1e3
    assert est.design_report.identity_error < 1e-12


def test_ill_conditioned_but_usable_design_warns():
    # κ ≈ 3e10 > 1e10 while |D·H − I| ≈ 1e-7 stays below the refusal limit
    with pytest.warns(AccuracyWarning, match="ten of sixteen digits"):
        est = WindowEstimator(_omega(0.005), DELTA0, 17, robust=True)
    assert est.design_report.ill_conditioned and not est.design_report.refused


def test_nuisance_aliasing_the_swing_is_named():
    # a nuisance line 1e-5 Hz from the swing cannot be told apart over 1 s
    with pytest.raises(ValueError, match="swing cos, nuisance cos at 5.00001 Hz") as err:
        WindowEstimator(_omega(0.005), DELTA0, 1000, nuisance_hz=(5.00001,))
    assert "drop nuisance_hz (5.00001,)" in str(err.value)


def _pendulum(amp, phase, omega, xi, t):
    """Eq. (1) from the state (A sin φ, Aω cos φ), independently of the package."""

    def rhs(_, y):
        return [y[1], -2 * xi * omega * y[1] - omega**2 * math.sin(y[0])]

    y0 = [amp * math.sin(phase), amp * omega * math.cos(phase)]
    sol = solve_ivp(rhs, (0.0, t[-1]), y0, method="DOP853", t_eval=t, rtol=1e-12, atol=1e-15)
    return sol.y[0]


def _worst_bias(est, omega, xi):
    t = est.design.time
    alpha_h = 0.05
    out = 0.0
    for phase in np.linspace(0, 2 * math.pi, 4, endpoint=False):
        x = alpha_h + _pendulum(math.radians(2.0), phase, omega, xi, np.concatenate(([0.0], t)))[1:]
        out = max(out, abs(est.estimate(x).alpha_0h - alpha_h))
    return out


def test_paper_warning_fires_where_paper_is_worse_than_none():
    """The demo's path (config with compensation = "paper": damped, robust, ξωT0 = 0.063)
    warns, and an exact swing shows paper really is worse than none there; below the
    limit (robust off, ξωT0 = 0.0063) it is silent and paper really is better."""
    cfg = from_dict({"estimator": {"compensation": "paper", "window": 1000}}, "test", base=DEFAULT)
    i = cfg.instrument
    assert i.xi * i.omega * 1.0 >= PAPER_DAMPED_LIMIT[True]
    with pytest.warns(AccuracyWarning, match="compensation='paper' with basis='damped'"):
        paper = cfg.build_estimator()
    none = cfg.build_estimator(compensation="none")
    assert _worst_bias(paper, i.omega, i.xi) > _worst_bias(none, i.omega, i.xi)

    xi = 1e-3
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        paper = cfg.build_estimator(robust=False, xi=xi / 5)
    none = cfg.build_estimator(robust=False, xi=xi / 5, compensation="none")
    assert xi / 5 * i.omega * 1.0 < PAPER_DAMPED_LIMIT[False]
    assert _worst_bias(paper, i.omega, xi / 5) < _worst_bias(none, i.omega, xi / 5)


def test_paper_warning_not_for_linear_basis_or_other_modes():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for kw in (
            {"basis": "linear", "compensation": "paper"},
            {"basis": "damped", "compensation": "none"},
            {"basis": "damped", "compensation": "refined"},
        ):
            WindowEstimator(_omega(0.005), DELTA0, 1000, xi=0.02, robust=True, **kw)
        assert not check_compensation("paper", "damped", 1e-4, 31.4, 1.0, False)
    with pytest.warns(AccuracyWarning, match="ξωT0 = 0.628"):
        assert check_compensation("paper", "damped", 0.02, 31.4159, 1.0, False)
