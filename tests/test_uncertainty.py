"""Calibrated uncertainties (issue 14, item 3): negative AR(1) correlation end to end,
records that cannot separate white from AR(1), the measured autocovariance, ring-down σ
under coloured noise. Seeded and small; the Monte Carlo figures are in
tools/bench_uncertainty.py (docs/CALIBRATION.md).
"""

import math

import numpy as np
import pytest
import scipy.linalg as sla

from accel_rt import sim
from accel_rt.estimation import (
    AR1Noise,
    AutocovarianceNoise,
    WhiteNoise,
    WindowEstimator,
    fit_noise,
    fit_ringdown,
)
from accel_rt.estimation.calibration import (
    _expected_sample_acov,
    _white_ar1_whitener,
    ringdown_model,
)

D0 = 1e-3
W = 2 * np.pi * 5.0


def _dense_ar1(sigma, rho, n):
    """σ²ρ^|i−j| written out element by element (independent of the model classes)."""
    lag = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    return sigma**2 * np.power(rho, lag)


# -- negative ρ: the noise model and the estimator -------------------------------------


@pytest.mark.parametrize("white", [0.0, 1e-6])
@pytest.mark.parametrize("rho", [-0.9, -0.4])
def test_process_with_negative_rho_equals_dense_gls(white, rho):
    K = 200
    R = _dense_ar1(7e-7, rho, K) + white**2 * np.eye(K)
    noise = AR1Noise(7e-7, rho) if white == 0 else WhiteNoise(white) + AR1Noise(7e-7, rho)
    roots = noise.edge_roots()
    if white:
        assert len(roots) == 1 and -1 < roots[0] < 0  # the edge transient alternates
    est = WindowEstimator(W, D0, K, noise=noise, compensation="none")
    H = est.design.matrix()
    RiH = np.linalg.solve(R, H)
    B = H.T @ RiH
    D = np.linalg.solve(B, RiH.T)[:3]
    np.testing.assert_allclose(est.weights, D, rtol=1e-7, atol=1e-9 * np.abs(D).max())
    assert est.sigma_alpha_h == pytest.approx(math.sqrt(np.linalg.inv(B)[0, 0]), rel=1e-9)
    rng = np.random.default_rng(3)
    x = 0.01 + 0.02 * np.sin(W * D0 * np.arange(3000) + 0.4) + 1e-6 * rng.standard_normal(3000)
    out = est.process(x)
    ref = np.lib.stride_tricks.sliding_window_view(x, K) @ D.T
    np.testing.assert_allclose(out.alpha_h, ref[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.alpha_c, ref[:, 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.alpha_s, ref[:, 2], rtol=0, atol=1e-12)


@pytest.mark.parametrize("rho", [-0.9, -0.5])
def test_fit_noise_recovers_negative_rho(rho):
    # 50 s of σ_AS = 1e-6 + σ_d = 2e-6 rad: σ_ρ ≈ 0.002 (ρ = −0.9) … 0.01 (ρ = −0.5)
    rec = sim.simulate(50_000, D0, W, sigma_white=1e-6, sigma_ar1=2e-6, rho=rho, lsb=1e-9, seed=11)
    r = fit_noise(rec.angle, D0, allan=False)
    assert r.terms == "white+ar1" and r.notes == ()
    assert abs(r.rho - rho) < 0.03
    assert abs(r.rho - rho) < 4 * r.rho_stderr
    assert abs(r.sigma_ar1 / 2e-6 - 1) < 4 * r.sigma_ar1_stderr / 2e-6
    assert abs(r.sigma_white / 1e-6 - 1) < 4 * r.sigma_white_stderr / 1e-6
    model = r.noise_model()
    assert isinstance(model.components()[1], AR1Noise) and model.components()[1].rho < 0
    assert r.correlation_time == pytest.approx(-D0 / math.log(abs(r.rho)))


# -- records that cannot separate the terms --------------------------------------------


def test_white_only_record_drops_the_ar1_term_with_a_note():
    rec = sim.simulate(30_000, D0, W, sigma_white=1e-6, lsb=1e-9, seed=2)
    r = fit_noise(rec.angle, D0, allan=False)
    assert r.terms == "white" and r.sigma_ar1 == 0 and r.rho == 0
    assert r.sigma_white == pytest.approx(1e-6, rel=0.03)
    assert len(r.notes) == 1 and "no AR(1) disturbance" in r.notes[0]
    assert "σ_d = 0 is used" in r.notes[0]
    assert isinstance(r.noise_model(), WhiteNoise)
    # asked for both terms, the same record is refused with what cannot be separated
    with pytest.raises(
        ValueError,
        match="cannot separate the white noise from the AR"
        r"\(1\) disturbance.*record longer",
    ):
        fit_noise(rec.angle, D0, allan=False, terms="white+ar1")


def test_ar1_only_record_drops_the_white_term():
    rec = sim.simulate(30_000, D0, W, sigma_ar1=1e-6, rho=-0.7, lsb=1e-9, seed=3)
    r = fit_noise(rec.angle, D0, allan=False)
    assert r.terms == "ar1" and r.sigma_white == 0
    assert abs(r.rho + 0.7) < 0.02 and "no white noise" in r.notes[0]
    assert isinstance(r.noise_model(), AR1Noise)


def test_loosely_separated_record_says_so():
    # small |ρ|: to first order white + AR(1) looks like an AR(1) of smaller ρ; the split
    # comes from second-order terms only (Fisher: variances correlate −0.991 at ρ = −0.3)
    rec = sim.simulate(50_000, D0, W, sigma_white=1e-6, sigma_ar1=1e-6, rho=-0.3, lsb=1e-9, seed=4)
    r = fit_noise(rec.angle, D0, allan=False)
    assert r.terms == "white+ar1"
    assert r.correlation[0, 1] < -0.95
    assert len(r.notes) == 1 and "only loosely" in r.notes[0] and "s long" in r.notes[0]


def test_fixed_terms_and_bad_terms():
    rec = sim.simulate(20_000, D0, W, sigma_white=1e-6, sigma_ar1=5e-7, rho=0.9, seed=5)
    r = fit_noise(rec.angle, D0, allan=False, terms="white")
    assert r.terms == "white" and r.sigma_ar1 == 0 and r.sigma_ar1_stderr == 0
    assert r.sigma_white == pytest.approx(math.sqrt(1e-12 + 0.25e-12), rel=0.05)
    with pytest.raises(ValueError, match="terms = 'both'"):
        fit_noise(rec.angle, D0, terms="both")


# -- the measured autocovariance --------------------------------------------------------


@pytest.mark.parametrize("detrend", ["constant", "linear"])
def test_expected_sample_autocovariance_is_exact(detrend):
    # E[Σ_i y_i y_(i+k)] with y the demeaned (detrended) samples, against the dense
    # trace formula tr(S_k P R P), P the residual projector
    n, lags = 300, 40
    R = _dense_ar1(1.0, 0.9, n) + 0.5 * np.eye(n)
    X = np.ones((n, 1)) if detrend == "constant" else np.column_stack([np.ones(n), np.arange(n)])
    P = np.eye(n) - X @ np.linalg.pinv(X)
    M = P @ R @ P
    ref = np.array([np.trace(M, offset=k) for k in range(lags)])
    got = _expected_sample_acov(n, lags, R[0], detrend)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)


def test_measured_autocovariance_is_the_model_plus_a_tapered_deviation():
    rec = sim.simulate(60_000, D0, W, sigma_white=1e-6, sigma_ar1=5e-7, rho=0.95, seed=6)
    r = fit_noise(rec.angle, D0, allan=False)
    acov = r.measured_autocovariance()
    L = int(math.ceil(20 * r.correlation_time / D0))
    model = r.model_autocovariance(acov.size)
    # beyond L the model's tail, down to 1e-12 of the variance
    np.testing.assert_array_equal(acov[L:], model[L:])
    assert abs(model[-1]) < 1e-12 * model[0] * 1.0001 / 0.95
    dev = (r.autocovariance[:L] - r.expected_autocovariance[:L]) * (1 - np.arange(L) / L)
    np.testing.assert_allclose(acov[:L], model[:L] + dev, rtol=1e-12, atol=1e-30)
    # a valid covariance: Cholesky of a window longer than the lags succeeds
    sla.cholesky(sla.toeplitz(np.r_[acov, np.zeros(200)]))
    est = WindowEstimator(W, D0, 800, noise=AutocovarianceNoise(acov))
    ref = WindowEstimator(W, D0, 800, noise=WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95))
    assert est.sigma_alpha_h == pytest.approx(ref.sigma_alpha_h, rel=0.1)  # 60 s of data


