"""Calibration fits against accel_rt.sim ground truth (seeded; records of stated length).

Ring-down records: 10 s at δ0 = 1 ms (10 000 samples, 20–100 periods), swing 0.5°–2°,
ξ from 1e-4 to 1e-2, sensor noise σ_AS = 1e-6 rad white + σ_d = 5e-7 rad AR(1) ρ = 0.95,
1e-9 rad quantisation. Static records: 200 s at δ0 = 1 ms (200 000 samples).
Targets (issue 7): ω within 1e-5 relative, ξ within 2 %, σ_AS and σ_d within 3 %,
ρ within 0.01 — and every error within 5 standard uncertainties of the fit's own.
"""

import numpy as np
import pytest

from accel_rt import sim
from accel_rt.config import from_dict
from accel_rt.estimation import (
    AR1Noise,
    AutocovarianceNoise,
    WhiteNoise,
    WindowEstimator,
    allan_deviation,
    fit_noise,
    fit_ringdown,
)
from accel_rt.estimation.calibration import (
    allan_variance_theory,
    check_saturation,
    ringdown_model,
)

D0 = 1e-3
NOISE = dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=0.95)


def ringdown_record(f, amplitude_deg, xi, seed, n=10_000, noise=True):
    return sim.simulate(
        n,
        D0,
        2 * np.pi * f,
        amplitude=np.deg2rad(amplitude_deg),
        phase=0.7 * seed,
        xi=xi,
        acceleration=0.3,
        k_alpha=100.0,
        lsb=1e-9,
        seed=seed,
        **(NOISE if noise else {}),
    )


# -- the closed-form model -------------------------------------------------------------


@pytest.mark.parametrize("amplitude", [0.01, np.deg2rad(2.0), 0.3])
def test_model_is_the_exact_elliptic_solution_without_damping(amplitude):
    t = np.arange(1, 5001) * D0
    exact = sim.swing(t, amplitude, 0.9, 2 * np.pi * 5, 0.0)
    model = ringdown_model(t, 0.0, amplitude, 0.9, 2 * np.pi * 5, 0.0)
    assert np.max(np.abs(model - exact)) < 1e-12


def test_model_matches_dop853_integration_of_eq1_with_damping():
    # Noise-free DOP853 truth (ξ = 1e-2, 2°, 10 s): the model reproduces it far below
    # sensor noise, and a fit returns ω and ξ essentially exactly.
    rec = ringdown_record(5.0, 2.0, 1e-2, seed=1, noise=False)
    r = fit_ringdown(rec.angle, D0, t=rec.t, frequency_check=False)
    assert r.residual_rms < 1e-9
    assert abs(r.omega / (2 * np.pi * 5) - 1) < 1e-10
    assert abs(r.xi / 1e-2 - 1) < 1e-7
    # the GLS fit weights the 1e-10 rad integration error as the correlated noise it looks
    # like (its fitted AR(1) ρ ≈ 0.96): α_H within its own σ (≈ 4e-11), 1e-11 unweighted
    assert abs(r.alpha_h - 0.003) < 5e-11 and abs(r.alpha_h - 0.003) < 2 * r.alpha_h_stderr


# -- ring-down recovery ----------------------------------------------------------------

CASES = [  # f Hz, A °, ξ, seed
    (5.0, 2.0, 1e-3, 1),
    (5.0, 1.0, 1e-2, 2),
    (5.0, 2.0, 1e-4, 3),
    (2.0, 2.0, 5e-3, 4),
    (10.0, 0.5, 1e-3, 5),
]


@pytest.mark.parametrize("f,amp,xi,seed", CASES)
def test_ringdown_recovers_omega_and_xi(f, amp, xi, seed):
    rec = ringdown_record(f, amp, xi, seed)
    r = fit_ringdown(rec.angle, D0, t=rec.t)
    omega = 2 * np.pi * f
    assert abs(r.omega / omega - 1) < 1e-5
    assert abs(r.xi / xi - 1) < 0.02
    # the reported uncertainties are honest
    assert abs(r.omega - omega) < 5 * r.omega_stderr
    assert abs(r.xi - xi) < 5 * r.xi_stderr
    assert abs(r.alpha_h - 0.003) < 5 * r.alpha_h_stderr
    assert r.residual_rms == pytest.approx(np.sqrt(1e-12 + 0.25e-12), rel=0.05)
    c = r.frequency_check
    assert c is not None and c.nominal == 1 / 16
    assert abs(c.exact - 1 / 16) < 1e-4
    # the amplitude law ω(1 − A²/16) is seen in the data (where the decay spans enough A²)
    if c.coefficient_stderr < 0.01:
        assert abs(c.deviation_sigma) < 4
    assert abs(c.omega / omega - 1) < 1e-4


