"""``accel-rt replay --realtime --dashboard``: a replay's estimates shown at the recorded pace.

The replay computes every estimate first (bulk, fast); ``play`` then hands them to the
dashboard sink in the order and at the pace of their recorded receive times (the
``time`` column), as the live runtime would have published them. A replay has no live
health frames: each health report's state follows the flags of the latest estimate shown
(FAULT, DEGRADED for masked samples, else TRACKING), and the counters appear with the
last report, from the replay's summary.
"""

from __future__ import annotations

import time

import numpy as np

from firmware_protocol import OutputFlags

__all__ = ["play", "replay_counters"]

_FAULT = int(OutputFlags.FAULT)
_MISMATCH = int(OutputFlags.MODEL_MISMATCH)


class _Batch:
    """Rows ``lo:hi`` of a replay's columns with the names of ``Estimates``."""

    def __init__(self, cols: dict, lo: int, hi: int) -> None:
        self.index = np.asarray(cols["sample_index"][lo:hi])
        self.acceleration = np.asarray(cols["acceleration"][lo:hi])
        self.sigma_acceleration = np.asarray(cols["sigma_acceleration"][lo:hi])
        self.amplitude = np.asarray(cols["amplitude"][lo:hi])
        self.missing = np.asarray(cols["missing"][lo:hi])
        flags = np.asarray(cols["flags"][lo:hi]).astype(np.int64)
        self.fault = (flags & _FAULT) != 0
        self.mismatch = (flags & _MISMATCH) != 0

    def __len__(self) -> int:
        return int(self.index.size)


def replay_counters(summary: dict) -> dict:
    """The health-report keys (``Runtime.info()``'s names) of a replay summary."""
    info = dict(summary.get("pipeline", {}))
    info.update({k: v for k, v in summary.items() if isinstance(v, int | float | str)})
    dec = summary.get("decoder", {})
    info.setdefault("crc_failures", dec.get("bad_crc", dec.get("decode_failures", 0)))
    return info


def _state(batch: _Batch | None) -> str:
    if batch is None or not len(batch):
        return "WARMING_UP"
    if batch.fault[-1]:
        return "FAULT"
    return "DEGRADED" if batch.missing[-1] > 0 else "TRACKING"


def play(
    sink,
    columns: dict,
    summary: dict | None = None,
    *,
    step: float = 0.05,
    health_period: float = 1.0,
    stop=None,
    clock=time.monotonic,
    sleep=time.sleep,
) -> int:
    """Publish the replay's estimates to ``sink`` at their recorded pace (``stop``: an
    optional ``threading.Event`` that ends it early); return how many were published."""
    t = np.asarray(columns["time"], float)
    n = t.size
    if not n:
        return 0
    due = np.maximum.accumulate(t - t[0])  # a recorded clock step back is not waited for
    start = clock()
    i, last, next_health = 0, None, 0.0
    while i < n and not (stop is not None and stop.is_set()):
        el = clock() - start
        j = int(np.searchsorted(due, el, side="right"))
        if j > i:
            last = _Batch(columns, i, j)
            sink.publish((), last, t[i:j])
            i = j
        if el >= next_health:
            next_health += health_period
            sink.health(None, {"state": _state(last)})
        if i < n:
            sleep(min(step, max(0.0, float(due[i]) - (clock() - start))) or step / 10)
    info = {"state": _state(last)}
    if summary is not None:
        info.update(replay_counters(summary))
        info["state"] = _state(last)
    sink.health(None, info)
    return i