# -- ring-down under coloured noise -----------------------------------------------------


@pytest.mark.parametrize(
    "s2, d2, rho", [(1.0, 0.25, 0.95), (1.0, 0.25, -0.7), (0.0, 1.0, 0.99), (1.0, 0.0, 0.5)]
)
def test_white_ar1_whitener_is_an_exact_square_root_of_the_precision(s2, d2, rho):
    # WᵀW = R⁻¹ with R written out element by element, gaps in the sample indices
    idx = np.r_[0:50, 53:80, 81:120, 200:260]
    R = s2 * np.eye(idx.size) + d2 * np.power(
        rho, np.abs(np.subtract.outer(idx, idx)).astype(float)
    )
    X = np.random.default_rng(0).standard_normal((idx.size, 3))
    whiten = _white_ar1_whitener(idx, s2, d2, rho)
    WX = whiten(X)
    ref = X.T @ np.linalg.solve(R, X)
    np.testing.assert_allclose(WX.T @ WX, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_array_equal(whiten(X[:, 1]), WX[:, 1])


def _ringdown(seed, n=6000, **noise):
    return sim.simulate(
        n,
        D0,
        W,
        amplitude=np.deg2rad(2.0),
        phase=0.37 * seed,
        xi=1e-3,
        acceleration=0.3,
        k_alpha=100.0,
        lsb=1e-9,
        seed=seed,
        **noise,
    )


def _jacobian(t, p):
    """∂ ringdown_model/∂p by central differences of the public model."""
    J = np.empty((t.size, 5))
    for k in range(5):
        h = 1e-7 * max(abs(p[k]), 1e-2)
        up, down = np.array(p, dtype=float), np.array(p, dtype=float)
        up[k] += h
        down[k] -= h
        J[:, k] = (ringdown_model(t, *up) - ringdown_model(t, *down)) / (2 * h)
    return J


def _dense_gls(t, p, R, x=None):
    """Cramér–Rao covariance (JᵀR⁻¹J)⁻¹ at parameters p with a dense solve; with data x
    also the GLS gradient JᵀR⁻¹r."""
    J = _jacobian(t, p)
    RiJ = sla.cho_solve(sla.cho_factor(R), J)
    cov = np.linalg.inv(J.T @ RiJ)
    if x is None:
        return cov
    return cov, RiJ.T @ (ringdown_model(t, *p) - x)


def _params(r):
    return [r.alpha_h, r.amplitude, r.phase, r.omega, r.xi]


@pytest.mark.parametrize(
    "noise, tol",
    [
        # the noise model fitted to 3 s of residuals is good to ≈ 5 % (ρ = 0.95) … 10 %
        # (ρ = 0.99, 30 correlation times)
        (dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=0.99), 0.15),
        (dict(sigma_ar1=1e-6, rho=0.95), 0.1),
        (dict(sigma_white=1e-6, sigma_ar1=1e-6, rho=-0.6), 0.1),
    ],
)
def test_ringdown_is_the_gls_fit_with_its_cramer_rao_covariance(noise, tol):
    # Gaps in the record (every 7th sample of a stretch dropped, a 200-sample hole):
    # fit_ringdown's estimate is the GLS minimum under the noise model it fitted to
    # the residuals (gradient JᵀR⁻¹r ≈ 0, dense R) and its covariance is that fit's
    # (JᵀR⁻¹J)⁻¹; and with the TRUE noise in R, σ(ω), σ(ξ) agree with that dense
    # Cramér–Rao bound to the accuracy of the noise fit
    rec = _ringdown(31, n=3000, **noise)
    keep = np.ones(rec.t.size, bool)
    keep[600:900:7] = False
    keep[1800:2000] = False
    t, x = rec.t[keep], rec.angle[keep]
    r = fit_ringdown(x, D0, t=t, frequency_check=False)
    idx = np.rint((t - t[0]) / D0).astype(int)
    lag = np.abs(np.subtract.outer(idx, idx))
    fitted = r.residual_noise.autocovariance(int(idx[-1]) + 1)
    cov, grad = _dense_gls(t, _params(r), fitted[lag], x)
    np.testing.assert_allclose(r.covariance, cov, rtol=2e-4, atol=0)
    # at the minimum the gradient is noise-sized next to a 1σ step's: |g_k|·σ_k ≪ 1
    assert np.max(np.abs(grad) * np.sqrt(np.diag(cov))) < 1e-3
    true = (
        WhiteNoise(noise.get("sigma_white", 0.0)) + AR1Noise(noise["sigma_ar1"], noise["rho"])
    ).autocovariance(int(idx[-1]) + 1)
    cov_true = _dense_gls(t, _params(r), true[lag])
    for k in (3, 4):  # ω, ξ
        assert math.sqrt(r.covariance[k, k] / cov_true[k, k]) == pytest.approx(1, abs=tol)


