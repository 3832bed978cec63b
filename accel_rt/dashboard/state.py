"""What the dashboard shows, built in the dashboard's process from what it receives (pure).

``LiveState.ingest(items)`` takes ``("block", columns, ...)`` — the packed columns of a
run of published batches (``accel_rt.dashboard.wire``) — and ``("health", t_unix, info,
...)`` per health tick (``("est", t_host, estimates)``, a runtime batch itself, is packed
here) and keeps

* the plotted series, decimated: one point per ``bin_s`` s (the last estimate of the bin;
  a bin is flagged when any estimate in it is), ``history_s`` s of them; only complete
  bins are emitted, so a point once sent never changes;
* the latest estimate, exactly (the page's ``acceleration`` / ``sigma`` values);
* the flagged spans over the history, and how many there were in all: estimates with
  masked samples (``degraded``), completed under a sensor fault (``fault``), flagged
  MODEL_MISMATCH by the χ² test (``mismatch``: the model does not explain the window — a
  kick, a step); a mismatch span may overlap a degraded or fault one;
* the latest health report's state and counters (``counters``: read with defaults, so a
  counter the pipeline does not have — ``mismatch`` — is simply absent);
* the full-rate acceleration of the last ``allan_points`` estimates, for
  ``allan()``: the Allan deviation over independent (disjoint-window) estimates
  (``accel_rt.plots.independent_adev``).

All the decimation and the JSON-ready dicts are made here, away from the runtime's process.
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
        self.mism = np.empty(0, np.int8)  # 1: a MODEL_MISMATCH estimate in the bin
        self._pend = None  # the bin in progress: (bin, t, a, s, amp, flag, mismatch)
        self.latest: dict | None = None
        self.health: dict = {"state": "INIT", "counters": {}, "t": None}
        self.spans: list = []  # [t0, t1, kind] of flagged runs, oldest first
        self.spans_total = 0
        self._open_span: dict = {}  # series → its span still running at the newest estimate
        self.estimates = 0
        self.mismatched = 0  # estimates flagged MODEL_MISMATCH, all of them
        self._ai = np.empty(0, np.int64)  # full-rate sample index and acceleration
        self._aa = _EMPTY

    # -- input ---------------------------------------------------------------------------
    def ingest(self, items) -> dict:
        """Take items; return the new complete points ``{"t", "a", "s", "amp", "flag",
        "mismatch"}`` (lists, possibly empty). Items: ``("block", cols, ...)`` (the packed
        columns of ``accel_rt.dashboard.wire``, what the dashboard's process receives),
        ``("est", t_host, estimates)`` (a runtime batch, packed here) and ``("health",
        t_unix, info, ...)``. The estimates of one call are joined and handled as one
        block (at hop 1 a drain holds hundreds of one-estimate batches)."""
        from .wire import pack

        blocks = []
        for it in items:
            kind = it[0]
            if kind == "block":
                if it[1]["t"].size:
                    blocks.append(it[1])
            elif kind == "est":
                if len(it[2]):
                    blocks.append(pack([(it[1], it[2])]))
            elif kind == "health":
                self._health(it[1], it[2])
        if not blocks:
            return self._points(*self._no_points())
        cols = self._estimates(blocks)
        if cols is None:
            return self._points(*self._no_points())
        self._append(*cols)
        return self._points(*cols)

    @staticmethod
    def _no_points():
        return _EMPTY, _EMPTY, _EMPTY, _EMPTY, np.empty(0, np.int8), np.empty(0, np.int8)

    def _estimates(self, blocks):
        def cat(name):
            return np.concatenate([b[name] for b in blocks]) if len(blocks) > 1 else blocks[0][name]

        t = np.asarray(cat("t"), float)
        idx = np.asarray(cat("index"), np.int64)
        a = np.asarray(cat("acceleration"), float)
        s = np.asarray(cat("sigma"), float)
        amp = np.degrees(cat("amplitude"))
        missing = np.asarray(cat("missing"), np.int64)
        flags = np.asarray(cat("flags"), np.uint8)
        fault = (flags & 1) != 0
        mism = ((flags & 2) != 0).astype(np.int8)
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
            "mismatch": bool(mism[-1]),
        }
        self.mismatched += int(np.count_nonzero(mism))
        self._allan_append(idx, a)
        self._spans(t, flag, "flag", {1: "degraded", 2: "fault"})
        self._spans(t, mism, "mismatch", {1: "mismatch"})
        return self._decimate(t, a, s, amp, flag, mism)

    def _decimate(self, t, a, s, amp, flag, mism):
        """The complete bins among the pending one and these estimates: the last estimate
        of each bin, flagged with the bin's worst flag (and mismatch if any of its
        estimates is)."""
        b = np.floor(t / self.bin_s).astype(np.int64)
        if self._pend is not None:
            pb, pt, pa, ps, pamp, pf, pm = self._pend
            b = np.concatenate(([pb], b))
            t, a, s = (
                np.concatenate(([pt], t)),
                np.concatenate(([pa], a)),
                np.concatenate(([ps], s)),
            )
            amp, flag = np.concatenate(([pamp], amp)), np.concatenate(([pf], flag))
            mism = np.concatenate(([pm], mism))
        # the last estimate of each bin (bins are in time order; a clock step back starts a
        # new bin: every change of bin ends one)
        ends = np.flatnonzero(np.diff(b) != 0)
        last = np.concatenate((ends, [b.size - 1]))
        starts = np.concatenate(([0], ends + 1))
        worst = np.maximum.reduceat(flag, starts)
        anymm = np.maximum.reduceat(mism, starts)
        k = last[-1]
        self._pend = (b[k], t[k], a[k], s[k], amp[k], worst[-1], anymm[-1])
        done = last[:-1]
        if not done.size:
            return None
        return (
            t[done],
            a[done],
            s[done],
            amp[done],
            worst[:-1].astype(np.int8),
            anymm[:-1].astype(np.int8),
        )

    def _append(self, t, a, s, amp, flag, mism) -> None:
        self.t = np.concatenate((self.t, t))
        self.a = np.concatenate((self.a, a))
        self.s = np.concatenate((self.s, s))
        self.amp = np.concatenate((self.amp, amp))
        self.flag = np.concatenate((self.flag, flag))
        self.mism = np.concatenate((self.mism, mism))
        if self.t.size and self.t[-1] - self.t[0] > self.history_s * 1.1:
            k = int(np.searchsorted(self.t, self.t[-1] - self.history_s))
            self.t, self.a, self.s = self.t[k:], self.a[k:], self.s[k:]
            self.amp, self.flag, self.mism = self.amp[k:], self.flag[k:], self.mism[k:]

    def _spans(self, t, flag, series: str, kinds: dict) -> None:
        """Runs of equal nonzero ``flag`` as [t0, t1, kind] (``kinds``: flag → kind); a
        run continuing from the previous batch extends that series' open span (the
        degraded/fault series and the mismatch series overlap freely)."""
        open_span = self._open_span.get(series)
        if not (flag > 0).any():
            self._open_span[series] = None
            return
        edges = np.flatnonzero(np.diff(np.concatenate(([0], flag, [0])).astype(np.int16)))
        # runs of equal nonzero flag: from each edge to the next
        for lo, hi in zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True):
            f = int(flag[lo])
            if f == 0:
                continue
            kind = kinds[f]
            t0, t1 = float(t[lo]), float(t[hi - 1])
            if lo == 0 and open_span is not None and open_span[2] == kind:
                open_span[1] = t1
                span = open_span
            else:
                span = [t0, t1, kind]
                self.spans.append(span)
                self.spans_total += 1
        self._open_span[series] = span if flag[-1] > 0 else None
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
    def _points(t, a, s, amp, flag, mism) -> dict:
        return {
            "t": _list(t, 3),
            "a": _list(a),
            "s": _list(s),
            "amp": _list(amp, 6),
            "flag": np.asarray(flag).astype(int).tolist(),
            "mismatch": np.asarray(mism).astype(int).tolist(),
        }

    def points(self) -> dict:
        """Every kept point (the page's first load)."""
        return self._points(self.t, self.a, self.s, self.amp, self.flag, self.mism)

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
