"""Compatibility names for the streaming evaluation, now in
:mod:`accel_rt.estimation.evaluate` (one evaluator for ``WindowEstimator.process``, the
live loop and the replay; its module docstring states the order of operations).

    StreamPlan(est, ring)   ≡ Evaluator(est.plan, ring)
    finish(est, z)          ≡ est.finish_states(z)
"""

from __future__ import annotations

import numpy as np

from ..estimation import WindowEstimator
from ..estimation.evaluate import Evaluator

__all__ = ["StreamPlan", "finish"]


class StreamPlan(Evaluator):
    """``Evaluator`` over an estimator's weight plan and a sample store (a ring)."""

    def __init__(self, est: WindowEstimator, ring) -> None:
        super().__init__(est.plan, ring)


def finish(est: WindowEstimator, z: np.ndarray):
    """``est.finish_states(z)`` (no phase)."""
    return est.finish_states(z)
