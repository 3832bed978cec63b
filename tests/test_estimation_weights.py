"""Exact identities of the GLS weights (eq. 9), the covariance (eq. 10), and validation."""

import numpy as np
import pytest
import scipy.linalg as sla

from accel_rt.estimation import (
    AR1Noise,
    AutocovarianceNoise,
    WhiteNoise,
    WindowEstimator,
)

OMEGA = 2 * np.pi * 5.0
DELTA0 = 1e-3

NOISES = {
    "white": WhiteNoise(1e-6),
    "ar1": AR1Noise(1e-6, 0.9),
    "white+ar1": WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95),
    "white+ar1+ar1": WhiteNoise(1e-6) + AR1Noise(5e-7, 0.9) + AR1Noise(3e-7, 0.99),
    "acov": AutocovarianceNoise(
        1e-12 * 0.8 ** np.arange(30) * np.cos(0.2 * np.arange(30)) + 1e-12 * (np.arange(30) == 0)
    ),
}


def dense_weights(H, R):
    """Reference D = (Hᵀ R⁻¹ H)⁻¹ Hᵀ R⁻¹ from a dense Cholesky of R."""
    f = sla.cho_factor(R)
    RiH = sla.cho_solve(f, H)
    B = H.T @ RiH
    return np.linalg.solve(B, RiH.T), np.linalg.inv(B)


@pytest.mark.parametrize("noise", NOISES.values(), ids=NOISES.keys())
@pytest.mark.parametrize(
    "basis,xi,robust", [("linear", 0.0, False), ("damped", 0.01, False), ("damped", 0.01, True)]
)
def test_weights_reproduce_the_model_columns(noise, basis, xi, robust):
    K = 1234  # not a whole number of periods
    est = WindowEstimator(
        OMEGA, DELTA0, K, noise=noise, xi=xi, basis=basis, robust=robust, compensation="none"
    )
    H = est.design.matrix()
    # D·H = I: d_H·1 = 1, d_H annihilates sin/cos, d_C and d_S reproduce their own column
    # (and every nuisance column is annihilated by all three rows).
    np.testing.assert_allclose(est.weights @ H, np.eye(3, H.shape[1]), atol=1e-10)


@pytest.mark.parametrize("noise", NOISES.values(), ids=NOISES.keys())
def test_weights_and_covariance_equal_a_dense_gls_solve(noise):
    K = 600
    est = WindowEstimator(OMEGA, DELTA0, K, noise=noise, compensation="none")
    H = est.design.matrix()
    D_ref, cov_ref = dense_weights(H, noise.covariance(K))
    scale = np.abs(D_ref).max()
    np.testing.assert_allclose(est.weights, D_ref, atol=1e-9 * scale)
    np.testing.assert_allclose(
        est.covariance, cov_ref, rtol=1e-8, atol=1e-10 * np.abs(cov_ref).max()
    )


def test_large_window_general_noise_uses_pcg_and_matches_dense():
    # K above the dense limit: the general Toeplitz path is PCG; compare with Cholesky.
    K = 3100
    noise = NOISES["white+ar1+ar1"]
    est = WindowEstimator(OMEGA, DELTA0, K, noise=noise, compensation="none")
    D_ref, cov_ref = dense_weights(est.design.matrix(), noise.covariance(K))
    np.testing.assert_allclose(est.weights, D_ref, atol=1e-8 * np.abs(D_ref).max())
    np.testing.assert_allclose(
        est.covariance, cov_ref, rtol=1e-7, atol=1e-9 * np.abs(cov_ref).max()
    )


def test_nuisance_and_drift_columns_are_annihilated_by_state_rows():
    K = 1500
    est = WindowEstimator(
        OMEGA,
        DELTA0,
        K,
        noise=NOISES["white+ar1"],
        nuisance_hz=(50.0, 13.0),
        drift=True,
        compensation="none",
    )
    assert est.weights.shape == (3, K)
    H = est.design.matrix()
    assert H.shape == (K, 3 + 4 + 1)
    np.testing.assert_allclose(est.weights @ H, np.eye(3, H.shape[1]), atol=1e-9)
    # A 50 Hz disturbance and a ramp leave α̂_H untouched; without the columns they do not.
    t = est.design.time
    x = 0.02 + 1e-4 * np.sin(2 * np.pi * 50 * t + 0.4) + 3e-5 * (t - t.mean())
    assert abs(est.estimate(x).alpha_h - 0.02) < 1e-13
    plain = WindowEstimator(OMEGA, DELTA0, K, noise=NOISES["white+ar1"], compensation="none")
    assert abs(plain.estimate(x).alpha_h - 0.02) > 1e-8


def test_drift_estimate_is_the_level_at_the_window_centre():
    K = 2000
    est = WindowEstimator(OMEGA, DELTA0, K, drift=True, compensation="none")
    t = est.design.time
    x = 0.01 + 2e-3 * t
    assert est.estimate(x).alpha_h == pytest.approx(0.01 + 2e-3 * t.mean(), abs=1e-14)


