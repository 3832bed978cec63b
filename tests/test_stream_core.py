"""Ring buffer, sliding estimator ≡ batch process, masked GLS ≡ dense reference."""

import numpy as np
import pytest
import scipy.linalg as sla

from accel_rt import sim
from accel_rt.config import DEFAULT
from accel_rt.estimation import AR1Noise, AutocovarianceNoise, WhiteNoise, WindowEstimator
from accel_rt.stream import Estimates, MaskedSolver, RingBuffer, SlidingEstimator

OMEGA = 2 * np.pi * 5.0


def _stream(n, seed=1, delta0=1e-3):
    rec = sim.simulate(
        n,
        delta0,
        OMEGA,
        amplitude=np.deg2rad(2),
        phase=0.3,
        xi=1e-3,
        acceleration=9.80665,
        k_alpha=100.0,
        sigma_white=1e-6,
        sigma_ar1=5e-7,
        rho=0.95,
        lsb=1e-9,
        seed=seed,
    )
    return rec.angle


def _est(K=200, noise=None, compensation="refined", **kw):
    noise = noise if noise is not None else WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95)
    return WindowEstimator(
        OMEGA,
        1e-3,
        K,
        noise=noise,
        xi=1e-3,
        basis="damped",
        compensation=compensation,
        k_alpha=100.0,
        **kw,
    )


def test_ring_buffer_blocks_wrap_and_views():
    rng = np.random.default_rng(3)
    ring = RingBuffer(37)
    ptr = ring._x.ctypes.data
    data = rng.normal(size=2000)
    ok = rng.random(2000) > 0.1
    pos = 0
    while pos < data.size:
        m = min(int(rng.integers(1, 90)), data.size - pos)
        ring.write(data[pos : pos + m], ok[pos : pos + m], 1000 + pos)
        pos += m
        n = min(pos, 37)
        for L in (1, n // 2, n):
            x, v, idx = ring.tail(L)
            want_ok = ok[pos - L : pos]
            assert np.array_equal(v, want_ok)
            assert np.array_equal(x, np.where(want_ok, data[pos - L : pos], 0.0))
            assert np.array_equal(idx, np.arange(1000 + pos - L, 1000 + pos))
            assert x.base is ring._x  # a view, not a copy
    assert ring.count == data.size
    assert ring._x.ctypes.data == ptr  # never reallocated
    with pytest.raises(ValueError):
        ring.tail(38)


@pytest.mark.parametrize(
    "noise",
    [WhiteNoise(1e-6), WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95)],
    ids=["white-sliding-plan", "white+ar1-fft-plan"],
)
@pytest.mark.parametrize("hop", [1, 7])
def test_sliding_equals_batch_process(noise, hop):
    est = _est(200, noise)
    x = _stream(6000)
    full = est.process(x)
    sl = SlidingEstimator(est, hop=hop, capacity=450)
    rng = np.random.default_rng(hop)
    parts, pos = [], 0
    while pos < x.size:
        m = int(rng.choice([1, 2, 10, 33, 256, 1500]))
        parts.append(sl.push(pos, x[pos : pos + m]))
        pos += m
    r = Estimates.concat(parts)
    assert np.array_equal(r.index, np.arange(199, x.size, hop))
    for f in ("alpha_h", "alpha_c", "alpha_s", "amplitude", "delta_alpha_h", "acceleration"):
        np.testing.assert_allclose(getattr(r, f), getattr(full, f)[::hop], rtol=0, atol=1e-12)
    assert not r.missing.any()


def test_sliding_equals_batch_default_instrument_k2000():
    est = DEFAULT.build_estimator()
    x = _stream(7000)
    full = est.process(x)
    sl = SlidingEstimator(est)
    r = Estimates.concat([sl.push(p, x[p : p + 10]) for p in range(0, x.size, 10)])
    assert len(r) == full.acceleration.size
    np.testing.assert_allclose(r.acceleration, full.acceleration, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.sigma_acceleration, full.sigma_acceleration, rtol=1e-15)


def test_finish_hook_matches_process():
    est = _est(200)
    x = _stream(400)
    r = est.process(x)
    f = est.finish(r.alpha_h, r.alpha_c, r.alpha_s)
    for k in (
        "amplitude",
        "phase",
        "delta_alpha_h",
        "alpha_0h",
        "acceleration",
        "sigma_acceleration",
    ):
        np.testing.assert_allclose(getattr(f, k), getattr(r, k), rtol=0, atol=1e-15)


