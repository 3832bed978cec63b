"""Batch-invariant streaming evaluation of the window weights: Ẑ_j = D·x[j : j+K].

The live loop gets samples in reads of any size and computes the windows they complete;
a replay of the same samples batches them differently. For the two to agree bit for bit,
the arithmetic that gives window j must depend on the samples and on j only, never on
how the stream was cut into batches. This module gets that by construction:

* every quantity is anchored on a fixed grid counted from the window's restart: prefix
  sums restart every ``C`` windows (chunk c holds windows cC … (c+1)C − 1, its level x0
  is its first sample), the edge filters of white + AR(1) noise work in blocks of
  B = ⌊K/2⌋ samples;
* running sums are extended with their carry (``cumsum`` is sequential, so extending a
  prefix by a few samples gives the same floats as computing it in one go), one-pole
  filters continue from their exact internal state, per-block quantities are computed
  once, on the whole block, when it is complete;
* everything else is elementwise (IEEE operations, the same for an element whatever
  the array around it); the p-term combinations are explicit sums in a fixed order, not
  BLAS products whose kernel (and rounding) may depend on the batch size.

Pure math on the ring buffer's samples; no I/O. Equal to ``WindowEstimator.process`` to
rounding (tested to 1e-12 of the signal scale) and to itself bit for bit under any
batching (tested). The same arithmetic three ways, tested equal bit for bit: numpy (small
bursts), compiled loops (``_kernels``, numba; bulk batches, halves on two threads) and
Python floats (``one``: a sample at a time).

Edges (white + AR(1), root r, see ``NoiseModel.edge_roots``): the weight rows hold
a·r^i + b·r^(K−1−i), i.e. head(j) = Σ_{i<K} r^i x_{j+i} and tail(j) = Σ_{i<K} r^(K−1−i)
x_{j+i}. A window spans part of block b1 = ⌊j/B⌋ (from offset o1 = j mod B), all of
block b1+1 and the first o3 + 1 samples of block b1+2 (o3 = o1 + K − 2B − 1 ∈ {o1−1, o1}):

    head(j) = HB[j] + r^(B−o1)·Hblk[b1+1] + r^(2B−o1)·Q[j+K−1]
    tail(j) = G[j+K−1] + r^(o3+1)·Tblk[b1+1] + r^(o3+1+B)·RB[j]

with, inside each block, HB the backward one-pole filter, RB the backward sum of
r^(end−i)·x_i, Q the forward sum of r^(i−start)·x_i, G the forward one-pole filter, and
per block Hblk = HB at its start, Tblk = G at its end. Every term is a sum of decaying
terms (no cancellation, no growth), and each is available as soon as window j is.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.signal import lfilter

from ..estimation import WindowEstimator
from .ring import RingBuffer

__all__ = ["StreamPlan", "finish"]

_ONE = np.ones(1)
# Batches of at least this many windows (replay) are split over two threads.
_PARALLEL_MIN = 1 << 16
_POOL_WORKERS = min(2, os.cpu_count() or 1)
_POOL = None


def _pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=_POOL_WORKERS, thread_name_prefix="plan")
    return _POOL


def finish(est: WindowEstimator, z: np.ndarray):
    """``est.finish(z[0], z[1], z[2], phase=False)`` for states z (3, n): compiled or on
    two cores when n is large (elementwise: the same floats either way)."""
    n = z.shape[1]
    kn = _kernels()
    comp = est._compensate
    poly = comp is None or (hasattr(comp, "f") and hasattr(comp, "g"))
    if kn is not None and n >= COMPILED_MIN and poly:
        r = est._empty_result(z)
        object.__setattr__(r, "phase", None)
        if comp is None:
            coef = (0, _NO_COEF, _NO_COEF, 0)
        else:
            coef = (comp.order, np.ascontiguousarray(comp.f, float),
                    np.ascontiguousarray(comp.g, float), 1)

        def part(a, b):
            kn.finish(z[:, a:b], *coef, est.k_alpha, r.amplitude[a:b],
                      r.delta_alpha_h[a:b], r.alpha_0h[a:b], r.acceleration[a:b])

        if n >= _PARALLEL_MIN and _POOL_WORKERS > 1:
            h = n // 2
            fut = _pool().submit(part, h, n)
            part(0, h)
            fut.result()
        else:
            part(0, n)
        return r
    if n < _PARALLEL_MIN or _POOL_WORKERS < 2:
        return est.finish(z[0], z[1], z[2], phase=False)
    r = est._empty_result(z)
    object.__setattr__(r, "phase", None)
    h = n // 2
    fut = _pool().submit(est._finish_range, r, h, n)
    est._finish_range(r, 0, h)
    fut.result()
    return r


_NO_COEF = np.zeros((1, 1))
#: Batches of at least this many windows (or samples) take the compiled loops when numba
#: is installed (set to a huge value to force the numpy path; tests compare the two).
COMPILED_MIN = 4096
_KERNELS = False  # not yet imported


def _kernels():
    """The numba kernels module, or None when numba is not installed."""
    global _KERNELS
    if _KERNELS is False:
        try:
            from . import _kernels as kn
        except ImportError:
            kn = None
        _KERNELS = kn
    return _KERNELS


class _Chunk:
    """Prefix sums of one chunk: chunk index c, samples accumulated, level x0."""

    __slots__ = ("P0", "Pf", "Pt", "c", "fill", "x0")

    def __init__(self, P0, Pf, Pt) -> None:
        self.P0, self.Pf, self.Pt = P0, Pf, Pt
        self.c, self.fill, self.x0 = -1, 0, 0.0


class StreamPlan:
    """D·x for the windows of the samples in ``ring``, counted from its last clear.

    ``windows(j0, j1, hop)`` vectorized; ``one(j)`` the newest window when samples come
    one at a time (pure-Python floats, the same IEEE operations in the same order).
    """

    def __init__(self, est: WindowEstimator, ring: RingBuffer) -> None:
        self.est = est
        self.ring = ring
        self.K = K = est.window
        plan = est._plan
        self.sliding = plan.sliding
        self._D = est.weights
        self._edges = []
        self.restart()
        if not self.sliding:
            return
        self.C = plan.chunk
        coef = plan.coef  # (3, p)
        self.taps = plan.taps.tolist()
        self.tap_w = plan.tap_w
        self.line = plan.line_column
        self.delta0 = plan.delta0
        self._ramp = plan._ramp  # m, m < C + K
        self._line_offset = plan._line_offset  # l − 1 + (K+1)/2, l < C
        exp_f = plan.exp_families
        lams = [f.lam for f in exp_f]
        self._texp_of = [lams.index(f.lam) for f in plan.texp_families]
        # Coefficients folded into per-row tables: row r gains dr·TA_r[l] + di·TB_r[l]
        # for d = ΔP (the window's sum of y·z^m), i.e. a·Im(d·z^(1−l)) + b·Re(…).
        self._zpow, self._fold = [], []
        for f in exp_f:
            zpow, zback = plan._table(f)
            self._zpow.append((np.ascontiguousarray(zpow.real),
                               np.ascontiguousarray(zpow.imag)))
            self._fold.append(_fold(coef, f.columns, zback, 1.0))
        self._tzpow, self._tfold = [], []
        for f in plan.texp_families:
            zpow, zback = plan._table(f)
            self._tzpow.append((np.ascontiguousarray(zpow.real),
                                np.ascontiguousarray(zpow.imag)))
            self._tfold.append(_fold(coef, f.columns, zback, 1.0 / K))
        self._c0 = coef[:, 0:1].copy()
        self._cline = None if self.line is None else coef[:, self.line:self.line + 1].copy()
        self._n_exp, self._n_texp = len(exp_f), len(plan.texp_families)
        self._cs = self._new_chunk_state()  # the chunk being filled
        self._spare = None  # a second one for a parallel worker (bulk only)
        # the same tables stacked, for the compiled bulk path
        nK = self.C + K
        self._k_zr, self._k_zi = _stack([z[0] for z in self._zpow], nK), \
            _stack([z[1] for z in self._zpow], nK)
        self._k_tzr, self._k_tzi = _stack([z[0] for z in self._tzpow], nK), \
            _stack([z[1] for z in self._tzpow], nK)
        self._k_TA = _stack3([t[0] for t in self._fold], self.C)
        self._k_TB = _stack3([t[1] for t in self._fold], self.C)
        self._k_tTA = _stack3([t[0] for t in self._tfold], self.C)
        self._k_tTB = _stack3([t[1] for t in self._tfold], self.C)
        self._k_texp_of = np.asarray(self._texp_of, dtype=np.int64)
        self._k_taps = np.asarray(self.taps, dtype=np.int64)
        self._k_tap_w = np.ascontiguousarray(self.tap_w if self.taps else np.zeros((3, 0)))
        self._k_c0 = np.ascontiguousarray(self._c0[:, 0])
        self._k_cline = np.zeros(3) if self._cline is None else \
            np.ascontiguousarray(self._cline[:, 0])
        self._k_dummy_r = np.zeros(1)
        self._k_dummy_c = np.zeros(1, dtype=complex)
        # Edges run on raw x: the constant level's share goes into dsum.
        self.roots = plan.edge_roots
        dsum = plan.dsum.copy()
        self.B = B = K // 2
        self.L = L = ring.capacity
        self.NB = NB = L // B + 4
        for k, r in enumerate(self.roots):
            rp = r ** np.arange(2 * B + 2, dtype=float)
            o1 = np.arange(B)
            o3 = o1 + K - 2 * B - 1
            has3 = (o3 >= 0).astype(float)
            wh = plan.edge_w[:, 2 * k:2 * k + 1].copy()
            wt = plan.edge_w[:, 2 * k + 1:2 * k + 2].copy()
            level = float(np.sum(r ** np.arange(K, dtype=float)))
            dsum -= level * (wh[:, 0] + wt[:, 0])
            ed = _Edge(float(r), B, L, NB, wh, wt, tA=rp[B - o1], tB=rp[2 * B - o1] * has3,
                       tG=has3, tC=rp[o3 + 1], tD=rp[o3 + 1 + B], fwd=rp[:B].copy(),
                       bwd=rp[:B][::-1].copy())
            self._edges.append(ed)
        self.dsum = dsum[:, None].copy()
        self._k_dsum = np.ascontiguousarray(dsum)
        self._scalars = None  # Python-float copies of the tables, built on the first one()

    # -- state ---------------------------------------------------------------------------
    def _new_chunk_state(self) -> _Chunk:
        n = self.C + self.K
        return _Chunk(np.zeros(n, dtype=complex if self.line is not None else float),
                      np.zeros((self._n_exp, n), dtype=complex),
                      np.zeros((self._n_texp, n), dtype=complex))

    def restart(self) -> None:
        if hasattr(self, "_cs"):
            self._cs.c = -1  # chunk whose prefix sums are held
            self._cs.fill = 0  # samples accumulated into them
        self._e_fill = 0  # samples the edge filters have seen

    def _x(self, a: int, b: int) -> np.ndarray:
        """Samples a … b−1 (counted from the restart) as a view of the ring."""
        ring = self.ring
        end = ring._head + ring.capacity - (ring.count - b)
        return ring._x[end - (b - a):end]

    # -- edges ---------------------------------------------------------------------------
    def _advance_edges(self, n: int) -> None:
        """Feed samples _e_fill … n−1 to the block filters."""
        m = self._e_fill
        B = self.B
        kn = _kernels()
        if kn is not None and n - m >= COMPILED_MIN:
            xs0 = (m // B) * B
            # a block boundary near the middle: the halves are independent (a block's
            # sums start from zero), the second one leaves the state
            mid = ((xs0 + n) // 2 // B) * B
            split = n - m >= _PARALLEL_MIN and _POOL_WORKERS > 1 and m < mid
            for ed in self._edges:
                args = (B, self.L, ed.r, ed.fwd, ed.bwd, ed.Q, ed.G, ed.HB, ed.RB, ed.Hb,
                        ed.Tb, self.NB)
                if split:
                    fut = _pool().submit(kn.edge_blocks, self._x(mid, n), mid, mid, *args,
                                         0.0, 0.0)
                    kn.edge_blocks(self._x(xs0, mid), xs0, m, *args, ed.qc, ed.g)
                    ed.qc, ed.g = fut.result()
                else:
                    ed.qc, ed.g = kn.edge_blocks(self._x(xs0, n), xs0, m, *args, ed.qc,
                                                 ed.g)
            self._e_fill = n
            return
        while m < n:
            b, o = divmod(m, B)
            if o == 0 and n - m >= 2 * B:  # whole blocks at once: rows of a 2-D view
                nb = (n - m) // B
                x = self._x(m, m + nb * B).reshape(nb, B)
                half = nb // 2
                for ed in self._edges:
                    if nb * B >= _PARALLEL_MIN and _POOL_WORKERS > 1 and half:
                        fut = _pool().submit(ed.whole_blocks, x[half:], b + half)
                        ed.whole_blocks(x[:half], b)
                        ed.qc, ed.g = fut.result()
                    else:
                        ed.qc, ed.g = ed.whole_blocks(x, b)
                m += nb * B
                continue
            stop = min(n, (b + 1) * B)
            x = self._x(m, stop)
            for ed in self._edges:
                ed.part_block(x, m, o, self._x(b * B, stop) if stop == (b + 1) * B else None)
            m = stop
        self._e_fill = max(self._e_fill, n)

    def _edge_terms(self, j0: int, j1: int, hop: int, out: np.ndarray) -> None:
        K, B, L, NB = self.K, self.B, self.L, self.NB
        n = out.shape[1]
        kn = _kernels()
        if kn is not None and n >= COMPILED_MIN:
            for ed in self._edges:
                kn.edge_terms(j0, j1, hop, K, B, L, NB, ed.HB, ed.RB, ed.Q, ed.G, ed.Hb,
                              ed.Tb, ed.tA, ed.tB, ed.tG, ed.tC, ed.tD, ed.wh[:, 0].copy(),
                              ed.wt[:, 0].copy(), out)
            return
        j = np.arange(j0, j1 + 1, hop)
        o1 = j % B
        nbk = (j // B + 1) % NB
        span = j1 - j0 + 1
        for ed in self._edges:
            HB = _view(ed.HB, j0, span, L)[::hop]
            RB = _view(ed.RB, j0, span, L)[::hop]
            Q = _view(ed.Q, j0 + K - 1, span, L)[::hop]
            G = _view(ed.G, j0 + K - 1, span, L)[::hop]
            head = HB + ed.tA[o1] * ed.Hb[nbk]
            head += ed.tB[o1] * Q
            tail = ed.tG[o1] * G
            tail += ed.tC[o1] * ed.Tb[nbk]
            tail += ed.tD[o1] * RB
            out += ed.wh * head
            out += ed.wt * tail

    # -- prefix sums ---------------------------------------------------------------------
    def _start_chunk(self, cs: _Chunk, c: int) -> None:
        cs.c = c
        cs.fill = 0
        cs.x0 = float(self._x(c * self.C, c * self.C + 1)[0])

    def _extend_chunk(self, cs: _Chunk, upto: int) -> None:
        """Accumulate the chunk's samples up to (local) position upto."""
        f = cs.fill
        if upto <= f:
            return
        s = cs.c * self.C
        y = self._x(s + f, s + upto) - cs.x0
        n = upto - f
        P0 = cs.P0
        if self.line is None:
            t = y.copy() if f else y
        else:
            t = np.empty(n, dtype=complex)
            t.real = y
            np.multiply(y, self._ramp[f:upto], out=t.imag)
        if f:
            t[0] += P0[f]
        np.cumsum(t, out=P0[f + 1:upto + 1])
        for src, tables, prefixes in ((y, self._zpow, cs.Pf),
                                      (y * self._ramp[f:upto] if len(cs.Pt) else None,
                                       self._tzpow, cs.Pt)):
            for (zr, zi), P in zip(tables, prefixes, strict=True):
                t = np.empty(n, dtype=complex)
                np.multiply(src, zr[f:upto], out=t.real)
                np.multiply(src, zi[f:upto], out=t.imag)
                if f:
                    t[0] += P[f]
                np.cumsum(t, out=P[f + 1:upto + 1])
        cs.fill = upto

    def _project(self, cs: _Chunk, l0: int, l1: int, hop: int, out: np.ndarray) -> None:
        """out (3, n) = the prefix-sum part of windows l0 … l1 (local, step hop), the
        taps and the level; fixed order of operations (``one`` repeats it)."""
        K = self.K
        sl = slice(l0, l1 + 1, hop)
        sk = slice(l0 + K, l1 + 1 + K, hop)
        if self.line is None:
            np.multiply(self._c0, cs.P0[sk] - cs.P0[sl], out=out)
        else:
            sums = cs.P0[sk] - cs.P0[sl]
            p0 = sums.real
            np.multiply(self._c0, p0, out=out)
            out += self._cline * (self.delta0 * (sums.imag - self._line_offset[sl] * p0))
        diffs = []
        for (TA, TB), P in zip(self._fold, cs.Pf, strict=True):
            d = P[sk] - P[sl]
            dr, di = d.real, d.imag
            diffs.append((dr, di))
            out += dr * TA[:, sl]
            out += di * TB[:, sl]
        for (TA, TB), P, q in zip(self._tfold, cs.Pt, self._texp_of, strict=True):
            u = P[sk] - P[sl]
            lo = self._line_offset[sl]
            out += (u.real - lo * diffs[q][0]) * TA[:, sl]
            out += (u.imag - lo * diffs[q][1]) * TB[:, sl]
        if self.taps:
            s = cs.c * self.C
            xs = self._x(s + l0, s + l1 + K)
            for k, tap in enumerate(self.taps):
                y = xs[tap:tap + (l1 - l0) + 1:hop] - cs.x0
                out += self.tap_w[:, k:k + 1] * y
        out += cs.x0 * self.dsum

    # -- windows -------------------------------------------------------------------------
    def windows(self, j0: int, j1: int, hop: int = 1) -> np.ndarray:
        """Ẑ (3, n) of windows j0, j0 + hop, …, ≤ j1 (counted from the restart); every
        window must be complete (j1 + K ≤ samples written) and j0 must not go back
        before a window already computed (the chunk state only moves forward)."""
        n = len(range(j0, j1 + 1, hop))
        if not self.sliding:
            return self._direct(j0, j1, hop, n)
        out = np.empty((3, n))
        count = self.ring.count
        if self._edges:
            self._advance_edges(count)
        C = self.C
        jm = ((j0 + j1) // 2 // C) * C  # a chunk boundary near the middle
        jm += (j0 - jm) % hop
        if n >= _PARALLEL_MIN and _POOL_WORKERS > 1 and j0 < jm <= j1:
            # bulk (replay): the halves on two cores (numpy releases the GIL); the second
            # half starts a fresh chunk, so every window sees the same arithmetic
            if self._spare is None:
                self._spare = self._new_chunk_state()
            m = len(range(j0, jm, hop))
            spare = self._spare
            spare.c = -1
            fut = _pool().submit(self._chunks, spare, jm, j1, hop, count, out[:, m:])
            self._chunks(self._cs, j0, jm - hop, hop, count, out[:, :m])
            fut.result()
            self._cs, self._spare = spare, self._cs  # the last chunk's state goes on
            if self._edges:
                fut = _pool().submit(self._edge_terms, jm, j1, hop, out[:, m:])
                self._edge_terms(j0, jm - hop, hop, out[:, :m])
                fut.result()
            return out
        self._chunks(self._cs, j0, j1, hop, count, out)
        if self._edges:
            self._edge_terms(j0, j1, hop, out)
        return out

    def _chunks(self, cs: _Chunk, j0: int, j1: int, hop: int, count: int, out) -> None:
        C, K = self.C, self.K
        compiled = _kernels() is not None and out.shape[1] >= COMPILED_MIN
        pos = 0
        j = j0
        while j <= j1:
            c = j // C
            if c != cs.c:
                self._start_chunk(cs, c)
            hi = min(j1, (c + 1) * C - 1)
            hi -= (hi - j) % hop
            s = c * C
            m = (hi - j) // hop + 1
            if compiled:
                self._chunk_compiled(cs, s, min(count - s, C + K - 1), j - s, hi - s, hop,
                                     out[:, pos:pos + m])
            else:
                self._extend_chunk(cs, min(count - s, C + K - 1))
                self._project(cs, j - s, hi - s, hop, out[:, pos:pos + m])
            pos += m
            j = hi + hop

    def _chunk_compiled(self, cs: _Chunk, s: int, upto: int, l0: int, l1: int, hop: int,
                        out) -> None:
        kn = _kernels()
        line = self.line is not None
        P0r = self._k_dummy_r if line else cs.P0
        P0c = cs.P0 if line else self._k_dummy_c
        f = cs.fill
        if upto > f:
            kn.extend_chunk(self._x(s + f, s + upto), cs.x0, f, P0r, P0c, line, cs.Pf,
                            cs.Pt, self._ramp, self._k_zr, self._k_zi, self._k_tzr,
                            self._k_tzi)
            cs.fill = upto
        xs = self._x(s + l0, s + l1 + self.K) if self.taps else self._k_dummy_r
        args = (P0r, P0c, line, cs.Pf, cs.Pt, self._k_c0, self._k_cline, self.delta0,
                self._line_offset, self._k_TA, self._k_TB, self._k_tTA, self._k_tTB,
                self._k_texp_of, xs, self._k_taps, self._k_tap_w, cs.x0, self._k_dsum, out)
        if hop == 1:
            kn.project(l0, l1 - l0 + 1, self.K, *args)
        else:
            kn.project_strided(l0, l1, hop, self.K, *args)

    def one(self, j: int) -> tuple[float, float, float]:
        """(α̂_H, α̂_C, α̂_S) of window j, the newest (j + K = samples written), in Python
        floats: bitwise ``windows(j, j)[:, 0]`` (tested), at a fraction of its cost
        when samples arrive one at a time."""
        if not self.sliding:
            return tuple(self.windows(j, j)[:, 0].tolist())
        count = self.ring.count
        K, C = self.K, self.C
        if self._edges:
            if self._e_fill == count - 1:
                x = float(self.ring._x[self.ring._head + self.ring.capacity - 1])
                for ed in self._edges:
                    ed.one_sample(x, count - 1, self)
                self._e_fill = count
            else:
                self._advance_edges(count)
        c = j // C
        cs = self._cs
        if c != cs.c:
            self._start_chunk(cs, c)
        s = c * C
        need = min(count - s, C + K - 1)
        sc = self._scalars
        if sc is None:
            sc = self._scalars = _Scalars(self)
        if cs.fill == need - 1:
            sc.extend_one(self, cs)
        else:
            self._extend_chunk(cs, need)
        return sc.project_one(self, cs, j - s, j)

    def _direct(self, j0: int, j1: int, hop: int, n: int) -> np.ndarray:
        """General noise (no sliding structure): each window's weighted sum on its own,
        row by row (numpy's pairwise sum over each row: the same whatever the batch)."""
        K = self.K
        x = self._x(j0, j1 + K)
        W = np.lib.stride_tricks.sliding_window_view(x, K)[::hop][:n]
        out = np.empty((3, n))
        step = 256
        for a in range(0, n, step):
            b = min(n, a + step)
            for r in range(3):
                out[r, a:b] = np.multiply(W[a:b], self._D[r]).sum(axis=1)
        return out


class _Edge:
    """One edge root's block filters (mirrored per-sample arrays, per-block sums)."""

    def __init__(self, r, B, L, NB, wh, wt, **tables) -> None:
        self.r, self.B, self.L, self.NB = r, B, L, NB
        self.wh, self.wt = wh, wt
        self.wl = (wh[:, 0].tolist(), wt[:, 0].tolist())
        for k, v in tables.items():
            setattr(self, k, v)
        self.lists = {k: v.tolist() for k, v in tables.items()}
        self.HB, self.RB, self.Q, self.G = (np.zeros(2 * L) for _ in range(4))
        self.Hb, self.Tb = np.zeros(NB), np.zeros(NB)
        self.qc = 0.0  # Q at the last sample seen
        self.g = 0.0  # G at the last sample seen
        self._a = (1.0, -r)

    def whole_blocks(self, x2, b: int) -> tuple[float, float]:
        """Complete blocks b, b+1, … given as the rows of x2 (nb, B)."""
        nb, B = x2.shape
        L = self.L
        q = np.cumsum(x2 * self.fwd, axis=1)
        g = lfilter(_ONE, self._a, x2, axis=1)
        # the backward quantities on the blocks reversed once (bwd reversed is fwd: the
        # products and the order of the sums are those of _finish_block)
        xr = np.ascontiguousarray(x2[:, ::-1])
        hb = lfilter(_ONE, self._a, xr, axis=1)[:, ::-1]
        xr *= self.fwd
        rb = np.cumsum(xr, axis=1)[:, ::-1]
        p = (b * B) % L
        for arr, v in ((self.Q, q), (self.G, g), (self.HB, hb), (self.RB, rb)):
            _put(arr, p, v.reshape(-1), L)
        blocks = np.arange(b, b + nb) % self.NB
        self.Hb[blocks] = hb[:, 0]
        self.Tb[blocks] = g[:, -1]
        return float(q[-1, -1]), float(g[-1, -1])  # the state after the last block

    def part_block(self, x, m: int, o: int, whole) -> None:
        """Samples m … of one block (offset o); ``whole`` is the complete block when x
        completes it."""
        L = self.L
        t = x * self.fwd[o:o + x.size]
        if o:
            t[0] += self.qc
        q = np.cumsum(t)
        zi = np.array([self.r * self.g]) if o else np.zeros(1)
        g, _ = lfilter(_ONE, self._a, x, zi=zi)
        p = m % L
        _put(self.Q, p, q, L)
        _put(self.G, p, g, L)
        self.qc, self.g = float(q[-1]), float(g[-1])
        if whole is not None:
            self._finish_block(whole, m - o)

    def _finish_block(self, xb, start: int) -> None:
        L, B = self.L, self.B
        hb = lfilter(_ONE, self._a, xb[::-1])[::-1]
        rb = np.cumsum((xb * self.bwd)[::-1])[::-1]
        p = start % L
        _put(self.HB, p, hb, L)
        _put(self.RB, p, rb, L)
        b = start // B
        self.Hb[b % self.NB] = hb[0]
        self.Tb[b % self.NB] = self.g

    def one_sample(self, x: float, m: int, plan) -> None:
        """Sample m alone (pure Python: the operations of ``part_block``)."""
        B, L = self.B, self.L
        o = m % B
        if o:
            q = x * self.lists["fwd"][o] + self.qc
            g = x + self.r * self.g
        else:
            q = x * self.lists["fwd"][0]
            g = x
        p = m % L
        self.Q[p] = self.Q[p + L] = q
        self.G[p] = self.G[p + L] = g
        self.qc, self.g = q, g
        if o == B - 1:
            self._finish_block(plan._x(m - o, m + 1), m - o)


class _Scalars:
    """Python-float copies of a plan's tables and the per-window arithmetic of
    ``StreamPlan._project``/``_edge_terms`` for one window, operation for operation."""

    def __init__(self, plan: StreamPlan) -> None:
        self.c0 = plan._c0[:, 0].tolist()
        self.cline = None if plan._cline is None else plan._cline[:, 0].tolist()
        # per family: (TA rows, TB rows) as lists of lists (indexing a list is ~20× a
        # numpy item() call)
        self.fold = [(TA.tolist(), TB.tolist()) for TA, TB in plan._fold]
        self.tfold = [(TA.tolist(), TB.tolist()) for TA, TB in plan._tfold]
        self.zpow = [(zr.tolist(), zi.tolist()) for zr, zi in plan._zpow]
        self.tzpow = [(zr.tolist(), zi.tolist()) for zr, zi in plan._tzpow]
        self.ramp = plan._ramp.tolist()
        self.line_offset = plan._line_offset.tolist()
        self.dsum = plan.dsum[:, 0].tolist()
        self.tap_w = plan.tap_w.T.tolist() if plan.taps else []

    def extend_one(self, plan: StreamPlan, cs: _Chunk) -> None:
        f = cs.fill
        s = cs.c * plan.C
        x = plan._x(s + f, s + f + 1).item(0)
        y = x - cs.x0
        P0 = cs.P0
        if plan.line is None:
            P0[f + 1] = (P0.item(f) + y) if f else y
        else:
            t = complex(y, y * self.ramp[f])
            P0[f + 1] = (P0.item(f) + t) if f else t
        yr = y * self.ramp[f]
        for v, tables, prefixes in ((y, self.zpow, cs.Pf), (yr, self.tzpow, cs.Pt)):
            for (zr, zi), P in zip(tables, prefixes, strict=True):
                tr, ti = v * zr[f], v * zi[f]
                if f:
                    p = P.item(f)
                    P[f + 1] = complex(p.real + tr, p.imag + ti)
                else:
                    P[f + 1] = complex(tr, ti)
        cs.fill = f + 1

    def project_one(self, plan: StreamPlan, cs: _Chunk, l: int, j: int):
        lk = l + plan.K
        P0 = cs.P0
        c0 = self.c0
        if plan.line is None:
            p0 = P0.item(lk) - P0.item(l)
            a0, a1, a2 = c0[0] * p0, c0[1] * p0, c0[2] * p0
        else:
            sums = P0.item(lk) - P0.item(l)
            p0 = sums.real
            pl = plan.delta0 * (sums.imag - self.line_offset[l] * p0)
            cl = self.cline
            a0, a1, a2 = c0[0] * p0 + cl[0] * pl, c0[1] * p0 + cl[1] * pl, \
                c0[2] * p0 + cl[2] * pl
        diffs = []
        for (TA, TB), P in zip(self.fold, cs.Pf, strict=True):
            d = P.item(lk) - P.item(l)
            dr, di = d.real, d.imag
            diffs.append((dr, di))
            a0 += dr * TA[0][l]
            a1 += dr * TA[1][l]
            a2 += dr * TA[2][l]
            a0 += di * TB[0][l]
            a1 += di * TB[1][l]
            a2 += di * TB[2][l]
        if len(cs.Pt):
            lo = self.line_offset[l]
            for (TA, TB), P, q in zip(self.tfold, cs.Pt, plan._texp_of, strict=True):
                u = P.item(lk) - P.item(l)
                ur = u.real - lo * diffs[q][0]
                ui = u.imag - lo * diffs[q][1]
                a0 += ur * TA[0][l]
                a1 += ur * TA[1][l]
                a2 += ur * TA[2][l]
                a0 += ui * TB[0][l]
                a1 += ui * TB[1][l]
                a2 += ui * TB[2][l]
        x0 = cs.x0
        if plan.taps:
            s = cs.c * plan.C
            for tap, w in zip(plan.taps, self.tap_w, strict=True):
                y = plan._x(s + l + tap, s + l + tap + 1).item(0) - x0
                a0 += w[0] * y
                a1 += w[1] * y
                a2 += w[2] * y
        d = self.dsum
        a0 += x0 * d[0]
        a1 += x0 * d[1]
        a2 += x0 * d[2]
        if plan._edges:
            B, L = plan.B, plan.L
            o1 = j % B
            nb = (j // B + 1) % plan.NB
            pj = j % L
            pe = (j + plan.K - 1) % L
            for ed in plan._edges:
                t = ed.lists
                head = ed.HB.item(pj) + t["tA"][o1] * ed.Hb.item(nb)
                head = head + t["tB"][o1] * ed.Q.item(pe)
                tail = t["tG"][o1] * ed.G.item(pe)
                tail = tail + t["tC"][o1] * ed.Tb.item(nb)
                tail = tail + t["tD"][o1] * ed.RB.item(pj)
                wh, wt = ed.wl
                a0 += wh[0] * head
                a1 += wh[1] * head
                a2 += wh[2] * head
                a0 += wt[0] * tail
                a1 += wt[1] * tail
                a2 += wt[2] * tail
        return a0, a1, a2


def _stack(rows, n):
    return np.ascontiguousarray(np.vstack(rows)) if rows else np.zeros((0, n))


def _stack3(tabs, n):
    return np.ascontiguousarray(np.stack(tabs)) if tabs else np.zeros((0, 3, n))


def _fold(coef, columns, zback, scale):
    """(TA, TB) (3, C): a·(zi, zr)·scale + b·(zr, −zi)·scale for the family's columns
    (a: the Im column's coefficients, b: the Re column's)."""
    a = coef[:, columns[0]:columns[0] + 1]
    b = coef[:, columns[1]:columns[1] + 1]
    zr, zi = zback.real[None, :] * scale, zback.imag[None, :] * scale
    return np.ascontiguousarray(a * zi + b * zr), np.ascontiguousarray(a * zr - b * zi)


def _view(arr, a: int, n: int, L: int):
    """n consecutive positions from a of a mirrored array (length 2L)."""
    p = a % L
    return arr[p:p + n]


def _put(arr: np.ndarray, p: int, v: np.ndarray, L: int) -> None:
    """Write v at ring position p of a mirrored array (length 2L)."""
    m = v.size
    n1 = min(m, L - p)
    arr[p:p + n1] = v[:n1]
    arr[p + L:p + L + n1] = v[:n1]
    if n1 < m:
        arr[:m - n1] = v[n1:]
        arr[L:L + m - n1] = v[n1:]