@pytest.mark.parametrize("name", ["white", "ar1"])
def test_covariance_matches_monte_carlo(name):
    noise = NOISES[name]
    K, n = 300, 4000
    est = WindowEstimator(OMEGA, DELTA0, K, noise=noise, compensation="none")
    rng = np.random.default_rng(42)
    L = np.linalg.cholesky(noise.covariance(K))
    X = (L @ rng.standard_normal((K, n))).T
    Z = X @ est.weights.T
    mc = np.cov(Z.T)
    # A sample variance from n draws has relative standard error √(2/n) ≈ 2.2 %: allow 4σ.
    tol = 4 * np.sqrt(2 / n)
    np.testing.assert_allclose(np.diag(mc), np.diag(est.covariance), rtol=tol)
    corr = mc / np.sqrt(np.outer(np.diag(mc), np.diag(mc)))
    corr_th = est.covariance / np.sqrt(np.outer(np.diag(est.covariance), np.diag(est.covariance)))
    np.testing.assert_allclose(corr, corr_th, atol=4 / np.sqrt(n))


def test_ols_on_correlated_noise_is_worse_than_the_crlb():
    K = 500
    true = AR1Noise(1e-6, 0.95)
    gls = WindowEstimator(OMEGA, DELTA0, K, noise=true, compensation="none")
    ols = WindowEstimator(OMEGA, DELTA0, K, noise=WhiteNoise(1.0), compensation="none")
    R = true.covariance(K)
    var_ols = ols.weights[0] @ R @ ols.weights[0]
    assert var_ols > gls.covariance[0, 0] * 1.01
    # GLS is the best linear unbiased estimator: its own variance is d_H R d_Hᵀ = cov₀₀.
    assert gls.weights[0] @ R @ gls.weights[0] == pytest.approx(gls.covariance[0, 0], rel=1e-9)


def test_structured_solves_are_fast_at_k_20000():
    import time

    t0 = time.perf_counter()
    WindowEstimator(OMEGA, DELTA0, 20_000, noise=NOISES["white+ar1"], compensation="none")
    # Generous bound (the benchmark quotes the real figure, milliseconds): this guards the
    # O(K) path against a regression to an O(K²) or O(K³) solve.
    assert time.perf_counter() - t0 < 5.0


# -- validation ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs,words",
    [
        (dict(window=3), ["window = 3", "at least 4 samples"]),
        (dict(window=2.5), ["window = 2.5", "integer"]),
        (dict(omega=2 * np.pi * 600), ["≥ π", "Nyquist"]),
        (dict(omega=-1.0), ["omega = -1.0", "> 0"]),
        (dict(delta0=0.0), ["delta0 = 0.0"]),
        (dict(basis="cubic"), ["basis = 'cubic'", "linear"]),
        (dict(compensation="magic"), ["compensation = 'magic'", "refined"]),
        (dict(xi=1.5), ["xi = 1.5"]),
        (dict(k_alpha=0.0), ["k_alpha = 0.0"]),
        (dict(nuisance_hz=(700.0,)), ["nuisance_hz", "700"]),
        (dict(noise="white"), ["noise = 'white'"]),
        (dict(nuisance_hz=(5.0,)), ["not identifiable", "nuisance"]),
    ],
)
def test_bad_arguments_raise_value_error_naming_argument_and_reason(kwargs, words):
    args = dict(omega=OMEGA, delta0=DELTA0, window=1000)
    args.update(kwargs)
    with pytest.raises(ValueError) as exc:
        WindowEstimator(**args)
    for w in words:
        assert w in str(exc.value)


def test_noise_model_validation():
    with pytest.raises(ValueError, match="rho = 1.0"):
        AR1Noise(1.0, 1.0)
    with pytest.raises(ValueError, match="sigma"):
        WhiteNoise(-1.0)
    with pytest.raises(ValueError, match=r"acov\[1\]"):
        AutocovarianceNoise([1.0, 1.5])
    # |r_k| ≤ r_0 everywhere, yet not positive definite: caught by the solve.
    bad = AutocovarianceNoise([1.0, 0.9, 0.0, -0.9])
    with pytest.raises(ValueError, match="not positive definite"):
        WindowEstimator(OMEGA, DELTA0, 100, noise=bad)


def test_estimate_and_process_validate_their_input():
    est = WindowEstimator(OMEGA, DELTA0, 100, compensation="none")
    with pytest.raises(ValueError, match=r"shape \(99,\).*\(100,\)"):
        est.estimate(np.zeros(99))
    x = np.zeros(100)
    x[17] = np.nan
    with pytest.raises(ValueError, match=r"x\[17\] = nan"):
        est.estimate(x)
    with pytest.raises(ValueError, match="at least window = 100"):
        est.process(np.zeros(50))
    with pytest.raises(ValueError, match="1-D"):
        est.process(np.zeros((2, 200)))
