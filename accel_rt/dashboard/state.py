"""What the dashboard shows, built on its own thread from what the sink queued (pure: no I/O).

``LiveState.ingest(items)`` takes the items ``DashboardSink`` queued — ``("est", t_host,
estimates)`` per published batch and ``("health", t_unix, info)`` per health tick — and
keeps

* the plotted series, decimated: one point per ``bin_s`` s (the last estimate of the bin;
  a bin is flagged when any estimate in it is), ``history_s`` s of them; only complete
  bins are emitted, so a point once sent never changes;
* the latest estimate, exactly (the page's ``acceleration`` / ``sigma`` values);
* the flagged spans (estimates with masked samples: ``degraded``; completed under a
  sensor fault: ``fault``) over the history, and how many there were in all;
* the latest health report's state and counters (``counters``: read with defaults, so a
  counter the pipeline does not have yet — ``mismatch`` — is simply absent);
* the full-rate acceleration of the last ``allan_points`` estimates, for
  ``allan()``: the Allan deviation over independent (disjoint-window) estimates
  (``accel_rt.plots.independent_adev``).

All the decimation and the JSON-ready dicts are made here, off the runtime's thread.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["LiveState", "COUNTERS", "MISMATCH_KEYS"]

#: (shown name, info key) of the counters on the page and in /api/latest
COUNTERS = (
    ("gaps", "gaps"),
    ("crc_errors", "crc_failures"),
    ("resets", "resets"),
    ("lost", "samples_lost"),
    ("restarts", "restarts"),
    ("duplicates", "duplicates"),
    ("behind", "samples_behind"),
    ("reconnects", "reconnects"),
)
#: the model-mismatch (χ²) counter, under whichever name the pipeline stats give it; the
#: first one present is shown as ``mismatch``, none present: no ``mismatch`` counter
MISMATCH_KEYS = ("windows_mismatch", "mismatch", "mismatches", "chi2_mismatch")

_EMPTY = np.empty(0)


def _finite(x: float):
    return x if math.isfinite(x) else None


def _list(a: np.ndarray, digits: int | None = None) -> list:
    """Floats for JSON: non-finite as None (JSON has no NaN), optionally rounded."""
    a = np.asarray(a, float)
    if digits is not None:
        a = np.round(a, digits)
    out = a.tolist()
    if not np.all(np.isfinite(a)):
        out = [v if math.isfinite(v) else None for v in out]
    return out


class LiveState:
    """The dashboard's model (see the module docstring). ``delta0`` (s) and ``window`` (K,
    samples) make the Allan deviation's τ and its independent decimation."""

    def __init__(
        self,
        *,
        delta0: float,
        window: int | None,
        bin_s: float = 0.05,
        history_s: float = 300.0,
        allan_points: int = 1 << 18,
        max_spans: int = 200,
    ) -> None:
        self.delta0 = float(delta0)
        self.window = window
        self.bin_s = float(bin_s)
        self.history_s = float(history_s)
        self.allan_points = int(allan_points)
        self.max_spans = int(max_spans)
        # the plotted points: time (Unix s), acceleration and σ (m/s²), amplitude (°), flag
        # (0 clean, 1 degraded, 2 fault)
        self.t = _EMPTY
        self.a = _EMPTY
        self.s = _EMPTY
        self.amp = _EMPTY
        self.flag = np.empty(0, np.int8)
        self._pend = None  # the bin in progress: (bin, t, a, s, amp, flag)
        self.latest: dict | None = None
        self.health: dict = {"state": "INIT", "counters": {}, "t": None}
        self.spans: list = []  # [t0, t1, kind] of flagged runs, oldest first
        self.spans_total = 0
        self._open_span = False  # the newest span still runs at the newest estimate
        self.estimates = 0
        self._ai = np.empty(0, np.int64)  # full-rate sample index and acceleration
        self._aa = _EMPTY

    # -- input ---------------------------------------------------------------------------
    def ingest(self, items) -> dict:
        """Take queued items; return the new complete points ``{"t", "a", "s", "amp",
        "flag"}`` (lists, possibly empty). The batches of one drain are joined first and
        handled as one block (at hop 1 a drain holds hundreds of one-estimate batches)."""
        ests = []
        for kind, t, payload in items:
            if kind == "est":
                if len(payload.index):
                    ests.append((t, payload))
            elif kind == "health":
                self._health(t, payload)
        if not ests:
            return self._points(_EMPTY, _EMPTY, _EMPTY, _EMPTY, np.empty(0, np.int8))
        cols = self._estimates(ests)
        if cols is None:
            return self._points(_EMPTY, _EMPTY, _EMPTY, _EMPTY, np.empty(0, np.int8))
        self._append(*cols)
        return self._points(*cols)

    def _estimates(self, ests):
        def cat(name, dtype=float):
            return np.concatenate([np.asarray(getattr(e, name), dtype) for _, e in ests])

        t = np.concatenate(
            [np.broadcast_to(np.asarray(tt, float), (len(e.index),)) for tt, e in ests]
        )
        idx = cat("index", np.int64)
        a = cat("acceleration")
        s = cat("sigma_acceleration")
        amp = np.degrees(cat("amplitude"))
        missing = cat("missing", np.int64)
        fault = cat("fault", bool)
        flag = np.where(fault, 2, np.where(missing > 0, 1, 0)).astype(np.int8)
        self.estimates += idx.size
        self.latest = {
            "t": _finite(float(t[-1])),
            "sample_index": int(idx[-1]),
            "acceleration": _finite(float(a[-1])),
            "sigma": _finite(float(s[-1])),
            "amplitude_deg": _finite(float(amp[-1])),
            "missing": int(missing[-1]),
            "fault": bool(fault[-1]),
        }
        self._allan_append(idx, a)
        self._spans(t, flag)
        return self._decimate(t, a, s, amp, flag)

    def _decimate(self, t, a, s, amp, flag):
        """The complete bins among the pending one and these estimates: the last estimate
        of each bin, flagged with the bin's worst flag."""
        b = np.floor(t / self.bin_s).astype(np.int64)
        if self._pend is not None:
            pb, pt, pa, ps, pamp, pf = self._pend
            b = np.concatenate(([pb], b))
            t, a, s = (
                np.concatenate(([pt], t)),
                np.concatenate(([pa], a)),
                np.concatenate(([ps], s)),
            )
            amp, flag = np.concatenate(([pamp], amp)), np.concatenate(([pf], flag))
        # the last estimate of each bin (bins are in time order; a clock step back starts a
        # new bin: every change of bin ends one)
        ends = np.flatnonzero(np.diff(b) != 0)
        last = np.concatenate((ends, [b.size - 1]))
        starts = np.concatenate(([0], ends + 1))
        worst = np.maximum.reduceat(flag, starts)
        k = last[-1]
        self._pend = (b[k], t[k], a[k], s[k], amp[k], worst[-1])
        done = last[:-1]
        if not done.size:
            return None
        return t[done], a[done], s[done], amp[done], worst[:-1].astype(np.int8)

    def _append(self, t, a, s, amp, flag) -> None:
        self.t = np.concatenate((self.t, t))
        self.a = np.concatenate((self.a, a))
        self.s = np.concatenate((self.s, s))
        self.amp = np.concatenate((self.amp, amp))
        self.flag = np.concatenate((self.flag, flag))
        if self.t.size and self.t[-1] - self.t[0] > self.history_s * 1.1:
            k = int(np.searchsorted(self.t, self.t[-1] - self.history_s))
            self.t, self.a, self.s = self.t[k:], self.a[k:], self.s[k:]
            self.amp, self.flag = self.amp[k:], self.flag[k:]

    def _spans(self, t, flag) -> None:
        """Flagged runs of estimates as [t0, t1, kind]; a run continuing from the previous
        batch extends the open span."""
        bad = flag > 0
        if not bad.any():
            self._open_span = False
            return
        edges = np.flatnonzero(np.diff(np.concatenate(([0], flag, [0])).astype(np.int16)))
        # runs of equal nonzero flag: from each edge to the next
        for lo, hi in zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True):
            f = int(flag[lo])
            if f == 0:
                continue
            kind = "fault" if f == 2 else "degraded"
            t0, t1 = float(t[lo]), float(t[hi - 1])
            if lo == 0 and self._open_span and self.spans and self.spans[-1][2] == kind:
                self.spans[-1][1] = t1
            else:
                self.spans.append([t0, t1, kind])
                self.spans_total += 1
        self._open_span = bool(flag[-1] > 0)
        horizon = float(t[-1]) - self.history_s
        while self.spans and (self.spans[0][1] < horizon or len(self.spans) > self.max_spans):
            self.spans.pop(0)

    def _allan_append(self, idx, a) -> None:
        self._ai = np.concatenate((self._ai, idx))[-self.allan_points :]
        self._aa = np.concatenate((self._aa, a))[-self.allan_points :]

    def _health(self, t, info: dict) -> None:
        counters = {name: info[key] for name, key in COUNTERS if key in info}
        for key in MISMATCH_KEYS:
            if key in info:
                counters["mismatch"] = info[key]
                break
        rate = info.get("rate_hz")
        self.health = {
            "t": t,
            "state": str(info.get("state", "INIT")),
            "counters": counters,
            "rate_hz": _finite(float(rate)) if isinstance(rate, int | float) else None,
            "stall": info.get("stall"),
            "output_error": info.get("output_error"),
        }

    # -- output --------------------------------------------------------------------------
    @staticmethod
    def _points(t, a, s, amp, flag) -> dict:
        return {
            "t": _list(t, 3),
            "a": _list(a),
            "s": _list(s),
            "amp": _list(amp, 6),
            "flag": np.asarray(flag).astype(int).tolist(),
        }

    def points(self) -> dict:
        """Every kept point (the page's first load)."""
        return self._points(self.t, self.a, self.s, self.amp, self.flag)

    def allan(self) -> dict | None:
        """The Allan deviation of the acceleration (m/s²) over the kept estimates, or None
        while there are too few; ``independent`` False when it had to use the overlapping,
        correlated series (fewer than 16 disjoint windows yet)."""
        from ..plots import independent_adev

        c = independent_adev(self._ai, self._aa, self.delta0, self.window)
        if c is None:
            return None
        return {
            "tau": _list(c.tau),
            "adev": _list(c.adev),
            "independent": bool(c.independent),
            "decimation": int(c.decimation),
            "count": int(c.count),
            "window": c.window,
        }
