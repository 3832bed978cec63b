"""The window χ² as a model-consistency test (issue 14): clean data drawn from the
configured R average χ²/dof = 1, and each flag path fires — a level step, an emulator
kick, an R that is 20 % too small in σ. The numbers at the default instrument (K = 2000)
are in tools/bench_consistency.py; these are small, seeded versions of the same checks.
"""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.signal import lfilter

from accel_rt.config import load_config
from accel_rt.estimation import AR1Noise, WhiteNoise, WindowEstimator
from accel_rt.estimation.noise import SumNoise

OMEGA, DELTA0, XI = 2 * np.pi * 5.0, 1e-3, 1e-3
K = 200
# the default instrument's model (damped basis, refined compensation, robust columns)
# and the plain one
MODELS = {
    "default": dict(basis="damped", xi=XI, compensation="refined", robust=True),
    "plain": dict(basis="linear", compensation="none"),
}
NOISES = {
    "white": WhiteNoise(1e-6),
    "ar1": AR1Noise(1e-6, 0.99),
    "white+ar1": WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95),
}


def _noise(noise, n, rng):
    """Noise drawn exactly from R (white and stationary AR(1) parts)."""
    e = np.zeros(n)
    for part in noise.components():
        if isinstance(part, WhiteNoise):
            e += part.sigma * rng.standard_normal(n)
        else:
            w = part.sigma * math.sqrt(1 - part.rho**2) * rng.standard_normal(n)
            zi = [part.rho * part.sigma * rng.standard_normal()]
            e += lfilter([1.0], [1.0, -part.rho], w, zi=zi)[0]
    return e


def _swing(est, n, rng):
    """A level and a swing the basis models exactly (damped for the damped basis)."""
    t = np.arange(n) * DELTA0
    xi = est.xi if est.basis == "damped" else 0.0
    amp = math.radians(rng.uniform(0.5, 2.0))
    wd = OMEGA * math.sqrt(1 - xi * xi)
    return 0.01 + amp * np.exp(-xi * OMEGA * t) * np.sin(wd * t + rng.uniform(0, 2 * np.pi))


def _estimator(model, noise, **kw):
    return WindowEstimator(OMEGA, DELTA0, K, noise=noise, **MODELS[model], **kw)


