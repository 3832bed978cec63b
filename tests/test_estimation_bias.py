"""Bias of α̂_H against the exact pendulum (accel_rt.sim), and process ≡ estimate."""

import functools

import numpy as np
import pytest

from accel_rt import sim
from accel_rt.estimation import AR1Noise, AutocovarianceNoise, WhiteNoise, WindowEstimator

DELTA0 = 1e-3
PHASES = np.arange(12) * 2 * np.pi / 12
ALPHA_H = 0.01


@functools.lru_cache(maxsize=64)
def truth_windows(K, amplitude, xi, omega_true):
    """Exact swings over one window for the 12 phases (cached: the ODE is the slow part)."""
    t = np.arange(1, K + 1) * DELTA0
    return np.stack([ALPHA_H + sim.swing(t, amplitude, phi, omega_true, xi) for phi in PHASES])


def worst_bias(est, amplitude, xi, omega_true=None):
    omega_true = est.omega if omega_true is None else omega_true
    X = truth_windows(est.window, amplitude, xi, omega_true)
    return float(np.max(np.abs([est.estimate(x).alpha_0h - ALPHA_H for x in X])))


def test_method_md_sanity_figures():
    # METHOD.md §6: f = 5 Hz, K = 1000, A = 2°, ξ = 0 — uncompensated ≈ 2.7e-6 rad,
    # after the compensation of §5 below 1e-9 rad.
    omega, A = 2 * np.pi * 5, np.deg2rad(2.0)
    none = WindowEstimator(omega, DELTA0, 1000, compensation="none")
    paper = WindowEstimator(omega, DELTA0, 1000, compensation="paper")
    assert 2.5e-6 < worst_bias(none, A, 0.0) < 2.9e-6
    assert worst_bias(paper, A, 0.0) < 1e-9


def test_paper_mode_is_equation_17_exactly():
    # An independent, literal implementation of eq. (17) on the estimator's own d_H.
    omega, K = 2 * np.pi * 5, 1234
    xi, d_omega = 2e-3, 0.05
    est = WindowEstimator(omega, DELTA0, K, xi=xi, delta_omega=d_omega, compensation="paper")
    t = est.design.time
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = (
            ALPHA_H
            + np.deg2rad(2) * np.sin(omega * t + rng.uniform(0, 2 * np.pi))
            + 1e-5 * rng.standard_normal(K)
        )
        r = est.estimate(x)
        A, phi = np.hypot(r.alpha_c, r.alpha_s), np.arctan2(r.alpha_s, r.alpha_c)
        assert r.amplitude == pytest.approx(A, rel=1e-14)
        assert r.phase == pytest.approx(phi, abs=1e-14)
        theta = omega * t + phi
        h = (
            A**3 / 192 * np.sin(3 * theta)
            - A**3 / 16 * omega * t * np.cos(theta)
            - A * xi * omega * t * np.sin(theta)
            + A * d_omega * t * np.cos(theta)
        )
        expected = est.weights[0] @ h
        assert r.delta_alpha_h == pytest.approx(expected, rel=1e-11, abs=1e-20)
        assert r.alpha_0h == r.alpha_h - r.delta_alpha_h
    # With the damped basis the ξ term is left out.
    damped = WindowEstimator(omega, DELTA0, K, xi=xi, basis="damped", compensation="paper")
    r = damped.estimate(x)
    A, phi = r.amplitude, r.phase
    theta = omega * t + phi
    h = A**3 / 192 * np.sin(3 * theta) - A**3 / 16 * omega * t * np.cos(theta)
    assert r.delta_alpha_h == pytest.approx(damped.weights[0] @ h, rel=1e-11)


