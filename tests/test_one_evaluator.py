"""One evaluator: ``WindowEstimator.process(x)`` equals the streaming estimator fed x in
any batching (hop 1) bit for bit, on every field, for every noise model, basis and
compensation; the plan is public, the layering holds and nothing compiles at import."""

import subprocess
import sys

import numpy as np
import pytest

import accel_rt.estimation.evaluate as evaluate
import accel_rt.estimation.window as window
from accel_rt.estimation import AR1Noise, AutocovarianceNoise, WhiteNoise, WindowEstimator
from accel_rt.stream.sliding import Estimates, SlidingEstimator

OMEGA, DELTA0 = 31.4, 1e-3
NOISES = {
    "white": WhiteNoise(1e-6),
    "ar1": AR1Noise(1e-6, 0.9),
    "white+ar1": WhiteNoise(1e-6) + AR1Noise(2e-6, 0.95),
    "two-ar1": WhiteNoise(1e-6) + AR1Noise(1e-6, 0.9) + AR1Noise(1e-6, 0.5),
    "acov": AutocovarianceNoise(1e-12 * 0.8 ** np.arange(12)) + WhiteNoise(1e-6),
}
MODELS = {
    "linear": dict(),
    "damped-robust": dict(basis="damped", xi=0.01, robust=True),
    "linear-drift-nuisance": dict(drift=True, nuisance_hz=(50.0,)),
    "damped-robust-drift": dict(basis="damped", xi=0.005, robust=True, drift=True),
}
COMPENSATIONS = ("none", "paper", "refined")
# (Estimates field, WindowEstimate field)
PAIRS = [
    (f, f)
    for f in (
        "alpha_h",
        "alpha_c",
        "alpha_s",
        "amplitude",
        "delta_alpha_h",
        "alpha_0h",
        "acceleration",
        "sigma_acceleration",
    )
]


