"""Batch invariance of the streaming estimator: the floats of a window do not depend on how
the samples were cut into pushes (the property that makes a replay of a capture equal
the live run bit for bit), and they equal ``WindowEstimator.process`` bit for bit."""

import numpy as np
import pytest

from accel_rt.config import load_config
from accel_rt.estimation import AR1Noise, WhiteNoise, WindowEstimator
from accel_rt.stream.sliding import Estimates, SlidingEstimator

FIELDS = tuple(Estimates.__dataclass_fields__)


def _estimators():
    return {
        "default": load_config(None).build_estimator(),  # damped, robust, white + AR(1)
        "white_linear_refined": WindowEstimator(
            31.4, 1e-3, 301, WhiteNoise(1e-6), compensation="refined"
        ),
        "ar1_drift_paper": WindowEstimator(
            31.4, 1e-3, 400, AR1Noise(1e-6, 0.9), drift=True, compensation="paper"
        ),
        "white_ar1_odd_K": WindowEstimator(
            31.4,
            1e-3,
            333,
            WhiteNoise(1e-6) + AR1Noise(2e-6, 0.95),
            nuisance_hz=(50.0,),
            robust=True,
        ),
        "general_toeplitz": WindowEstimator(
            31.4,
            1e-3,
            200,
            WhiteNoise(1e-6) + AR1Noise(1e-6, 0.9) + AR1Noise(1e-6, 0.5),
            compensation="none",
        ),
    }


ESTIMATORS = _estimators()


def _signal(n, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    return 1e-3 + 0.02 * np.cos(31.4 * t + 0.3) + 1e-4 * t + rng.normal(size=n) * 1e-6


def _run(est, x, sizes, hop=1, valid=None, restart_at=None):
    se = SlidingEstimator(est, hop=hop)
    out, pos = [], 0
    for n in sizes:
        if pos >= x.size:
            break
        n = int(min(n, x.size - pos))
        if restart_at is not None and pos <= restart_at < pos + n:
            n = max(1, restart_at - pos) if restart_at > pos else n
            if restart_at == pos:
                se.restart()
        v = True if valid is None else valid[pos : pos + n]
        if n == 1 and (valid is None or valid[pos]):
            out.append(se.push_one(pos, x[pos]))
        else:
            out.append(se.push(pos, x[pos : pos + n], v))
        pos += n
    return Estimates.concat(out)


def _same(a, b):
    return [f for f in FIELDS if not np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)]


def _partitions(n, seed):
    rng = np.random.default_rng(seed)
    mixed = rng.integers(1, 700, size=n)
    mixed[rng.random(n) < 0.4] = 1
    return {
        "one_block": [n],
        "single_samples": [1] * n,
        "mixed": mixed,
        "frames_of_256": [256] * (n // 256 + 1),
    }


@pytest.mark.parametrize("name", list(ESTIMATORS))
@pytest.mark.parametrize("hop", [1, 7])
def test_batch_invariant_and_equal_to_process(name, hop):
    est = ESTIMATORS[name]
    K = est.window
    n = 2 * K + (9000 if "default" in name else 2500)
    x = _signal(n, 1)
    runs = {k: _run(est, x, s, hop) for k, s in _partitions(n, 2).items()}
    ref = runs.pop("one_block")
    assert len(ref) == len(range(0, n - K + 1, hop))
    for k, r in runs.items():
        assert _same(ref, r) == [], f"{k}: fields differ"
    p = est.process(x)
    for f in [f for f in FIELDS[1:] if f not in ("missing", "fault")]:
        a, b = getattr(ref, f), getattr(p, f)[::hop]
        assert np.array_equal(a, b, equal_nan=True), f"{f}: process() differs"


def test_masked_windows_batch_invariant():
    est = ESTIMATORS["default"]
    K = est.window
    n = 3 * K
    x = _signal(n, 3)
    valid = np.ones(n, bool)
    valid[2500:2510] = False
    valid[4100] = False
    ref = _run(est, x, [n], valid=valid)
    assert np.count_nonzero(ref.missing) > K
    for seed in (4, 5):
        sizes = np.random.default_rng(seed).integers(1, 400, size=n)
        assert _same(ref, _run(est, x, sizes, valid=valid)) == []


def test_restart_starts_the_grid_again():
    """After a restart the windows are those of a fresh estimator on the new samples."""
    est = ESTIMATORS["white_ar1_odd_K"]
    K = est.window
    x = _signal(6 * K, 6)
    cut = 2 * K + 37
    se = SlidingEstimator(est)
    se.push(0, x[:cut])
    se.restart()
    parts = [se.push(cut + a, x[cut + a : cut + a + 50]) for a in range(0, x.size - cut, 50)]
    after = Estimates.concat(parts)
    fresh = _run(est, x[cut:], [x.size - cut])
    assert (
        _same(Estimates(after.index - cut, *(getattr(after, f) for f in FIELDS[1:])), fresh) == []
    )


PATHS = {  # (COMPILED_MIN, _PARALLEL_MIN, workers)
    "numpy": (1 << 60, 1 << 60, 1),
    "numpy_two_threads": (1 << 60, 700, 2),
    "compiled": (64, 1 << 60, 1),
    "compiled_two_threads": (64, 700, 2),
}


@pytest.mark.parametrize("name", list(ESTIMATORS))
@pytest.mark.parametrize("hop", [1, 7])
def test_numpy_compiled_and_threaded_paths_agree_bit_for_bit(name, hop, monkeypatch):
    """The bulk path (numba loops, halves on two threads) and the numpy path give the
    same floats as the one-sample scalar path, for every configuration."""
    import accel_rt.estimation.evaluate as plan

    est = ESTIMATORS[name]
    K = est.window
    n = 3 * K + 5000
    x = _signal(n, 8)
    valid = np.ones(n, bool)
    valid[2 * K + 100 : 2 * K + 104] = False
    monkeypatch.setattr(plan, "COMPILED_MIN", 1 << 60)
    ref = _run(est, x, [1] * n, hop, valid)  # reference: one sample at a time (scalar)
    for path, (cmin, pmin, workers) in PATHS.items():
        monkeypatch.setattr(plan, "COMPILED_MIN", cmin)
        monkeypatch.setattr(plan, "_PARALLEL_MIN", pmin)
        monkeypatch.setattr(plan, "_POOL_WORKERS", workers)
        for sizes in ([n], [1] * (K + 10) + [n], [3000] * (n // 3000 + 1)):
            got = _run(est, x, sizes, hop, valid)
            assert _same(ref, got) == [], (path, sizes[:2])