def test_ringdown_white_noise_is_ordinary_least_squares():
    # white noise: σ is the textbook σ_AS·√((JᵀJ)⁻¹) up to what the fitted AR(1) term
    # (spurious, small) adds near the swing frequency
    rec = _ringdown(32, n=10_000, sigma_white=1e-6)
    r = fit_ringdown(rec.angle, D0, t=rec.t, frequency_check=False)
    J = _jacobian(rec.t, _params(r))
    s = float(np.std(r.residuals))
    ols = s * np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
    np.testing.assert_allclose(np.sqrt(np.diag(r.covariance)), ols, rtol=0.03)


def test_ringdown_uncertainties_hold_under_white_plus_ar1_noise():
    # 12 seeded records: RMS of error/σ for ω and ξ within a wide band around 1 (the
    # HAC sandwich used before gave ≈ 1.5–1.7 on this noise; the benchmark has 100
    # records per noise and grades [0.85, 1.15])
    zw, zx = [], []
    for seed in range(12):
        rec = _ringdown(800 + seed, sigma_white=1e-6, sigma_ar1=5e-7, rho=0.95)
        r = fit_ringdown(rec.angle, D0, t=rec.t, frequency_check=False)
        zw.append((r.omega - W) / r.omega_stderr)
        zx.append((r.xi - 1e-3) / r.xi_stderr)
    for z in (zw, zx):
        assert 0.6 < math.sqrt(np.mean(np.square(z))) < 1.4


