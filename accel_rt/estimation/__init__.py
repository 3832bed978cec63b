"""Pure estimation math (no I/O): METHOD.md §3–5 and the extensions of §7.

    from accel_rt.estimation import WindowEstimator, WhiteNoise, AR1Noise, AutocovarianceNoise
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
from .noise import AR1Noise, AutocovarianceNoise, NoiseModel, SumNoise, WhiteNoise
from .window import COMPENSATIONS, WindowEstimate, WindowEstimator

__all__ = [
    "WindowEstimator",
    "WindowEstimate",
    "COMPENSATIONS",
    "Design",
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