def test_ringdown_tolerates_gaps():
    rec = ringdown_record(5.0, 2.0, 1e-3, seed=7)
    keep = np.random.default_rng(0).random(rec.t.size) > 0.1
    keep[4000:4300] = False  # and one long hole
    r = fit_ringdown(rec.angle[keep], t=rec.t[keep])
    assert abs(r.omega / (2 * np.pi * 5) - 1) < 1e-6
    assert abs(r.xi / 1e-3 - 1) < 0.02


def test_ringdown_errors_are_clear():
    rec = ringdown_record(5.0, 2.0, 1e-3, seed=8, n=1500)
    with pytest.raises(ValueError, match="too short.*periods"):
        fit_ringdown(rec.angle[:900], D0)  # 4.5 periods
    with pytest.raises(ValueError, match="too short"):
        fit_ringdown(rec.angle[:20], D0)
    noise = sim.simulate(4000, D0, 31.4, seed=3, **NOISE).angle
    with pytest.raises(ValueError, match="no swing"):
        fit_ringdown(noise, D0)
    clipped = np.clip(rec.angle, -0.03, 0.03)
    with pytest.raises(ValueError, match="saturates"):
        fit_ringdown(clipped, D0)
    with pytest.raises(ValueError, match="delta0"):
        fit_ringdown(rec.angle)
    with pytest.raises(ValueError, match="not finite"):
        fit_ringdown(np.r_[rec.angle, np.nan], D0)


def test_saturation_check_ignores_noise():
    check_saturation(
        np.round(sim.simulate(20000, D0, 31.4, seed=4, **NOISE).angle / 1e-6) * 1e-6
    )  # coarse quantisation alone is not saturation


# -- noise fit -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "seed,sw,sd,rho", [(0, 1e-6, 5e-7, 0.95), (1, 1e-6, 5e-7, 0.95), (2, 2e-6, 1e-6, 0.8)]
)
def test_noise_recovers_white_plus_ar1(seed, sw, sd, rho):
    rec = sim.simulate(
        200_000,
        D0,
        31.4,
        acceleration=0.3,
        k_alpha=100.0,
        sigma_white=sw,
        sigma_ar1=sd,
        rho=rho,
        lsb=1e-9,
        seed=seed,
    )
    r = fit_noise(rec.angle, D0)
    assert abs(r.sigma_white / sw - 1) < 0.03
    assert abs(r.sigma_ar1 / sd - 1) < 0.03
    assert abs(r.rho - rho) < 0.01
    assert abs(r.sigma_white - sw) < 5 * r.sigma_white_stderr
    assert abs(r.sigma_ar1 - sd) < 5 * r.sigma_ar1_stderr
    assert abs(r.rho - rho) < 5 * r.rho_stderr
    assert r.mean == pytest.approx(0.003, abs=1e-6)
    assert r.max_line_ratio < np.log(r.n_samples) + 10
    model = r.noise_model()
    assert isinstance(model.components()[1], AR1Noise)


def test_noise_with_gaps_and_measured_autocovariance():
    rec = sim.simulate(60_000, D0, 31.4, seed=5, **NOISE)
    index = np.arange(rec.angle.size)
    keep = np.ones(index.size, dtype=bool)
    keep[20_000:20_050] = keep[41_000:41_003] = False
    r = fit_noise(rec.angle[keep], D0, index=index[keep])
    assert r.n_segments == 3
    assert abs(r.rho - 0.95) < 0.01
    m = r.noise_model("measured")
    assert isinstance(m, AutocovarianceNoise)
    acov = r.measured_autocovariance()
    # the deviation from the fitted model over 20 correlation times, then the model's tail
    # down to 1e-12 of the variance (tests/test_uncertainty.py checks the construction)
    assert acov.size >= 20 * r.correlation_time / D0 - 1
    assert abs(acov[-1]) < 1.1e-12 * acov[0] < abs(acov[-4])
    assert acov[0] == pytest.approx(1.25e-12, rel=0.05)
    # it is a valid covariance for the estimator, and close to the fitted one
    est = WindowEstimator(31.4, D0, 500, noise=m)
    ref = WindowEstimator(31.4, D0, 500, noise=WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95))
    assert est.sigma_alpha_h == pytest.approx(ref.sigma_alpha_h, rel=0.1)


def test_noise_errors_are_clear():
    rec = sim.simulate(30_000, D0, 31.4, amplitude=1e-4, seed=6, **NOISE)
    with pytest.raises(ValueError, match="not a static record.*5 Hz"):
        fit_noise(rec.angle, D0)
    r = fit_noise(rec.angle, D0, allow_lines=True)  # the line left out of the fit
    assert abs(r.rho - 0.95) < 0.02 and abs(r.sigma_ar1 / 5e-7 - 1) < 0.1
    with pytest.raises(ValueError, match="too short"):
        fit_noise(rec.angle[:1000], D0)
    x = sim.simulate(30_000, D0, 31.4, seed=6, **NOISE).angle
    x[5000:5100] = x.max()
    with pytest.raises(ValueError, match="saturates"):
        fit_noise(x, D0)