def test_streaming_with_a_negative_edge_root_equals_process():
    # the streaming plan's one-pole edge filters with r < 0, pushed in mixed pieces
    from accel_rt.stream.sliding import Estimates, SlidingEstimator

    est = WindowEstimator(
        W, D0, 200, noise=WhiteNoise(1e-6) + AR1Noise(7e-7, -0.9), compensation="none"
    )
    rng = np.random.default_rng(5)
    x = 0.01 + 0.02 * np.sin(W * D0 * np.arange(1100) + 0.4) + 1e-6 * rng.standard_normal(1100)
    runs = []
    for sizes in ([x.size], [1] * 300 + [37] * 22 + [x.size]):
        se, out, pos = SlidingEstimator(est), [], 0
        for n in sizes:
            n = min(n, x.size - pos)
            if n <= 0:
                break
            out.append(se.push_one(pos, x[pos]) if n == 1 else se.push(pos, x[pos : pos + n]))
            pos += n
        runs.append(Estimates.concat(out))
    ref = est.process(x)
    for f in ("alpha_h", "alpha_c", "alpha_s"):
        np.testing.assert_array_equal(getattr(runs[0], f), getattr(runs[1], f))
        np.testing.assert_allclose(getattr(runs[0], f), getattr(ref, f), rtol=0, atol=1e-12)
