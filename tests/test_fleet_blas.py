"""The refined compensation's fits do not depend on the BLAS thread count (issue 17, item
3): their products are summed in einsum's fixed order (``compensation.fixed_matmul``), so
the bias map, the masked windows' compensation and a masked window's Δα_H are the same
floats with 1 and 2 OpenBLAS threads — a fleet's workers need not share the client's
thread count for that (the tasks still pin it: docs/FLEET.md). BLAS's own product of the
same matrices does change with the thread count on this machine (checked too)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

threadpoolctl = pytest.importorskip("threadpoolctl")

from accel_rt.config import load_config  # noqa: E402
from accel_rt.stream.masked import MaskedSolver  # noqa: E402


def _build(threads: int):
    with threadpoolctl.threadpool_limits(threads, user_api="blas"):
        est = load_config(None).build_estimator()  # K = 2000, refined compensation
        comp = est.bias_map
        x = 0.01 + 0.02 * np.sin(2 * np.pi * 5e-3 * np.arange(est.window) + 0.4)
        x = x + 1e-6 * np.random.default_rng(3).standard_normal(est.window)
        Z, _sig, ok, delta = MaskedSolver(est).estimate_many(
            x[None, :], [np.arange(700, 730)], delta=True
        )
        win = sliding_window_view(comp.training_swings, est.window, axis=1)
        blas = win @ np.asarray(est.weights).T
    return comp, Z, delta, ok, blas


@pytest.mark.skipif(
    not any(i["user_api"] == "blas" for i in threadpoolctl.threadpool_info()),
    reason="no BLAS thread pool to vary",
)
def test_fits_independent_of_blas_threads():
    c1, z1, d1, ok1, b1 = _build(1)
    c2, z2, d2, ok2, b2 = _build(2)
    assert ok1.all() and ok2.all()
    assert np.array_equal(c1.f, c2.f) and np.array_equal(c1.g, c2.g)
    assert c1.fit_error == c2.fit_error
    assert np.array_equal(z1, z2)
    assert np.array_equal(d1, d2)  # the masked window's own Δα_H
    if np.array_equal(b1, b2):
        pytest.skip("this BLAS sums alike on 1 and 2 threads: nothing shown against it")
    # what the fixed order avoids: BLAS's floats move with its thread count
    assert np.max(np.abs(b1 - b2)) < 1e-15
