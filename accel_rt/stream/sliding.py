"""Sliding-window estimator over a ring buffer: blocks in, one estimate per window out.

Each call to ``push`` takes a block of consecutive samples (any length, invalid ones
flagged) and returns the estimates of every window that the block completes, or every
``hop``-th of them, in one vectorized step (micro-batching: a burst costs one numpy
call, not one per sample). Clean windows apply the precomputed weights D exactly as
``WindowEstimator.process`` does (equal to it to rounding, tested to 1e-12); windows
holding missing samples are estimated by exact GLS on the samples present
(``MaskedSolver``) and flagged degraded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ..estimation import WindowEstimator
from .masked import MaskedSolver
from .ring import RingBuffer

__all__ = ["Estimates", "SlidingEstimator"]

# Up to this many new windows per step, direct dot products (a few µs); beyond, the
# estimator's own vectorized process() (fixed cost of an FFT or prefix sums, O(1) a window).
_DIRECT_MAX = 32
# Degraded windows estimated per vectorized masked-GLS call (bounds the (n, K) copy).
_MASK_CHUNK = 128


@dataclass
class Estimates:
    """A batch of window estimates (arrays of equal length, oldest first).

    ``index`` is the unwrapped sample index of each window's newest sample (the
    estimate "belongs" to it); ``missing`` the number of missing samples in the window
    (0: clean; > 0: masked GLS, degraded).
    """

    index: np.ndarray
    alpha_h: np.ndarray
    alpha_c: np.ndarray
    alpha_s: np.ndarray
    amplitude: np.ndarray
    delta_alpha_h: np.ndarray
    alpha_0h: np.ndarray
    acceleration: np.ndarray
    sigma_acceleration: np.ndarray
    missing: np.ndarray

    def __len__(self) -> int:
        return int(self.index.size)

    @property
    def degraded(self) -> np.ndarray:
        return self.missing > 0

    @classmethod
    def empty(cls) -> Estimates:
        f = np.empty(0)
        return cls(np.empty(0, dtype=np.int64), f, f, f, f, f, f, f, f,
                   np.empty(0, dtype=np.int64))

    @classmethod
    def concat(cls, parts: list[Estimates]) -> Estimates:
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        if len(parts) == 1:
            return parts[0]
        return cls(*(np.concatenate([getattr(p, f) for p in parts])
                     for f in cls.__dataclass_fields__))


_EMPTY = Estimates.empty()
_ZERO1 = np.zeros(1, dtype=np.int64)
_ZERO1.setflags(write=False)


class SlidingEstimator:
    """Streams samples through a ``WindowEstimator``'s precomputed weights.

    ``hop``: emit the windows whose position since the last restart is a multiple of
    hop (window 0 ends at the K-th sample). ``capacity`` of the ring buffer (≥ 2K).
    ``restart()`` empties the window (warm-up until K samples again).
    """

    def __init__(self, est: WindowEstimator, hop: int = 1, capacity: int | None = None,
                 masked: MaskedSolver | None = None) -> None:
        if hop < 1:
            raise ValueError(f"hop = {hop}: must be ≥ 1")
        self.est = est
        self.K = K = est.window
        self.hop = int(hop)
        cap = max(2 * K, K + 4096) if capacity is None else int(capacity)
        if cap < 2 * K:
            raise ValueError(f"capacity = {cap}: must be ≥ 2K = {2 * K}")
        self.ring = RingBuffer(cap)
        self._D = est.weights
        self._sigma = est.sigma_alpha_h
        self._masked = masked
        self._missing_in_ring = 0  # invalid samples written since restart (any position)
        self.windows = 0  # windows computed since construction (emitted ones)
        self.masked_windows = 0
        self.unidentifiable = 0  # windows whose samples present could not be fitted
        self._fast_finish = self._check_fast_finish()
        self._last_bad = -1  # ring position (since restart) of the newest missing sample
        self._setup_scalar_path()

    def _finish_one(self, z):
        """One window's finishing, the closed form ``WindowEstimator.process`` applies
        (amplitude, compensation Δα_H, α_0H, K_α·α_0H) without its per-call overhead
        (~100 µs for one window): the 1 kHz single-sample path. Self-checked against
        ``est.finish`` at construction; on any mismatch ``est.finish`` is used."""
        z = np.asarray(z, dtype=float).reshape(3, -1)
        h, c, s = z[0], z[1], z[2]
        c2, s2 = c * c, s * s
        amp = np.sqrt(c2 + s2)
        comp = self._comp
        n = h.size
        delta = comp(c, s, c2, s2, out=np.empty(n)) if comp is not None else np.zeros(n)
        a0 = h - delta
        return _One(h, c, s, amp, delta, a0, a0 * self.est.k_alpha)

    def _check_fast_finish(self) -> bool:
        est = self.est
        self._comp = getattr(est, "_compensate", None)
        if self._comp is not None and not callable(self._comp):
            return False
        try:
            for z in ((0.098, 0.03, -0.01), (-0.2, 1e-3, 0.04), (0.0, 0.0, 0.0)):
                z = np.array(z)
                ref = est.finish(z[0:1], z[1:2], z[2:3])
                got = self._finish_one(z)
                for f in ("alpha_h", "amplitude", "delta_alpha_h", "alpha_0h",
                          "acceleration"):
                    if not np.array_equal(np.asarray(getattr(ref, f), float).ravel(),
                                          getattr(got, f)):
                        return False
        except Exception:  # noqa: BLE001 - any incompatibility: use est.finish
            return False
        return True

    @property
    def masked_solver(self) -> MaskedSolver:
        if self._masked is None:
            self._masked = MaskedSolver(self.est)
        return self._masked

    @property
    def filled(self) -> int:
        """Samples since the last restart (≥ K: tracking)."""
        return self.ring.count

    @property
    def warming_up(self) -> bool:
        return self.ring.count < self.K

    def window_missing(self) -> int:
        """Missing samples in the current window."""
        n = min(self.ring.count, self.K)
        if n == 0:
            return 0
        _, ok, _ = self.ring.tail(n)
        return int(n - np.count_nonzero(ok))

    def restart(self) -> None:
        self.ring.clear()
        self._missing_in_ring = 0
        self._last_bad = -1

    def push_one(self, index: int, value: float) -> Estimates:
        """One valid sample (the 1 kHz single-sample frame): scalar stores, one dot
        product, the finishing in floats (bitwise the same operations as ``process``);
        falls back to ``push`` whenever the window holds a missing sample."""
        ring = self.ring
        ring.write_one(value, index)
        count = ring.count
        K = self.K
        j = count - K
        if j < 0 or j % self.hop:
            return _EMPTY
        if self._last_bad >= j or self._py_poly is None:
            return self._windows(1)
        return self._clean_one(ring.tail_values(K), index)

    def _clean_one(self, window, index: int) -> Estimates:
        """Estimate of one clean window, finishing in floats (see ``push_one``)."""
        h, c, s = (self._D @ window).tolist()
        c2, s2 = c * c, s * s
        amp = math.sqrt(c2 + s2)
        delta = self._py_comp(c, s, c2, s2)
        a0 = h - delta
        self.windows += 1
        vals = np.array((h, c, s, amp, delta, a0, a0 * self._k_alpha, self._sigma_acc))
        return Estimates(np.array((index,), dtype=np.int64), vals[0:1], vals[1:2],
                         vals[2:3], vals[3:4], vals[4:5], vals[5:6], vals[6:7], vals[7:8],
                         _ZERO1)

    def _py_comp(self, c, s, c2, s2):
        poly = self._py_poly
        if poly is False:
            return 0.0
        f, g, order = poly
        return c * _horner(f, c2, s2, order) + s * _horner(g, c2, s2, order)

    def _setup_scalar_path(self) -> None:
        """Python-float copy of the compensation (an odd polynomial); kept only if it
        reproduces ``est.finish`` bit for bit."""
        self._k_alpha = self.est.k_alpha
        self._sigma_acc = abs(self.est.k_alpha) * self._sigma
        comp = getattr(self.est, "_compensate", None)
        self._py_poly = None
        if comp is None:
            poly = False
        elif hasattr(comp, "f") and hasattr(comp, "g") and hasattr(comp, "order"):
            poly = (np.asarray(comp.f).tolist(), np.asarray(comp.g).tolist(), int(comp.order))
        else:
            return
        self._py_poly = poly
        try:
            for z in ((0.098, 0.03, -0.01), (-0.2, 1e-3, 0.04), (0.0, 0.0, 0.0),
                      (0.1, -0.04, 0.035)):
                ref = self.est.finish(np.array(z[0:1]), np.array(z[1:2]), np.array(z[2:3]))
                h, c, s = z
                c2, s2 = c * c, s * s
                d = self._py_comp(c, s, c2, s2)
                got = (math.sqrt(c2 + s2), d, h - d, (h - d) * self._k_alpha)
                want = tuple(float(np.asarray(getattr(ref, f)).ravel()[0]) for f in
                             ("amplitude", "delta_alpha_h", "alpha_0h", "acceleration"))
                if got != want:
                    self._py_poly = None
                    return
        except Exception:  # noqa: BLE001 - anything unexpected: the generic path
            self._py_poly = None

    def push(self, first_index: int, values, valid=True) -> Estimates:
        """Append consecutive samples (unwrapped indices from ``first_index``); return
        the estimates of the windows they complete."""
        values = np.asarray(values, dtype=float)
        if not (valid is True or (np.ndim(valid) == 0 and bool(valid))):
            bad = np.flatnonzero(~np.broadcast_to(np.asarray(valid, dtype=bool),
                                                  values.shape))
            if bad.size:
                self._last_bad = self.ring.count + int(bad[-1])
        step = self.ring.capacity - self.K + 1  # new windows one ring tail can hold
        if values.size <= step:
            self.ring.write(values, valid, first_index)
            return self._windows(values.size)
        valid = np.broadcast_to(np.asarray(valid, dtype=bool), values.shape)
        parts = []
        for a in range(0, values.size, step):
            b = min(a + step, values.size)
            self.ring.write(values[a:b], valid[a:b], first_index + a)
            parts.append(self._windows(b - a))
        return Estimates.concat(parts)

    def _windows(self, n_new: int) -> Estimates:
        K, hop = self.K, self.hop
        count = self.ring.count
        if count < K:
            return Estimates.empty()
        j_lo = max(0, count - n_new - K + 1)  # first new window position
        j_hi = count - K  # last, inclusive
        j0 = j_lo + (-j_lo) % hop  # first emitted
        if j0 > j_hi:
            return Estimates.empty()
        n_tail = K - 1 + (j_hi - j_lo + 1)
        x, ok, idx = self.ring.tail(n_tail)
        sel = np.arange(j0 - j_lo, j_hi - j_lo + 1, hop)  # window starts within the tail
        n = sel.size
        if n == 1 and self._py_poly is not None and self._last_bad < j0:  # clean window
            s0 = int(sel[0])
            return self._clean_one(x[s0:s0 + K], int(idx[s0 + K - 1]))
        if ok.all():
            missing = np.zeros(n, dtype=np.int64)
        else:
            bad = np.concatenate(([0], np.cumsum(~ok)))
            missing = (bad[sel + K] - bad[sel]).astype(np.int64)
        if n == 1 and self._fast_finish:
            z = self._D @ x[sel[0]:sel[0] + K]  # (3,)
            r = self._finish_one(z)
        elif n == 1:
            z = (self._D @ x[sel[0]:sel[0] + K])[:, None]  # (3, 1)
            r = self.est.finish(z[0], z[1], z[2])
        elif n <= _DIRECT_MAX:
            W = np.ascontiguousarray(sliding_window_view(x, K)[sel])
            z = (W @ self._D.T).T  # (3, n)
            r = self._finish_one(z) if self._fast_finish else self.est.finish(z[0], z[1], z[2])
        else:
            r = self.est.process(x)
            if hop > 1:
                r = _take(r, sel)
        alpha_h, alpha_c, alpha_s = r.alpha_h, r.alpha_c, r.alpha_s
        sigma = np.full(n, self._sigma)
        deg = np.flatnonzero(missing)
        keep = np.ones(n, dtype=bool)
        if deg.size:
            alpha_h, alpha_c, alpha_s = alpha_h.copy(), alpha_c.copy(), alpha_s.copy()
            solver = self.masked_solver
            view = sliding_window_view(x, K)
            bad_pos = np.flatnonzero(~ok)
            for c in range(0, deg.size, _MASK_CHUNK):
                ks = deg[c:c + _MASK_CHUNK]
                starts = sel[ks]
                X = np.ascontiguousarray(view[starts])
                lo = np.searchsorted(bad_pos, starts)
                hi = np.searchsorted(bad_pos, starts + K)
                masks = [bad_pos[a:b] - s0 for a, b, s0 in zip(lo, hi, starts, strict=True)]
                Z, sg, good = solver.estimate_many(X, masks)
                alpha_h[ks], alpha_c[ks], alpha_s[ks] = Z[:, 0], Z[:, 1], Z[:, 2]
                sigma[ks] = sg
                if not good.all():
                    keep[ks[~good]] = False
                    self.unidentifiable += int(np.count_nonzero(~good))
            self.masked_windows += int(deg.size)
            if self._fast_finish:
                r = self._finish_one(np.stack((alpha_h, alpha_c, alpha_s)))
            else:
                r = self.est.finish(alpha_h, alpha_c, alpha_s)
        self.windows += n
        out = Estimates(
            index=idx[sel + K - 1].copy(), alpha_h=np.asarray(r.alpha_h, float),
            alpha_c=np.asarray(r.alpha_c, float), alpha_s=np.asarray(r.alpha_s, float),
            amplitude=np.asarray(r.amplitude, float),
            delta_alpha_h=np.asarray(r.delta_alpha_h, float),
            alpha_0h=np.asarray(r.alpha_0h, float),
            acceleration=np.asarray(r.acceleration, float),
            sigma_acceleration=abs(self.est.k_alpha) * sigma, missing=missing,
        )
        if not keep.all():
            out = Estimates(*(getattr(out, f)[keep] for f in Estimates.__dataclass_fields__))
        return out


def _horner(coef, c2, s2, order):
    acc = None
    for a in range(order, -1, -1):
        row = coef[a]
        q = row[order - a]
        for b in range(order - a - 1, -1, -1):
            q = q * s2 + row[b]
        acc = q if acc is None else acc * c2 + q
    return acc


class _One:
    __slots__ = ("alpha_h", "alpha_c", "alpha_s", "amplitude", "delta_alpha_h", "alpha_0h",
                 "acceleration")

    def __init__(self, *values):
        for k, v in zip(self.__slots__, values, strict=True):
            setattr(self, k, v)


def _take(r, sel):
    from ..estimation import WindowEstimate

    return WindowEstimate(**{k: np.asarray(v)[sel] for k, v in r.__dict__.items()})