def test_paper_delta_omega_term_corrects_a_miscalibrated_frequency():
    omega_true = 2 * np.pi * 5
    d_omega = 2e-3 * omega_true  # the a-priori ω is 0.2 % low
    omega_prior = omega_true - d_omega
    A = np.deg2rad(0.5)
    # Δω is "true small-swing frequency minus the ω used in H".
    with_term = WindowEstimator(
        omega_prior, DELTA0, 1000, delta_omega=d_omega, compensation="paper"
    )
    without = WindowEstimator(omega_prior, DELTA0, 1000, compensation="paper")
    b_with = worst_bias(with_term, A, 0.0, omega_true)
    b_without = worst_bias(without, A, 0.0, omega_true)
    assert b_with < 0.1 * b_without


# The grid: whole and non-whole numbers of periods, ξ up to 1e-2, A up to 2°.
GRID = [
    (f, K, A, xi)
    for f in (2.0, 10.0)
    for K in (1000, 1234)
    for A in (np.deg2rad(1.0), np.deg2rad(2.0))
    for xi in (0.0, 1e-3, 1e-2)
]


@pytest.mark.parametrize("f,K,A,xi", GRID)
def test_refined_meets_the_bias_targets(f, K, A, xi):
    omega = 2 * np.pi * f
    for basis in ("linear", "damped"):
        est = WindowEstimator(omega, DELTA0, K, xi=xi, basis=basis, compensation="refined")
        limit = 1e-9 if xi <= 1e-3 else 1e-8
        assert worst_bias(est, A, xi) <= limit, basis


@pytest.mark.parametrize("f,K,A,xi", [g for g in GRID if g[2] == np.deg2rad(2.0)])
def test_none_and_paper_biases_behave_as_the_article_says(f, K, A, xi):
    omega = 2 * np.pi * f
    none = worst_bias(WindowEstimator(omega, DELTA0, K, xi=xi, compensation="none"), A, xi)
    paper = worst_bias(WindowEstimator(omega, DELTA0, K, xi=xi, compensation="paper"), A, xi)
    assert none > 5e-8  # the linearization error is real
    if xi == 0.0:
        assert paper < 0.05 * none  # first order in A² removes most of it
    if xi == 1e-2:
        assert paper > 1e-7  # and the first-order ξ term fails where ξωT0 is not small


def test_refined_with_noise_is_unbiased_to_well_below_sigma():
    omega, K, xi = 2 * np.pi * 5, 2000, 5e-3
    est = WindowEstimator(
        omega, DELTA0, K, noise=WhiteNoise(1e-6), xi=xi, basis="damped", compensation="refined"
    )
    rng = np.random.default_rng(5)
    t = est.design.time
    errs = []
    for phi in np.linspace(0, 2 * np.pi, 8, endpoint=False):
        clean = ALPHA_H + sim.swing(t, np.deg2rad(2.0), phi, omega, xi)
        for _ in range(6):
            x = clean + sim.white_noise(K, 1e-6, rng)
            errs.append(est.estimate(x).alpha_0h - ALPHA_H)
    errs = np.array(errs)
    assert abs(errs.mean()) < 4 * est.sigma_alpha_h / np.sqrt(errs.size)
    assert errs.std() == pytest.approx(est.sigma_alpha_h, rel=0.35)


@pytest.mark.parametrize(
    "xi,omega_err,xi_err", [(0.0, 1e-4, 0.0), (1e-2, 0.0, 1e-2), (1e-2, 1e-5, 1e-3)]
)
def test_robust_columns_absorb_errors_in_the_a_priori_omega_and_xi(xi, omega_err, xi_err):
    # The physics runs at ω(1+ε_ω), ξ(1+ε_ξ); the estimator only knows ω, ξ.
    omega, K, A = 2 * np.pi * 5, 1234, np.deg2rad(2.0)
    X = truth_windows(K, A, xi * (1 + xi_err), omega * (1 + omega_err))
    plain = WindowEstimator(omega, DELTA0, K, xi=xi, basis="damped", compensation="refined")
    robust = WindowEstimator(
        omega, DELTA0, K, xi=xi, basis="damped", compensation="refined", robust=True
    )
    b_plain = max(abs(plain.estimate(x).alpha_0h - ALPHA_H) for x in X)
    b_robust = max(abs(robust.estimate(x).alpha_0h - ALPHA_H) for x in X)
    assert b_plain > 2e-7  # a calibration error of this size ruins the plain estimate ...
    assert b_robust < 3e-9  # ... and is absorbed by the ω/ξ sensitivity columns
    assert robust.sigma_alpha_h < 1.02 * plain.sigma_alpha_h  # for < 2 % more noise