# -- Allan deviation -------------------------------------------------------------------


def _oadev_reference(y, d0, m):
    """Textbook overlapping Allan variance from m-sample averages (slow loop)."""
    n = y.size
    avg = np.array([y[i : i + m].mean() for i in range(n - m + 1)])
    d = avg[m:] - avg[:-m]
    return np.sqrt(0.5 * np.mean(d * d))


def test_oadev_equals_the_textbook_definition():
    y = np.random.default_rng(1).standard_normal(3000)
    r = allan_deviation(y, 0.01, m=[1, 2, 5, 17, 100, 700])
    ref = [_oadev_reference(y, 0.01, m) for m in (1, 2, 5, 17, 100, 700)]
    np.testing.assert_allclose(r.adev, ref, rtol=1e-10)
    np.testing.assert_allclose(r.tau, 0.01 * np.array([1, 2, 5, 17, 100, 700]))


def test_allan_white_noise_analytic_case():
    # white rate noise σ per sample: σ_y²(τ) = σ²/m, i.e. N = σ·√δ0 (rad·√s)
    sigma = 2e-6
    y = sigma * np.random.default_rng(2).standard_normal(100_000)
    r = allan_deviation(y, D0)
    np.testing.assert_allclose(
        allan_variance_theory(WhiteNoise(sigma), r.tau / D0), sigma**2 / (r.tau / D0), rtol=1e-12
    )
    z = (r.adev - sigma / np.sqrt(r.tau / D0)) / r.adev_err
    assert np.max(np.abs(z)) < 4
    assert r.white_noise == pytest.approx(sigma * np.sqrt(D0), rel=0.02)
    assert r.random_walk < 0.1 * sigma * np.sqrt(D0)
    assert r.bias_instability_bounded  # still falling at the longest τ: B is a bound


def test_allan_ar1_and_random_walk():
    rec = sim.simulate(100_000, D0, 31.4, seed=3, **NOISE)
    r = allan_deviation(rec.noise, D0)
    theory = np.sqrt(
        allan_variance_theory(WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95), np.rint(r.tau / D0))
    )
    assert np.max(np.abs((r.adev - theory) / r.adev_err)) < 4
    # rate random walk: σ²(τ) = K²τ/3 with K = q/√δ0 for per-sample increments q
    q = 1e-8
    walk = np.cumsum(q * np.random.default_rng(4).standard_normal(100_000))
    rw = allan_deviation(walk, D0)
    assert rw.random_walk == pytest.approx(q / np.sqrt(D0), rel=0.15)


# -- closed loop: calibrated (not true) parameters meet the estimation targets ----------


@pytest.mark.parametrize("xi,target,seed", [(1e-3, 1e-9, 21), (1e-2, 1e-8, 22)])
def test_closed_loop_bias_with_calibrated_config(xi, target, seed):
    """ω, ξ from one ring-down record, R from one static record → instrument config →
    Config.build_estimator (robust=True, basis damped, compensation refined, K = 1234) →
    worst |bias of α̂_0H| on fresh swings (other amplitudes and 12 phases, exact
    pendulum). The bias is measured noise-free: the estimator is linear, so noise adds a
    zero-mean error and the noise-free estimate is exactly its mean."""
    f = 5.0
    rd = ringdown_record(f, 2.0, xi, seed)
    r = fit_ringdown(rd.angle, D0, t=rd.t)
    st = sim.simulate(
        50_000,
        D0,
        2 * np.pi * f,
        acceleration=0.3,
        k_alpha=100.0,
        lsb=1e-9,
        seed=seed + 100,
        **NOISE,
    )
    n = fit_noise(st.angle, D0)
    cfg = from_dict(
        {
            "instrument": {"frequency_hz": r.frequency_hz, "xi": r.xi, "delta0": D0},
            "noise": {"sigma_white": n.sigma_white, "sigma_ar1": n.sigma_ar1, "rho": n.rho},
            "estimator": {"window": 1234},
        }
    )
    assert cfg.estimator.robust and cfg.estimator.basis == "damped"
    assert cfg.estimator.compensation == "refined"
    est = cfg.build_estimator()
    t = np.arange(1, est.window + 1) * D0
    worst = 0.0
    for amp in (np.deg2rad(2.0), np.deg2rad(0.7)):
        for phi in np.arange(12) * 2 * np.pi / 12 + 0.1:
            x = 0.01 + sim.swing(t, amp, phi, 2 * np.pi * f, xi)
            worst = max(worst, abs(est.estimate(x).alpha_0h - 0.01))
    assert worst < target
