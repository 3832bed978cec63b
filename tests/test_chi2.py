"""χ² of a window (issue 14 item 1) against an independent dense reference: R from
``noise.covariance(K)``, the GLS fit and the residual form by np.linalg.solve."""

import numpy as np
import pytest

from accel_rt.estimation import AR1Noise, AutocovarianceNoise, WhiteNoise, WindowEstimator
from accel_rt.estimation.chi2 import Chi2Form, mismatch_threshold

OMEGA, DELTA0 = 2 * np.pi * 5.0, 1e-3

NOISES = {
    "white": WhiteNoise(1e-6),
    "ar1+": AR1Noise(1e-6, 0.95),
    "ar1-": AR1Noise(1e-6, -0.6),
    "white+ar1": WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95),
    "white+ar1-": WhiteNoise(1e-6) + AR1Noise(8e-7, -0.5),
}


def chi2_dense(est, x):
    """rᵀR⁻¹r with the dense R, the GLS fit solved from scratch."""
    K = est.window
    R = est.noise.covariance(K)
    H = est.design.matrix()
    RiH = np.linalg.solve(R, H)
    z = np.linalg.solve(H.T @ RiH, RiH.T @ x)
    r = x - H @ z
    return float(r @ np.linalg.solve(R, r))


def _stream(noise, n, seed, level=0.01, amp=0.02, xi=0.0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DELTA0
    amp = amp * np.exp(-xi * OMEGA * t)  # a damped swing: what the damped basis models
    wd = OMEGA * np.sqrt(1 - xi * xi)
    acov = noise.autocovariance(n)
    # exact stationary noise by a Cholesky factor of the Toeplitz covariance (small n)
    L = np.linalg.cholesky(noise.covariance(n))
    return level + amp * np.sin(wd * t + 0.3) + L @ rng.standard_normal(n), acov


@pytest.mark.parametrize("name", sorted(NOISES))
@pytest.mark.parametrize("K", [37, 300])
def test_q1_closed_form_matches_dense(name, K):
    noise = NOISES[name]
    form = Chi2Form(noise, K)
    assert form.kind == {"white": "white", "ar1+": "ar1", "ar1-": "ar1"}.get(name, "white_ar1")
    rng = np.random.default_rng(K)
    y = 0.02 * np.sin(0.03 * np.arange(K)) + 1e-6 * rng.standard_normal(K)
    R = noise.covariance(K)
    ref = float(y @ np.linalg.solve(R, y))
    assert form.window(y) == pytest.approx(ref, rel=1e-9)


@pytest.mark.parametrize("name", sorted(NOISES))
def test_estimate_chi2_matches_dense(name):
    noise = NOISES[name]
    est = WindowEstimator(OMEGA, DELTA0, 300, noise=noise, compensation="none")
    assert est.dof == 300 - 3
    x, _ = _stream(noise, 300, seed=3)
    e = est.estimate(x)
    ref = chi2_dense(est, x)
    assert e.chi2 == pytest.approx(ref, rel=1e-6)
    assert 0.5 * est.dof < ref < 1.5 * est.dof  # a clean window: χ² ≈ dof
    assert e.mismatch is False


def test_estimate_chi2_nuisance_columns_use_all_rows():
    """p > 3: the χ² uses the full fit (nuisance and drift columns), dof = K − p."""
    noise = WhiteNoise(1e-6) + AR1Noise(5e-7, 0.9)
    est = WindowEstimator(
        OMEGA, DELTA0, 200, noise=noise, compensation="none", nuisance_hz=(13.0,), drift=True
    )
    assert est.dof == 200 - 6
    x, _ = _stream(noise, 200, seed=4)
    x = x + 3e-4 * np.sin(2 * np.pi * 13.0 * np.arange(200) * DELTA0) + 1e-3 * np.arange(200) / 200
    assert est.estimate(x).chi2 == pytest.approx(chi2_dense(est, x), rel=1e-6)


def test_estimate_chi2_general_noise():
    acov = 1e-12 * np.array([1.0, 0.5, 0.2, 0.05])
    est = WindowEstimator(OMEGA, DELTA0, 120, noise=AutocovarianceNoise(acov), compensation="none")
    x, _ = _stream(est.noise, 120, seed=5)
    assert est.estimate(x).chi2 == pytest.approx(chi2_dense(est, x), rel=1e-8)


def test_mismatch_flags_a_step_and_threshold_is_the_quantile():
    noise = WhiteNoise(1e-6)
    est = WindowEstimator(OMEGA, DELTA0, 300, noise=noise, compensation="none")
    from scipy.stats import chi2

    assert est.mismatch_threshold == pytest.approx(chi2.isf(est.mismatch_p, 297), rel=1e-12)
    x, _ = _stream(noise, 300, seed=6)
    x[150:] += 10e-6  # a level step of 10 σ inside the window
    e = est.estimate(x)
    assert e.chi2 > est.mismatch_threshold and e.mismatch is True
    with pytest.raises(ValueError, match="mismatch_p"):
        mismatch_threshold(297, 0.0)


@pytest.mark.parametrize("name", sorted(NOISES))
@pytest.mark.parametrize(
    "model",
    [dict(), dict(drift=True, nuisance_hz=(13.0,)), dict(basis="damped", xi=0.01, robust=True)],
    ids=["linear", "drift-nuisance", "damped-robust"],
)
def test_process_chi2_matches_dense_and_estimate(name, model):
    noise = NOISES[name]
    est = WindowEstimator(OMEGA, DELTA0, 200, noise=noise, compensation="refined", **model)
    x, _ = _stream(noise, 700, seed=1, xi=model.get("xi", 0.0))
    r = est.process(x)
    js = range(0, 501, 50)
    ref = np.array([chi2_dense(est, x[j : j + 200]) for j in js])
    # Q1 − Q2 cancels the swing's energy (Q ≈ 4e10 ≈ 2e8 × χ² here): ~1e-13 of Q from
    # the sliding sums is 1e-5 of χ²; the robust columns' ramped sums lose more (≤ 1e-4)
    rtol = 3e-4 if model.get("robust") else 1e-5
    np.testing.assert_allclose(r.chi2[::50], ref, rtol=rtol)
    one = [est.estimate(x[j : j + 200]).chi2 for j in js]
    np.testing.assert_allclose(r.chi2[::50], one, rtol=rtol)
    assert r.mismatch.dtype == bool and not r.mismatch.any()
    # the state rows are those of the plan without χ²
    plain = est.process(x, chi2=False)
    assert plain.chi2 is None
    for f in ("alpha_h", "alpha_c", "alpha_s", "acceleration", "phase"):
        assert np.array_equal(getattr(r, f), getattr(plain, f)), f


@pytest.mark.parametrize("name", ["white", "ar1-", "white+ar1"])
def test_process_chi2_pieces_backends_and_threads_do_not_change_a_bit(name, monkeypatch):
    import accel_rt.estimation.evaluate as evaluate
    import accel_rt.estimation.window as window

    noise = NOISES[name]
    est = WindowEstimator(OMEGA, DELTA0, 100, noise=noise, compensation="none", drift=True)
    rng = np.random.default_rng(9)
    n = 20000
    x = 0.01 + 0.02 * np.sin(OMEGA * DELTA0 * np.arange(n)) + 1e-6 * rng.standard_normal(n)
    ref = est.process(x).chi2
    monkeypatch.setattr(window, "_PROCESS_STEP", 777)
    assert np.array_equal(est.process(x).chi2, ref)
    monkeypatch.setattr(evaluate, "COMPILED_MIN", 1 << 40)  # numpy for the linear rows
    assert np.array_equal(est.process(x).chi2, ref)
    monkeypatch.setattr(evaluate, "COMPILED_MIN", 16)
    monkeypatch.setattr(evaluate, "_PARALLEL_MIN", 512)
    assert np.array_equal(est.process(x).chi2, ref)


def test_process_general_noise_dense_on_request():
    acov = 1e-12 * np.array([1.0, 0.5, 0.2, 0.05])
    est = WindowEstimator(OMEGA, DELTA0, 60, noise=AutocovarianceNoise(acov), compensation="none")
    x, _ = _stream(est.noise, 200, seed=2)
    assert np.isnan(est.process(x).chi2).all()  # no sliding form: not by default (NaN)
    r = est.process(x, chi2=True)
    ref = [chi2_dense(est, x[j : j + 60]) for j in range(141)]
    np.testing.assert_allclose(r.chi2, ref, rtol=1e-8)


@pytest.mark.parametrize("name", ["white", "ar1-", "white+ar1"])
def test_clean_data_chi2_per_dof_is_one_and_alarms_are_rare(name):
    """On data drawn from the configured R, χ²/dof averages 1 (its law's mean) over
    disjoint windows, and mismatch (p = 1e-4) almost never fires."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(11)
    K, n_win = 200, 2000
    n = K * n_win
    noise = NOISES[name]
    e = np.zeros(n)
    for part in noise.components():
        if isinstance(part, WhiteNoise):
            e += part.sigma * rng.standard_normal(n)
        else:  # stationary AR(1): the first sample from the stationary law
            w = part.sigma * np.sqrt(1 - part.rho**2) * rng.standard_normal(n)
            w[0] = part.sigma * rng.standard_normal()
            e += lfilter([1.0], [1.0, -part.rho], w)
    t = np.arange(n) * DELTA0
    x = 0.01 + 0.02 * np.sin(OMEGA * t + 0.3) + e
    est = WindowEstimator(OMEGA, DELTA0, K, noise=noise, compensation="none")
    r = est.process(x)
    c = r.chi2[::K] / est.dof  # disjoint windows: independent
    assert abs(c.mean() - 1.0) < 0.01  # σ of the mean ≈ √(2/197)/√2000 = 0.0023
    assert r.mismatch[::K].sum() <= 3  # expected 0.2


# -- streaming: the one evaluator's χ², masked windows ------------------------------------
def _push_mixed(s, x, valid, seed):
    """Feed x in reads of mixed sizes (many single samples: the one-sample path)."""
    from accel_rt.stream.sliding import Estimates

    rng = np.random.default_rng(seed)
    parts, i = [], 0
    while i < x.size:
        n = 1 if rng.random() < 0.5 else int(rng.integers(2, 400))
        v = valid[i : i + n]
        if n == 1 and v.all():
            parts.append(s.push_one(i, float(x[i])))
        else:
            parts.append(s.push(i, x[i : i + n], v))
        i += n
    return Estimates.concat(parts)


@pytest.mark.parametrize("name", ["white", "ar1+", "white+ar1"])
def test_streaming_chi2_is_process_bit_for_bit_and_masked_windows_use_the_samples_present(name):
    from accel_rt.stream.sliding import SlidingEstimator

    noise = NOISES[name]
    K = 120
    est = WindowEstimator(
        OMEGA, DELTA0, K, noise=noise, compensation="refined", basis="damped", xi=0.01
    )
    x, _ = _stream(noise, 900, seed=5, xi=0.01)
    clean = _push_mixed(SlidingEstimator(est), x, np.ones(x.size, bool), seed=1)
    p = est.process(x)
    assert np.array_equal(clean.chi2, p.chi2) and np.array_equal(clean.mismatch, p.mismatch)
    # a gap of 6 samples: the windows holding it are fitted on the samples present,
    # with K − p − 6 degrees of freedom (dense reference on the present samples)
    valid = np.ones(x.size, bool)
    valid[500:506] = False
    xs = x.copy()
    xs[500:506] = 123.0  # whatever is stored there must not enter
    r = _push_mixed(SlidingEstimator(est), xs, valid, seed=2)
    deg = np.flatnonzero(r.missing)
    assert deg.size == K + 5
    R = noise.covariance(K)
    H = est.design.matrix()
    for k in deg[:: max(1, deg.size // 12)]:
        j = int(r.index[k]) - K + 1
        keep = valid[j : j + K]
        Rp, Hp, xp = R[np.ix_(keep, keep)], H[keep], x[j : j + K][keep]
        RiH = np.linalg.solve(Rp, Hp)
        z = np.linalg.solve(Hp.T @ RiH, RiH.T @ xp)
        res = xp - Hp @ z
        ref = float(res @ np.linalg.solve(Rp, res))
        assert r.chi2[k] == pytest.approx(ref, rel=1e-7, abs=1e-6)
        dof = est.dof - int(r.missing[k])
        assert r.mismatch[k] == (r.chi2[k] > mismatch_threshold(dof, est.mismatch_p))
    # the clean windows are those of the clean run, to the rounding of the chunk's prefix
    # sums (Q1 − Q2 carries the swing's energy A²K/σ²: here ≈ 1e7 against χ² ≈ 100;
    # the gap's stored zeros round differently in the sums of the windows after it)
    ok = r.missing == 0
    m = np.isin(clean.index, r.index[ok])
    assert np.allclose(r.chi2[ok], clean.chi2[m], rtol=1e-6, atol=0)
    assert np.array_equal(r.mismatch[ok], clean.mismatch[m])


def test_streaming_flags_a_kick_and_inflates_sigma_on_request():
    from accel_rt.stream.sliding import SlidingEstimator

    noise = WhiteNoise(1e-6)
    K = 200
    est = WindowEstimator(OMEGA, DELTA0, K, noise=noise, compensation="none")
    x, _ = _stream(noise, 1200, seed=7)
    x[700:] += 20e-6  # a level step of 20 σ at sample 700
    plain = SlidingEstimator(est).push(0, x)
    inflated = SlidingEstimator(est, inflate_sigma=True).push(0, x)
    hit = (plain.index >= 700) & (plain.index - K + 1 < 700)  # windows holding the step
    assert plain.mismatch[hit].mean() > 0.99
    assert plain.mismatch[~hit].sum() <= 1
    m = plain.mismatch
    expect = plain.sigma_acceleration[m] * np.sqrt(plain.chi2[m] / est.dof)
    assert np.allclose(inflated.sigma_acceleration[m], expect, rtol=1e-15)
    assert np.array_equal(inflated.sigma_acceleration[~m], plain.sigma_acceleration[~m])


def test_large_swings_are_not_a_mismatch_but_a_kick_on_them_is():
    """The linear fit of an exact nonlinear swing leaves a deterministic χ² excess λ (at
    2.5° and K = 400 without robust columns, λ ≈ 6·dof): the bound is the noncentral
    χ²(dof, λ̂) quantile, so clean large swings raise no alarm and a kick still does."""
    from accel_rt import sim

    omega = OMEGA
    est = WindowEstimator(
        omega,
        DELTA0,
        400,
        noise=WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95),
        xi=1e-3,
        basis="damped",
        compensation="refined",
    )
    sr = est.swing_residual
    assert sr.fit_error < 0.05  # λ̂'s misfit in units of the law's spread
    rec = sim.simulate(
        12000, DELTA0, omega, amplitude=np.deg2rad(2.5), phase=0.3, xi=1e-3,
        acceleration=9.80665, k_alpha=100.0, sigma_white=1e-6, sigma_ar1=5e-7, rho=0.95,
        seed=11,
    )  # fmt: skip
    p = est.process(rec.angle)
    lam = sr.expected(p.alpha_c, p.alpha_s)
    assert np.mean(p.chi2) / est.dof > 3.0  # far beyond the central law's bound
    # ~30 independent windows: the mean of χ²/dof has a spread of ≈ 0.013
    assert np.mean((p.chi2 - lam) / est.dof) == pytest.approx(1.0, abs=0.04)
    assert not p.mismatch.any()
    # the same swing kicked (Δθ' = ω·0.05°) at sample 2500
    x = rec.angle.copy()
    t = (np.arange(x.size) - 2500) * DELTA0
    x[2500:] += np.deg2rad(0.05) * np.sin(omega * t[2500:])
    q = est.process(x)
    hit = (np.arange(q.chi2.size) + 400 > 2510) & (np.arange(q.chi2.size) < 2490)
    assert q.mismatch[hit].mean() > 0.99
    # one window at a time (the live path's Python floats) gives the batch's thresholds
    k = np.arange(0, q.chi2.size, 97)
    batch = est.mismatch_limits(q.alpha_c[k], q.alpha_s[k])
    pairs = zip(q.alpha_c[k].tolist(), q.alpha_s[k].tolist(), strict=True)
    one = [est.mismatch_limit_one(c, s) for c, s in pairs]
    assert np.array_equal(batch, one)
