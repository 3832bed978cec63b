"""Pure estimation math (no I/O): METHOD.md §3–5 and the extensions of §7.

    from accel_rt.estimation import WindowEstimator, WhiteNoise, AR1Noise, AutocovarianceNoise

``WindowEstimator(…).plan`` (:class:`WeightPlan`) is how its weights are applied to every
window; :class:`Evaluator` (``accel_rt.estimation.evaluate``) the one batch-invariant
evaluator over it, used by ``process`` and by the streaming estimator alike.
"""

from .calibration import (
    AllanResult,
    FrequencyCheck,
    NoiseResult,
    RingdownResult,
    allan_deviation,
    fit_noise,
    fit_ringdown,
)
from .design import Design
from .evaluate import ArrayStore, Evaluator, SampleStore
from .noise import AR1Noise, AutocovarianceNoise, NoiseModel, SumNoise, WhiteNoise
from .plan import WeightPlan
from .window import COMPENSATIONS, WindowEstimate, WindowEstimator

__all__ = [
    "WindowEstimator",
    "WindowEstimate",
    "COMPENSATIONS",
    "Design",
    "WeightPlan",
    "Evaluator",
    "SampleStore",
    "ArrayStore",
    "NoiseModel",
    "WhiteNoise",
    "AR1Noise",
    "AutocovarianceNoise",
    "SumNoise",
    "fit_ringdown",
    "fit_noise",
    "allan_deviation",
    "RingdownResult",
    "FrequencyCheck",
    "NoiseResult",
    "AllanResult",
]
