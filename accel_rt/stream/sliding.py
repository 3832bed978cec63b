"""Sliding-window estimator over a ring buffer: blocks in, one estimate per window out.

Each call to ``push`` takes a block of consecutive samples (any length, invalid ones
flagged) and returns the estimates of every window that the block completes, or every
``hop``-th of them, in one vectorized step (micro-batching: a burst costs one numpy
call, not one per sample). Clean windows apply the precomputed weights D through the
estimator's one evaluator (``accel_rt.estimation.evaluate.Evaluator`` over
``est.plan`` and the ring), which is *batch-invariant*: the floats of a window do not
depend on how the stream was cut into pushes, so a replay of a capture reproduces the
live run, and ``WindowEstimator.process`` both, bit for bit (tested). Windows holding
missing samples are estimated by exact GLS on the samples present (``MaskedSolver``,
window by window) and flagged degraded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ..estimation import WindowEstimator
from ..estimation.evaluate import Evaluator
from .masked import MaskedSolver
from .ring import RingBuffer

__all__ = ["Estimates", "SlidingEstimator"]

# Degraded windows estimated per vectorized masked-GLS call (bounds the (n, K) copy).
_MASK_CHUNK = 128


@dataclass
class Estimates:
    """A batch of window estimates (arrays of equal length, oldest first).

    ``index`` is the unwrapped sample index of each window's newest sample (the
    estimate "belongs" to it); ``missing`` the number of missing samples in the window
    (0: clean; > 0: masked GLS, degraded); ``fault`` set by the pipeline where the block
    that completed the window reported a sensor fault (or the device's δ0 disagrees with
    the configuration): the Output frame's FAULT flag. ``chi2``: the window's GLS
    residual form rᵀR⁻¹r (``WindowEstimator.dof`` − missing degrees of freedom; NaN where
    not computed: general noise), ``mismatch`` where it lies beyond the χ² law's
    ``mismatch_p`` tail — the model does not explain the window (a kick, a step, a
    glitch, a wrong R): the Output frame's MODEL_MISMATCH flag.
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
    fault: np.ndarray
    chi2: np.ndarray
    mismatch: np.ndarray

    def __len__(self) -> int:
        return int(self.index.size)

    @property
    def degraded(self) -> np.ndarray:
        return self.missing > 0

    @classmethod
    def empty(cls) -> Estimates:
        f = np.empty(0)
        return cls(
            np.empty(0, dtype=np.int64),
            f,
            f,
            f,
            f,
            f,
            f,
            f,
            f,
            np.empty(0, dtype=np.int64),
            np.empty(0, dtype=bool),
            f,
            np.empty(0, dtype=bool),
        )

    @classmethod
    def concat(cls, parts: list[Estimates]) -> Estimates:
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        if len(parts) == 1:
            return parts[0]
        return cls(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in cls.__dataclass_fields__)
        )


_EMPTY = Estimates.empty()
_ZERO1 = np.zeros(1, dtype=np.int64)
_ZERO1.setflags(write=False)
_FALSE1 = np.zeros(1, dtype=bool)
_FALSE1.setflags(write=False)
_TRUE1 = np.ones(1, dtype=bool)
_TRUE1.setflags(write=False)