def _disjoint_chi2(est, true_noise, n_streams, per_stream, seed):
    """χ² of disjoint windows (hop K: independent) of several independent streams."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_streams):
        n = per_stream * est.window
        r = est.process(_swing(est, n, rng) + _noise(true_noise, n, rng))
        out.append(r.chi2[:: est.window])
    return np.concatenate(out)


@pytest.mark.parametrize("model", sorted(MODELS))
@pytest.mark.parametrize("name", sorted(NOISES))
def test_clean_data_mean_chi2_per_dof_is_one(model, name):
    """1200 disjoint windows: the mean of χ²/dof has σ = √(2/dof/n) = 0.0029 (dof 195–197);
    tolerance 4σ (a seeded draw: a failure means a bias, not bad luck)."""
    noise = NOISES[name]
    est = _estimator(model, noise)
    c = _disjoint_chi2(est, noise, 20, 60, seed=1) / est.dof
    tol = 4.0 * math.sqrt(2.0 / est.dof / c.size)
    assert abs(c.mean() - 1.0) < tol, (c.mean(), tol)
    # and the spread is that of χ²(dof)/dof (σ = √(2/dof) = 0.10): within 10 %
    assert c.std() == pytest.approx(math.sqrt(2.0 / est.dof), rel=0.1)
    assert (c * est.dof > est.mismatch_threshold).sum() <= 2  # expected 0.12 at 1e-4


@pytest.mark.parametrize("model", sorted(MODELS))
@pytest.mark.parametrize("name", ["white", "white+ar1"])
def test_level_step_of_10_sigma_is_flagged(model, name):
    """A step of 10·σ_x (σ_x = √R₀₀, the noise σ of one sample) in the angle: every window
    holding it with at least 10 samples on each side is flagged; the windows that hold
    no step are not."""
    noise = NOISES[name]
    est = _estimator(model, noise)
    rng = np.random.default_rng(2)
    sx = math.sqrt(noise.autocovariance(1)[0])
    n, s = 3 * K, 3 * K // 2
    x = _swing(est, n, rng) + _noise(noise, n, rng)
    x[s:] += 10 * sx
    r = est.process(x)
    before = s - np.arange(r.chi2.size)  # samples of window j before the step
    inside = (before >= 10) & (before <= K - 10)
    assert r.mismatch[inside].all()
    outside = (before <= 0) | (before >= K)
    assert not r.mismatch[outside].any()


def test_emulator_kick_is_flagged():
    """A 1° kick (the demo's) from the emulator's own physics (the nonlinear damped
    pendulum, ``Physics``) on a 0.5° swing: every window that holds it is flagged, none
    of the windows before it are."""
    from accel_rt.emulator.physics import Physics
    from accel_rt.emulator.scenario import load_scenario

    cfg = load_config(None)
    base = load_scenario(None, cfg)
    t_kick = 1.2345
    sc = replace(base, seed=3, swing=replace(base.swing, amplitude_deg=0.5, kicks=((t_kick, 1.0),)))
    ph = Physics(sc)
    blk = ph.block(3000)
    est = cfg.build_estimator(window=K)
    r = est.process(blk.angle)
    assert [k[0] for k in ph.kicks] == [t_kick]
    first_after = int(np.searchsorted(blk.t, t_kick))
    j = np.arange(r.chi2.size)
    holds = (j < first_after) & (j + K - 1 >= first_after)
    assert holds.sum() == K - 1
    assert r.mismatch[holds].all()
    assert not r.mismatch[j + K - 1 < first_after].any()
    assert r.chi2[j + K - 1 < first_after].mean() / est.dof == pytest.approx(1.0, abs=0.1)


@pytest.mark.parametrize("name", sorted(NOISES))
def test_r_wrong_by_20_percent_shows(name):
    """Configured σ = σ_true/1.2: χ²/dof averages 1.44 and (dof ≈ 195, threshold at
    χ²/dof ≈ 1.41) flags at least half of the windows; σ = 1.2·σ_true: 1/1.44 = 0.694
    and no flag. The mean's σ here: 1.44·√(2/dof/n) = 0.006; tolerance 0.03."""
    true = NOISES[name]
    for f, expect in ((1 / 1.2, 1.44), (1.2, 1 / 1.44)):
        parts = tuple(replace(p, sigma=p.sigma * f) for p in true.components())
        conf = parts[0] if len(parts) == 1 else SumNoise(parts)
        est = _estimator("default", conf)
        c = _disjoint_chi2(est, true, 10, 40, seed=4)
        assert c.mean() / est.dof == pytest.approx(expect, abs=0.03)
        flagged = (c > est.mismatch_threshold).mean()
        assert flagged >= 0.5 if f < 1 else flagged == 0.0


@pytest.mark.parametrize("model", sorted(MODELS))
def test_sliding_precision_floor_is_predicted_and_warned(model):
    """Q1 − Q2 cancels the swing's energy: the sliding χ² (process) departs from the
    direct residual (estimate) by up to ≈ 1e-17·(C + K)·A²/σ² (the prediction, a bound
    over ~1e4 windows: 40 windows here reach a tenth to a third of it), and the build
    warns when that exceeds a tenth of χ²'s spread √(2/dof)."""
    import warnings

    from accel_rt.estimation.chi2 import sliding_relative_error
    from accel_rt.estimation.diagnostics import AccuracyWarning

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _estimator(model, WhiteNoise(1e-6)).chi2_relative_error < 1e-3
    sig = 1e-8
    with pytest.warns(AccuracyWarning, match="sliding sums"):
        est = _estimator(model, WhiteNoise(sig))
    rng = np.random.default_rng(5)
    n = 40 * K
    x = 0.01 + math.radians(2) * np.sin(OMEGA * np.arange(n) * DELTA0 + 0.3)
    x += sig * rng.standard_normal(n)
    js = np.arange(0, n - K + 1, K)
    direct = np.array([est.estimate(x[j : j + K]).chi2 for j in js])
    worst = np.max(np.abs(est.process(x).chi2[js] - direct) / direct)
    predicted = sliding_relative_error(
        math.radians(2), est.noise, OMEGA * DELTA0, K, est.plan.chunk
    )
    assert predicted / 100 < worst < predicted, (worst, predicted)