# -- process ≡ estimate --------------------------------------------------------------------

CASES = {
    "white-linear": dict(noise=WhiteNoise(1e-6)),
    "ar1-damped": dict(noise=AR1Noise(1e-6, 0.9), basis="damped", xi=0.01),
    "white+ar1-edges": dict(noise=WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95)),
    "two-ar1-direct": dict(noise=WhiteNoise(1e-6) + AR1Noise(5e-7, 0.9) + AR1Noise(3e-7, 0.99)),
    "nuisance-drift": dict(noise=WhiteNoise(1e-6), nuisance_hz=(50.0,), drift=True),
    "acov-direct": dict(noise=AutocovarianceNoise(1e-12 * 0.5 ** np.arange(8))),
    "robust-damped": dict(noise=AR1Noise(1e-6, 0.9), basis="damped", xi=0.01, robust=True),
    "robust-drift": dict(noise=WhiteNoise(1e-6), robust=True, drift=True),
}


def case_id(case):
    return next(k for k, v in CASES.items() if v is case)


@functools.lru_cache(maxsize=1)
def _stream():
    return sim.simulate(
        70_000,
        DELTA0,
        2 * np.pi * 5,
        amplitude=np.deg2rad(1.5),
        phase=0.7,
        acceleration=0.2,
        sigma_white=1e-6,
        sigma_ar1=1e-6,
        rho=0.9,
        harmonic=((50.0, 1e-5, 0.1),),
        seed=11,
    ).angle


@pytest.mark.parametrize("mode", ["none", "paper", "refined"])
@pytest.mark.parametrize("case", CASES.values(), ids=CASES.keys())
def test_process_equals_estimate_window_by_window(case, mode):
    omega, K = 2 * np.pi * 5, 700
    est = WindowEstimator(omega, DELTA0, K, compensation=mode, **case)
    # Longer than one processing chunk, so chunk seams are crossed.
    x = _stream()
    s = est.process(x)
    # Each case exercises the path it is named for.
    assert est.plan.sliding == ("direct" not in case_id(case))
    assert s.alpha_h.shape == (x.size - K + 1,)
    scale = np.abs(x).max()
    for j in [0, 1, 2, 999, 32_767, 32_768, 40_001, x.size - K]:
        r = est.estimate(x[j : j + K])
        for field in ("alpha_h", "alpha_c", "alpha_s", "alpha_0h", "delta_alpha_h", "acceleration"):
            assert abs(getattr(s, field)[j] - getattr(r, field)) <= 1e-12 * scale, (field, j)
        assert s.amplitude[j] == pytest.approx(r.amplitude, rel=1e-9)
        assert s.sigma_alpha_h[j] == r.sigma_alpha_h


def test_acceleration_uses_k_alpha_and_sigma_is_the_crlb():
    est = WindowEstimator(
        2 * np.pi * 5, DELTA0, 500, noise=WhiteNoise(2e-6), k_alpha=9.81, compensation="none"
    )
    x = np.full(500, 0.001)
    r = est.estimate(x)
    assert r.acceleration == pytest.approx(9.81 * 0.001, rel=1e-12)
    assert r.sigma_alpha_h == pytest.approx(np.sqrt(est.covariance[0, 0]), rel=1e-15)
    assert r.sigma_acceleration == pytest.approx(9.81 * r.sigma_alpha_h, rel=1e-15)