class SlidingEstimator:
    """Streams samples through a ``WindowEstimator``'s precomputed weights.

    ``hop``: emit the windows whose position since the last restart is a multiple of
    hop (window 0 ends at the K-th sample). ``capacity`` of the ring buffer (≥ 2K).
    ``restart()`` empties the window (warm-up until K samples again). ``chi2``: each
    window's χ² and mismatch (white, AR(1) and white + AR(1) noise: sliding sums in the
    one evaluator, the floats of ``WindowEstimator.process``; general noise: NaN, not
    flagged). ``inflate_sigma``: a mismatched window's σ times √(χ²/dof) (default: the
    estimator's ``inflate_sigma``, as ``process`` does).

    Examples
    --------
    >>> from accel_rt.estimation import WhiteNoise, WindowEstimator
    >>> omega, delta0 = 2 * np.pi * 5.0, 1e-3
    >>> est = WindowEstimator(omega, delta0, 400, noise=WhiteNoise(1e-6),
    ...                       compensation="none")
    >>> x = 0.01 + 0.02 * np.sin(omega * delta0 * np.arange(1000) + 0.3)
    >>> s = SlidingEstimator(est)
    >>> a, b = s.push(0, x[:500]), s.push(500, x[500:])  # reads of any size
    >>> len(a.alpha_h), len(b.alpha_h)  # the windows each read completes
    (101, 500)
    >>> bool(np.array_equal(np.r_[a.alpha_h, b.alpha_h], est.process(x).alpha_h))
    True
    """

    def __init__(
        self,
        est: WindowEstimator,
        hop: int = 1,
        capacity: int | None = None,
        masked: MaskedSolver | None = None,
        chi2: bool = True,
        inflate_sigma: bool | None = None,
    ) -> None:
        if hop < 1:
            raise ValueError(f"hop = {hop}: must be ≥ 1")
        self.est = est
        self.K = K = est.window
        self.hop = int(hop)
        cap = max(2 * K, K + 4096) if capacity is None else int(capacity)
        cap = max(cap, 2 * K + self.hop)
        if cap < 2 * K:
            raise ValueError(f"capacity = {cap}: must be ≥ 2K = {2 * K}")
        self.ring = RingBuffer(cap)
        self.chi2 = bool(chi2) and est.chi2_sliding
        self.inflate_sigma = est.inflate_sigma if inflate_sigma is None else bool(inflate_sigma)
        if self.chi2:
            self.evaluator = Evaluator(est.chi2_plan, self.ring, quad=est.chi2_form)
        else:
            self.evaluator = Evaluator(est.plan, self.ring)
        self._rows1 = np.empty((self.evaluator.rows, 1))  # one window's rows, preallocated
        self._chi2_1 = np.empty(1)
        self._threshold = est.mismatch_threshold
        self._dof = est.dof
        self._D = est.weights
        self._sigma = est.sigma_alpha_h
        self._masked = masked
        self._missing_in_ring = 0  # invalid samples written since restart (any position)
        self.windows = 0  # windows computed since construction (emitted ones)
        self.masked_windows = 0
        self.unidentifiable = 0  # windows whose samples present could not be fitted
        self.mismatched = 0  # windows flagged as a model mismatch (emitted ones)
        self._last_bad = -1  # ring position (since restart) of the newest missing sample
        self._sigma_acc = abs(est.k_alpha) * self._sigma

    @property
    def masked_solver(self) -> MaskedSolver:
        if self._masked is None:
            self._masked = MaskedSolver(self.est)
        return self._masked

    def prepare_masked(self) -> None:
        """Build the masked-GLS solver and its R⁻¹ now (≈0.15 s at K = 2000) rather than
        on the first gap, where it would stall the live output path."""
        _ = self.masked_solver.rinv
        if self.chi2:
            # and the χ² bound of large swings (≈0.3 s at K = 2000), needed at the first
            # window beyond the central bound
            _ = self.est.swing_residual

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
        self.evaluator.restart()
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
        if self._last_bad >= j:
            return self._windows(1)
        return self._clean_one(j, index)

    def _clean_one(self, j: int, index: int) -> Estimates:
        """Estimate of one clean window: the evaluator's arithmetic for window j, then the
        estimator's float finishing (``WindowEstimator.finish`` on floats: the same
        operations as on arrays, without numpy call overhead)."""
        if self.chi2:
            rows = self.evaluator.one(j)  # the states, the full fit, the χ² sums
            h, c, s = rows[0], rows[1], rows[2]
            self._rows1[:, 0] = rows
            q = float(self.est.chi2_states(self._rows1, out=self._chi2_1)[0])
            # beyond the central bound, the swing's own λ decides (rare: arrays of one)
            bad = q > self._threshold and bool(q > self.est.mismatch_limit_one(c, s))
        else:
            h, c, s = self.evaluator.one(j)
            q, bad = math.nan, False
        r = self.est.finish(h, c, s)
        self.windows += 1
        sig = self._sigma_acc
        if bad:
            self.mismatched += 1
            if self.inflate_sigma:
                sig = sig * math.sqrt(q / self._dof)
        vals = np.array((h, c, s, r.amplitude, r.delta_alpha_h, r.alpha_0h, r.acceleration, sig, q))
        return Estimates(
            np.array((index,), dtype=np.int64),
            vals[0:1],
            vals[1:2],
            vals[2:3],
            vals[3:4],
            vals[4:5],
            vals[5:6],
            vals[6:7],
            vals[7:8],
            _ZERO1,
            _FALSE1,
            vals[8:9],
            _TRUE1 if bad else _FALSE1,
        )

    def push(self, first_index: int, values, valid=True) -> Estimates:
        """Append consecutive samples (unwrapped indices from ``first_index``); return
        the estimates of the windows they complete."""
        values = np.asarray(values, dtype=float)
        if not (valid is True or (np.ndim(valid) == 0 and bool(valid))):
            bad = np.flatnonzero(~np.broadcast_to(np.asarray(valid, dtype=bool), values.shape))
            if bad.size:
                self._last_bad = self.ring.count + int(bad[-1])
        # new windows one ring tail can hold (less a hop: the evaluator's chunk may start at
        # a window just before the first one emitted)
        step = self.ring.capacity - self.K + 1 - self.hop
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
        if n == 1 and self._last_bad < j0:  # clean window
            s0 = int(sel[0])
            return self._clean_one(j0, int(idx[s0 + K - 1]))
        if ok.all():
            missing = np.zeros(n, dtype=np.int64)
        else:
            bad = np.concatenate(([0], np.cumsum(~ok)))
            missing = (bad[sel + K] - bad[sel]).astype(np.int64)
        z = self.evaluator.windows(j0, j_hi, hop)  # (rows, n): the states first
        if self.chi2:
            chi2 = self.est.chi2_states(z)
            z = z[:3]
        else:
            chi2 = np.full(n, np.nan)
        sigma_acc = abs(self.est.k_alpha)
        deg = np.flatnonzero(missing) if missing.any() else ()
        keep = None
        if len(deg):
            sigma = np.full(n, self._sigma)
            keep = np.ones(n, dtype=bool)
            delta = np.empty(n)  # masked windows' own compensation (MaskedCompensation)
            solver = self.masked_solver
            view = sliding_window_view(x, K)
            bad_pos = np.flatnonzero(~ok)
            for c in range(0, deg.size, _MASK_CHUNK):
                ks = deg[c : c + _MASK_CHUNK]
                starts = sel[ks]
                X = np.ascontiguousarray(view[starts])
                lo = np.searchsorted(bad_pos, starts)
                hi = np.searchsorted(bad_pos, starts + K)
                masks = [bad_pos[a:b] - s0 for a, b, s0 in zip(lo, hi, starts, strict=True)]
                if self.chi2:
                    Z, sg, good, delta[ks], chi2[ks] = solver.estimate_many(
                        X, masks, delta=True, chi2=True
                    )
                else:
                    Z, sg, good, delta[ks] = solver.estimate_many(X, masks, delta=True)
                z[:, ks] = Z.T
                sigma[ks] = sg
                if not good.all():
                    keep[ks[~good]] = False
                    self.unidentifiable += int(np.count_nonzero(~good))
            self.masked_windows += int(deg.size)
            sigma *= sigma_acc
        else:
            sigma = np.full(n, sigma_acc * self._sigma)
        if self.chi2:
            limit = np.full(n, self._threshold)
            for k in deg:  # a masked window: K − p − missing degrees of freedom
                limit[k] = self.est.mismatch_threshold_for(self._dof - int(missing[k]))
            mismatch = chi2 > limit  # the central bound first: most windows pass here
            if mismatch.any():
                # the exact swing's own λ (``WindowEstimator.mismatch_limits``); a masked
                # window takes the full window's shift of the bound (its λ is no larger)
                k = np.flatnonzero(mismatch)
                shift = self.est.mismatch_limits(z[1, k], z[2, k]) - self._threshold
                mismatch[k] = chi2[k] > limit[k] + shift
            m = int(np.count_nonzero(mismatch))
            if m and self.inflate_sigma:
                dof = self._dof - missing[mismatch]
                sigma[mismatch] *= np.sqrt(chi2[mismatch] / dof)
        else:
            mismatch = np.zeros(n, dtype=bool)
        r = self.est.finish_states(z)  # elementwise: each window's floats whatever the batch
        if len(deg):
            self.masked_solver.set_compensation(r, deg, delta[deg])
        self.windows += n
        a = j0 - j_lo + K - 1
        out = Estimates(
            index=idx[a : a + (n - 1) * hop + 1 : hop].copy(),
            alpha_h=r.alpha_h,
            alpha_c=r.alpha_c,
            alpha_s=r.alpha_s,
            amplitude=r.amplitude,
            delta_alpha_h=r.delta_alpha_h,
            alpha_0h=r.alpha_0h,
            acceleration=r.acceleration,
            sigma_acceleration=sigma,
            missing=missing,
            fault=np.zeros(n, dtype=bool),
            chi2=chi2,
            mismatch=mismatch,
        )
        if keep is not None and not keep.all():
            out = Estimates(*(getattr(out, f)[keep] for f in Estimates.__dataclass_fields__))
        if self.chi2:
            self.mismatched += int(np.count_nonzero(out.mismatch))
        return out