def _dense_masked(est, x, missing):
    K = est.window
    H = est.design.matrix()
    R = est.noise.covariance(K)
    P = np.setdiff1d(np.arange(K), missing)
    Rp, Hp = R[np.ix_(P, P)], H[P]
    RiH = sla.solve(Rp, Hp, assume_a="pos")
    B = Hp.T @ RiH
    beta = sla.solve(B, RiH.T @ x[P], assume_a="pos")
    W = sla.solve(B, RiH.T, assume_a="pos")  # (p, |P|)
    full_w = np.zeros((3, K))
    full_w[:, P] = W[:3]
    return beta[:3], np.sqrt(np.linalg.inv(B)[0, 0]), full_w


@pytest.mark.parametrize(
    "noise",
    [
        WhiteNoise(1e-6),
        AR1Noise(5e-7, 0.95),
        WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95),
        AutocovarianceNoise(1e-12 * 0.9 ** np.arange(30)) + WhiteNoise(1e-6),
    ],
    ids=["white", "ar1", "white+ar1", "autocovariance"],
)
def test_masked_gls_equals_dense_reference(noise):
    est = _est(120, noise, nuisance_hz=(50.0,), drift=True)
    ms = MaskedSolver(est)
    x = _stream(120)
    for missing in ([0], [5, 6, 7], [60, 61, 62, 63, 90], [119], [0, 119], list(range(40, 60))):
        M = np.array(missing)
        xm = x.copy()
        xm[M] = 123.0  # stored values at missing positions must not matter
        z, sig = ms.estimate(xm, M)
        z_ref, sig_ref, w_ref = _dense_masked(est, x, M)
        np.testing.assert_allclose(z, z_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(sig, sig_ref, rtol=1e-9)
        assert sig > est.sigma_alpha_h
    w = ms.weights(np.array([5, 6, 7]))
    _, _, w_ref = _dense_masked(est, x, np.array([5, 6, 7]))
    np.testing.assert_allclose(w, w_ref, rtol=0, atol=1e-9 * np.abs(w_ref).max())
    assert np.all(np.abs(w[:, [5, 6, 7]]) < 1e-12 * np.abs(w).max())


def test_sliding_with_missing_samples_uses_masked_gls():
    est = _est(150)
    x = _stream(600)
    ok = np.ones(x.size, dtype=bool)
    ok[300:304] = False
    sl = SlidingEstimator(est, hop=1)
    r = Estimates.concat([sl.push(p, x[p : p + 7], ok[p : p + 7]) for p in range(0, x.size, 7)])
    full = est.process(x)
    clean = r.missing == 0
    # windows not touching the gap equal the batch result; the others the dense reference
    np.testing.assert_allclose(r.acceleration[clean], full.acceleration[clean], atol=1e-12, rtol=0)
    deg = np.flatnonzero(~clean)
    assert deg.size == 150 + 4 - 1
    for k in deg[::17]:
        j = int(r.index[k]) - 149
        M = np.flatnonzero(~ok[j : j + 150])
        z_ref, sig_ref, _ = _dense_masked(est, x[j : j + 150], M)
        assert abs(r.alpha_h[k] - z_ref[0]) < 1e-12
        assert abs(r.sigma_acceleration[k] - 100.0 * sig_ref) < 1e-9 * 100.0 * sig_ref


def test_masked_column_cache_path_for_long_windows(monkeypatch):
    import accel_rt.stream.masked as masked

    est = _est(120, WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95))
    x = _stream(120)
    full_inv = MaskedSolver(est)
    monkeypatch.setattr(masked, "FULL_INVERSE_MAX_K", 0)
    cols = MaskedSolver(est, cache_columns=4)
    assert cols.rinv is None
    M = np.array([3, 50, 51, 52, 118])
    for solver in (full_inv, cols):
        z, sig = solver.estimate(np.where(np.isin(np.arange(120), M), 0.0, x), M)
        Z, S, ok = solver.estimate_many(np.stack([x, x]), [M, M[:2]])
        z_ref, sig_ref, _ = _dense_masked(est, x, M)
        np.testing.assert_allclose(z, z_ref, atol=1e-12, rtol=0)
        np.testing.assert_allclose(Z[0], z_ref, atol=1e-12, rtol=0)
        np.testing.assert_allclose(S[0], sig_ref, rtol=1e-9)
        np.testing.assert_allclose(Z[1], _dense_masked(est, x, M[:2])[0], atol=1e-12, rtol=0)
        assert ok.all()
    assert len(cols._cols) <= 5
