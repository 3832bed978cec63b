"""Streaming runtime: ring buffer, sliding estimator, gap policy, pipeline, health.

RingBuffer(capacity)                 preallocated mirror buffer, contiguous tails
SlidingEstimator(est, hop)           .push(first_index, values, valid) -> Estimates
MaskedSolver(est)                    exact GLS on the samples present of a window
Pipeline(est, hop, max_gap, index_bits, require_info)
    .feed(items, t_host) -> Estimates, .outputs(est) -> [Output], .health(link)
Samples(first_index, values_rad, valid)   radian samples from non-protocol sources
"""

from .masked import MaskedSolver
from .pipeline import Pipeline, PipelineStats, Samples, hop_and_max_gap, pipeline_for
from .ring import RingBuffer
from .sliding import Estimates, SlidingEstimator

__all__ = [
    "RingBuffer",
    "SlidingEstimator",
    "Estimates",
    "MaskedSolver",
    "Pipeline",
    "PipelineStats",
    "Samples",
    "hop_and_max_gap",
    "pipeline_for",
]