def _signal(n, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DELTA0
    return 1e-3 + 0.02 * np.cos(OMEGA * t + 0.3) + 1e-4 * t + rng.normal(size=n) * 1e-6


def _stream(est, x, sizes):
    se = SlidingEstimator(est)
    out, pos = [], 0
    for n in sizes:
        if pos >= x.size:
            break
        n = int(min(n, x.size - pos))
        out.append(se.push_one(pos, x[pos]) if n == 1 else se.push(pos, x[pos : pos + n]))
        pos += n
    return Estimates.concat(out)


def _differ(s, p):
    return [a for a, b in PAIRS if not np.array_equal(getattr(s, a), getattr(p, b))]


CASES = [
    (nz, md, COMPENSATIONS[k % 3])
    for k, (nz, md) in enumerate((nz, md) for nz in NOISES for md in MODELS)
]


@pytest.mark.parametrize(
    ("noise", "model", "mode"), CASES, ids=[f"{a}-{b}-{c}" for a, b, c in CASES]
)
def test_process_equals_streaming_bit_for_bit(noise, model, mode):
    est = WindowEstimator(OMEGA, DELTA0, 160, NOISES[noise], compensation=mode, **MODELS[model])
    K = est.window
    n = 3 * K + 900
    x = _signal(n, 5)
    p = est.process(x)
    assert p.alpha_h.size == n - K + 1
    rng = np.random.default_rng(7)
    mixed = rng.integers(1, 300, size=n)
    mixed[rng.random(n) < 0.4] = 1
    for name, sizes in (("one_block", [n]), ("mixed", mixed), ("single", [1] * n)):
        s = _stream(est, x, sizes)
        assert np.array_equal(s.index, np.arange(K - 1, n)), name
        assert _differ(s, p) == [], name
    # and it is the estimate of each window, to rounding (of the weights' ℓ1 norm)
    tol = 1e-12 * np.abs(est.weights).sum(axis=1).max() * np.abs(x).max()
    for j in (0, 1, K, n - K):
        r = est.estimate(x[j : j + K])
        assert abs(r.alpha_h - p.alpha_h[j]) <= tol
        assert p.phase[j] == pytest.approx(r.phase, abs=1e-9)


@pytest.mark.parametrize("noise", ["white+ar1", "acov", "white"])
def test_process_pieces_and_backends_do_not_change_a_bit(noise, monkeypatch):
    """Short pieces (seams everywhere), numpy or compiled, one or two threads: the same
    floats as the one-sample streaming path."""
    est = WindowEstimator(
        OMEGA,
        DELTA0,
        200,
        NOISES[noise],
        compensation="refined",
        basis="damped",
        xi=0.01,
        robust=True,
    )
    x = _signal(5000, 9)
    monkeypatch.setattr(evaluate, "COMPILED_MIN", 1 << 60)
    ref = _stream(est, x, [1] * x.size)
    for cmin, piece, pmin, workers in (
        (1 << 60, 97, 1 << 60, 1),
        (64, 1000, 1 << 60, 1),
        (64, 1 << 17, 500, 2),
        (1 << 60, 333, 100, 2),
    ):
        monkeypatch.setattr(evaluate, "COMPILED_MIN", cmin)
        monkeypatch.setattr(window, "_PROCESS_STEP", piece)
        monkeypatch.setattr(evaluate, "_PARALLEL_MIN", pmin)
        monkeypatch.setattr(evaluate, "_POOL_WORKERS", workers)
        assert _differ(ref, est.process(x)) == [], (cmin, piece, pmin, workers)


def test_the_plan_is_public_and_describes_the_decomposition():
    est = WindowEstimator(
        OMEGA,
        DELTA0,
        300,
        NOISES["white+ar1"],
        basis="damped",
        xi=0.01,
        robust=True,
        nuisance_hz=(50.0,),
        drift=True,
    )
    plan = est.plan
    assert plan.sliding and plan.K == 300 and plan.rows == 3
    assert [t.name.rstrip("0123456789(), ") for t in plan.terms] == [
        "const",
        "exp",
        "exp",
        "line",
        "texp",
    ]
    assert len(plan.edges) == 1 and plan.edge_roots == tuple(e.r for e in plan.edges)
    # d_r = H·c_r + taps + edge transients, exactly what the weights are
    K = plan.K
    i = np.arange(K)
    H = est.design.matrix()
    rebuilt = (H @ plan.coef.T).T
    rebuilt[:, plan.taps] += plan.tap_w
    for k, r in enumerate(plan.edge_roots):
        rebuilt += plan.edge_w[:, 2 * k : 2 * k + 1] * r**i
        rebuilt += plan.edge_w[:, 2 * k + 1 : 2 * k + 2] * r ** (K - 1 - i)
    assert np.max(np.abs(rebuilt - est.weights)) <= 1e-11 * np.abs(est.weights).max()
    assert np.allclose(plan.dsum, est.weights.sum(axis=1), rtol=1e-13, atol=0)
    general = WindowEstimator(OMEGA, DELTA0, 300, NOISES["two-ar1"])
    assert not general.plan.sliding


def test_ring_span_is_a_view_of_samples_counted_from_the_clear():
    from accel_rt.stream import RingBuffer

    ring = RingBuffer(10)
    ring.write(np.arange(25.0), True, 0)
    assert np.array_equal(ring.span(15, 25), np.arange(15.0, 25.0))
    assert np.array_equal(ring.span(18, 20), [18.0, 19.0])
    assert ring.span(20, 24).base is not None
    for a, b in ((14, 20), (20, 26), (21, 20)):
        with pytest.raises(ValueError, match="holds samples 15 … 24"):
            ring.span(a, b)
    ring.clear()
    ring.write(np.array([7.0, 8.0]), True, 100)
    assert np.array_equal(ring.span(0, 2), [7.0, 8.0])


def test_layering_and_nothing_compiled_at_import():
    code = (
        "import sys; import accel_rt.estimation, accel_rt.stream.sliding; "
        "bad = [m for m in sys.modules if m == 'numba' or m.endswith('_kernels')]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    code = (
        "import sys, accel_rt.estimation; "
        "bad = [m for m in sys.modules if m.startswith('accel_rt.stream')]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_warm_runs_every_kernel():
    kn = evaluate.kernels()
    kn.warm()
    assert set(kn.__all__) >= {
        "extend_chunk",
        "project",
        "project_strided",
        "direct",
        "edge_blocks",
        "edge_terms",
        "finish",
        "warm",
    }
