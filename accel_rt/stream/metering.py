"""Input rate and δ0 jitter, per health period: the host clock against the device counter.

``RateMeter.observe(t, end_index, delta0)`` after each block (``t``: host receive time,
``end_index``: the unwrapped index following the block's samples); ``end_period(now)``
closes a period and sets ``rate_hz`` (samples per second of host time since the previous
period ended) and ``jitter_rms``/``jitter_max`` (seconds: of (Δt − Δindex·δ0) between
consecutive blocks). ``forget_previous()`` after a window restart: the next block starts
a new pair (its index need not follow the last one).
"""

from __future__ import annotations

import math

__all__ = ["RateMeter"]


class RateMeter:
    """Achieved rate and jitter of one health period (NaN before any block)."""

    def __init__(self) -> None:
        self._t0 = None  # start of the period (host time), None before the first block
        self._samples = 0
        self._prev = None  # (t_host, unwrapped end index) of the previous block
        self._sq = 0.0
        self._n = 0
        self._max = 0.0
        self.rate_hz = math.nan
        self.jitter_rms = math.nan
        self.jitter_max = math.nan

    def observe(self, t: float, end_index: int, delta0: float) -> None:
        if self._t0 is None:
            self._t0 = t
        prev = self._prev
        if prev is not None:
            t0, i0 = prev
            self._samples += end_index - i0
            d = (t - t0) - (end_index - i0) * delta0
            self._sq += d * d
            self._n += 1
            self._max = max(self._max, abs(d))
        self._prev = (t, end_index)

    def forget_previous(self) -> None:
        self._prev = None

    def end_period(self, now: float) -> None:
        if self._t0 is not None and now > self._t0 and self._samples:
            self.rate_hz = self._samples / (now - self._t0)
        else:
            self.rate_hz = 0.0 if self._t0 is not None else math.nan
        self.jitter_rms = math.sqrt(self._sq / self._n) if self._n else math.nan
        self.jitter_max = self._max if self._n else math.nan
        self._t0 = now if self._t0 is not None else None
        self._samples = 0
        self._sq = 0.0
        self._n = 0
        self._max = 0.0
