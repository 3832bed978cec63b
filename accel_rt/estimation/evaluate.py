"""The one evaluator of the window weights, Ẑ_j = D·x[j : j+K], and the finishing.

``Evaluator(plan, store)`` computes the windows of the samples in ``store`` (anything
with ``count``, ``capacity`` and ``span(a, b)``: the stream's ring buffer, or
:class:`ArrayStore` over an array for ``WindowEstimator.process``). It is
*batch-invariant*: the floats of window j depend on the samples and on j only, never on
how the stream was cut into calls — so ``process(x)``, the live loop fed a sample at a
time and a replay in bulk batches all give the same floats, bit for bit.

Backends — chosen in ONE place, :func:`backend` (and ``direct`` always compiled):

* ``"numpy"``: small batches (< ``COMPILED_MIN`` windows);
* ``"compiled"``: numba loops (``_kernels``) for bulk batches, halves on two threads
  past ``_PARALLEL_MIN``;
* ``one(j)``: Python floats, one window when samples arrive one at a time.

All three run the ORDER OF OPERATIONS below, operation for operation (tested equal bit
for bit); written down here once.

Sliding plans (``plan.sliding``). Windows are grouped in chunks of C (chunk c holds
windows cC … (c+1)C − 1; its level x0 is its first sample, y = x − x0). For window l
of a chunk (local index; j = cC + l) and each output row r:

1. ``acc = 0.0``;
2. for each term k of ``plan.terms`` in order (the column families: see
   :func:`accel_rt.estimation.plan._terms`, the one place that knows them):
   ``d = P_k[l+K] − P_k[l]`` (real and imaginary parts apart), where
   ``P_k[m+1] = P_k[m] + src_k[m]·zr_k[m]`` (and ``… + src_k[m]·zi_k[m]`` for the
   imaginary part), ``P_k[1] = src_k[0]·z_k[0]``, src = y or y·ramp[m] (the carry is
   extended sample by sample: ``cumsum`` is sequential, so extending a prefix gives the
   floats of computing it in one go);
   if the term has a base q: ``u = d − line_offset[l]·d_q`` (parts apart), else u = d;
   a real term: ``acc += u.re·wa_k[r]``; a complex term: with (cr, ci) = z_k^(1−l)
   (``zbr``, ``zbi``), ``er = u.re·cr − u.im·ci``, ``ei = u.re·ci + u.im·cr``, then
   ``acc += ei·wa_k[r]``, ``acc += er·wb_k[r]``;
3. for each tap t: ``acc += tap_w[r, t]·(x[j+t] − x0)``;
4. ``acc += x0·level[r]``;
5. for each edge root (white + AR(1)), with head, tail as below:
   ``acc += wh[r]·head``, then ``acc += wt[r]·tail``.

Extra linear rows (the rest of the full fit, the edge sums for the χ²: see
``WindowEstimator.chi2_plan``) are more rows of the same plan; the backends loop over
rows, so the first rows' floats do not change.

χ² sums (``Evaluator(plan, store, quad=Chi2Form)``), after the linear rows of each chunk
segment (numpy, or the compiled ``quad_extend``/``quad_project``: cumsum's sequential
adds and lfilter's one-pole step, so a prefix extends bit for bit): on
y = x − x0 of the chunk, S0[m+1] = S0[m] + v_m with v = y² (white, white + AR(1)) or
(y_q − ρ·y_(q−1))², q ≥ 1, v_0 = 0 (AR(1)); for white + AR(1) G_q = y_q + r·G_(q−1),
F_q = r·G_(q−1) (F_0 = 0) and S1 of y·F. Rows after the linear ones: x0, then
S0[l+K] − S0[l] (AR(1): S0[l+K] − S0[l+1], then y_l·y_l), for white + AR(1) also
S1[l+K] − S1[l] and F_l. ``chi2_finish`` turns them into χ² elementwise
(``_kernels.chi2_rows``, the one implementation).

Edges (root r, see ``NoiseModel.edge_roots``): the rows hold a·r^i + b·r^(K−1−i), i.e.
head(j) = Σ_{i<K} r^i x_{j+i}, tail(j) = Σ_{i<K} r^(K−1−i) x_{j+i}, on blocks of
B = ⌊K/2⌋ samples counted from the restart. A window spans part of block b1 = ⌊j/B⌋
(from offset o1 = j mod B), all of block b1+1 and the first o3 + 1 samples of block
b1+2 (o3 = o1 + K − 2B − 1 ∈ {o1−1, o1}):

    head(j) = (HB[j] + tA[o1]·Hblk[b1+1]) + tB[o1]·Q[j+K−1]
    tail(j) = (tG[o1]·G[j+K−1] + tC[o1]·Tblk[b1+1]) + tD[o1]·RB[j]

with, inside each block, HB the backward one-pole filter, RB the backward sum of
r^(end−i)·x_i, Q the forward sum of r^(i−start)·x_i, G the forward one-pole filter, and
per block Hblk = HB at its start, Tblk = G at its end (computed once, when the block is
complete). Every term is a sum of decaying terms (no cancellation, no growth).

General noise (no sliding structure): each window's ``Σ_i D[r, i]·x[j+i]``, i
ascending from 0.0, always on the compiled backend (one order whatever the batch).

Finishing (§5 steps 4–5, :class:`Finisher`): c² = c·c, s² = s·s, amplitude √(c² + s²),
Δα_H = c·F(c², s²) + s·G(c², s²) (nested Horner, ``OddPolynomial``), α̂_0H = α̂_H − Δα_H,
acceleration = α̂_0H·K_α; phase = atan2(s, c) (numpy's on arrays).

Pure math on the store's samples; no I/O. Nothing is compiled at import: the kernels
are loaded through ``accel_rt.jit.load_compiled`` at their first use.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Protocol

import numpy as np
from scipy.signal import lfilter

from .plan import WeightPlan

__all__ = [
    "Evaluator",
    "ArrayStore",
    "SampleStore",
    "Finisher",
    "backend",
    "kernels",
    "COMPILED_MIN",
    "chi2_finish",
    "two_threads",
    "submit",
]

#: Batches of at least this many windows (or samples) take the compiled loops (set it
#: huge to force the numpy path; tests compare the two).
COMPILED_MIN = 4096
# Batches of at least this many windows (replay, process) are split over two threads.
_PARALLEL_MIN = 1 << 16
_POOL_WORKERS = min(2, os.cpu_count() or 1)
_POOL = None
_ONE = np.ones(1)
_QUAD_KIND = {"white": 0, "ar1": 1, "white_ar1": 2}
_KERNELS = None


def kernels():
    """The compiled kernels module (compiled or loaded from the cache on first use)."""
    global _KERNELS
    if _KERNELS is None:
        from ..jit import COMPILED_MODULES, load_compiled

        name = "accel_rt.estimation._kernels"
        _KERNELS = load_compiled(name, COMPILED_MODULES[name])
    return _KERNELS


def backend(n: int) -> str:
    """The backend for a batch of n windows (or samples): the one place it is chosen."""
    return "compiled" if n >= COMPILED_MIN else "numpy"


def _split(n: int) -> bool:
    """Whether a batch of n is worth two threads."""
    return n >= _PARALLEL_MIN and _POOL_WORKERS > 1


def two_threads(n: int) -> bool:
    """Whether a batch of n windows is worth splitting over two threads (the evaluator's
    own rule, for callers that split a larger job: ``WindowEstimator.process``)."""
    return _split(n)


def submit(fn, *args):
    """Run fn(*args) on the evaluator's thread pool (a Future): for a caller's half of a
    split job; its inner batches must be below the split size (no nested waits)."""
    return _pool().submit(fn, *args)


def _pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=_POOL_WORKERS, thread_name_prefix="evaluate")
    return _POOL


class SampleStore(Protocol):
    """What the evaluator reads samples through: ``count`` samples written since the
    last clear, the newest ``capacity`` of them kept, ``span(a, b)`` samples a … b−1 as
    a float64 view (count − capacity ≤ a ≤ b ≤ count)."""

    count: int
    capacity: int

    def span(self, a: int, b: int) -> np.ndarray: ...


class ArrayStore:
    """A :class:`SampleStore` over an array already in memory, revealed ``count``
    samples at a time; ``capacity`` bounds what the evaluator keeps per sample (its
    edge filters' arrays), not the array."""

    def __init__(self, x: np.ndarray, capacity: int) -> None:
        self.x = x
        self.capacity = int(capacity)
        self.count = 0

    def span(self, a: int, b: int) -> np.ndarray:
        return self.x[a:b]


class _Chunk:
    """Prefix sums of one chunk: P (terms, C+K+1), chunk index c, samples in, level x0;
    for the χ² sums (``quad``): S (sums, C+K+1), F (the one-pole, C+K), their fill and
    carries (the last y, the last one-pole value G)."""

    __slots__ = ("P", "c", "fill", "x0", "S", "F", "qfill", "ylast", "glast")

    def __init__(self, P, quad=None, C=0, K=0) -> None:
        self.P = P
        self.c, self.fill, self.x0 = -1, 0, 0.0
        self.qfill, self.ylast, self.glast = 0, 0.0, 0.0
        if quad is not None:
            self.S = np.zeros((2, C + K + 1))
            self.F = np.zeros(C + K)


class Evaluator:
    """D·x for the windows of the samples in ``store``, counted from its last clear.

    ``windows(j0, j1, hop)`` vectorized (numpy or compiled, by batch size); ``one(j)``
    the newest window when samples come one at a time (Python floats); ``restart()``
    after the store was cleared. Chunk and edge state only move forward: j0 must not go
    back before a window already computed.
    """

    def __init__(self, plan: WeightPlan, store: SampleStore, quad=None) -> None:
        self.plan = plan
        self.store = store
        self.K = K = plan.K
        self.quad = quad
        self._lin = plan.rows
        self.rows = plan.rows + (0 if quad is None else quad.n_rows)
        self.sliding = plan.sliding
        if quad is not None and not plan.sliding:
            raise NotImplementedError(
                "the χ² sums need a sliding plan (white, AR(1) or white + AR(1) noise); "
                "for general noise compute χ² window by window (Chi2Form.window)"
            )
        self._edges = []
        self._e_fill = 0
        self._cs = None
        if not self.sliding:
            self._D = np.ascontiguousarray(plan.weights)
            return
        self.C = C = plan.chunk
        terms = plan.terms
        self.n_terms = len(terms)
        self.taps = plan.taps.tolist()
        self._cs = self._new_chunk()  # the chunk being filled
        self._spare = None  # a second one for a parallel worker (bulk only)
        # the terms' tables stacked for the compiled path (real terms: zi, wb, zb zero)
        n = C + K
        self._k_source = np.asarray([t.source for t in terms], dtype=np.int64)
        self._k_real = np.asarray([t.real for t in terms], dtype=np.bool_)
        self._k_base = np.asarray([t.base for t in terms], dtype=np.int64)
        self._k_wa = np.ascontiguousarray(np.stack([t.wa for t in terms]))
        self._k_wb = np.ascontiguousarray(
            np.stack([np.zeros_like(t.wa) if t.real else t.wb for t in terms])
        )
        self._k_zr = np.ascontiguousarray(np.stack([t.zr for t in terms]))
        self._k_zi = np.ascontiguousarray(
            np.stack([np.zeros(n) if t.real else t.zi for t in terms])
        )
        self._k_zbr = np.ascontiguousarray(
            np.stack([np.zeros(C) if t.real else t.zbr for t in terms])
        )
        self._k_zbi = np.ascontiguousarray(
            np.stack([np.zeros(C) if t.real else t.zbi for t in terms])
        )
        self._k_tap_w = np.ascontiguousarray(plan.tap_w)
        self._k_dummy = np.zeros(1)
        self._ramp_used = bool(np.any(self._k_source == 1))
        self.B = B = plan.B
        self.L = L = store.capacity
        self.NB = NB = L // B + 4
        self._edges = [_Edge(e, B, L, NB) for e in plan.edges]
        self._scalars = None  # Python-float copies of the tables, built on the first one()

    # -- state ---------------------------------------------------------------------------
    def _new_chunk(self) -> _Chunk:
        P = np.zeros((self.n_terms, self.C + self.K + 1), dtype=complex)
        return _Chunk(P, self.quad, self.C, self.K)

    def restart(self) -> None:
        """Start again from sample 0 (the store was cleared)."""
        if self._cs is not None:
            self._cs.c = -1
            self._cs.fill = 0
            self._cs.qfill = 0
        self._e_fill = 0

    def start_at(self, m: int) -> None:
        """Begin the edge filters at sample m, a multiple of the block length B, instead
        of 0, for an evaluator whose windows all start at or after m (a split replay's
        piece, which never reads the samples before m): a block's sums start from zero,
        so its windows get the floats of an evaluator that saw every sample. Chunks need
        nothing: each starts from its own first sample."""
        m = int(m)
        if self.sliding and self._edges and m % self.B:
            raise ValueError(f"start_at({m}): not a multiple of the edge block length {self.B}")
        self._e_fill = m

    # -- edges ---------------------------------------------------------------------------
    def _advance_edges(self, n: int) -> None:
        """Feed samples _e_fill … n−1 to the block filters."""
        m = self._e_fill
        B = self.B
        span = self.store.span
        if backend(n - m) == "compiled":
            kn = kernels()
            xs0 = (m // B) * B
            # a block boundary near the middle: the halves are independent (a block's
            # sums start from zero), the second one leaves the state
            mid = ((xs0 + n) // 2 // B) * B
            split = _split(n - m) and m < mid
            for ed in self._edges:
                e = ed.root
                args = (
                    B,
                    self.L,
                    e.r,
                    e.fwd,
                    e.bwd,
                    ed.Q,
                    ed.G,
                    ed.HB,
                    ed.RB,
                    ed.Hb,
                    ed.Tb,
                    self.NB,
                )
                if split:
                    fut = _pool().submit(kn.edge_blocks, span(mid, n), mid, mid, *args, 0.0, 0.0)
                    kn.edge_blocks(span(xs0, mid), xs0, m, *args, ed.qc, ed.g)
                    ed.qc, ed.g = fut.result()
                else:
                    ed.qc, ed.g = kn.edge_blocks(span(xs0, n), xs0, m, *args, ed.qc, ed.g)
            self._e_fill = n
            return
        while m < n:
            b, o = divmod(m, B)
            if o == 0 and n - m >= 2 * B:  # whole blocks at once: rows of a 2-D view
                nb = (n - m) // B
                x = span(m, m + nb * B).reshape(nb, B)
                half = nb // 2
                for ed in self._edges:
                    if _split(nb * B) and half:
                        fut = _pool().submit(ed.whole_blocks, x[half:], b + half)
                        ed.whole_blocks(x[:half], b)
                        ed.qc, ed.g = fut.result()
                    else:
                        ed.qc, ed.g = ed.whole_blocks(x, b)
                m += nb * B
                continue
            stop = min(n, (b + 1) * B)
            x = span(m, stop)
            for ed in self._edges:
                ed.part_block(x, m, o, span(b * B, stop) if stop == (b + 1) * B else None)
            m = stop
        self._e_fill = max(self._e_fill, n)

    def _edge_terms(self, j0: int, j1: int, hop: int, out: np.ndarray) -> None:
        K, B, L, NB = self.K, self.B, self.L, self.NB
        out = out[: self._lin]
        n = out.shape[1]
        if backend(n) == "compiled":
            kn = kernels()
            for ed in self._edges:
                e = ed.root
                kn.edge_terms(
                    j0,
                    j1,
                    hop,
                    K,
                    B,
                    L,
                    NB,
                    ed.HB,
                    ed.RB,
                    ed.Q,
                    ed.G,
                    ed.Hb,
                    ed.Tb,
                    e.tA,
                    e.tB,
                    e.tG,
                    e.tC,
                    e.tD,
                    e.wh,
                    e.wt,
                    out,
                )
            return
        j = np.arange(j0, j1 + 1, hop)
        o1 = j % B
        nbk = (j // B + 1) % NB
        span = j1 - j0 + 1
        for ed in self._edges:
            e = ed.root
            HB = _view(ed.HB, j0, span, L)[::hop]
            RB = _view(ed.RB, j0, span, L)[::hop]
            Q = _view(ed.Q, j0 + K - 1, span, L)[::hop]
            G = _view(ed.G, j0 + K - 1, span, L)[::hop]
            head = HB + e.tA[o1] * ed.Hb[nbk]
            head += e.tB[o1] * Q
            tail = e.tG[o1] * G
            tail += e.tC[o1] * ed.Tb[nbk]
            tail += e.tD[o1] * RB
            out += e.wh[:, None] * head
            out += e.wt[:, None] * tail

    # -- prefix sums ---------------------------------------------------------------------
    def _start_chunk(self, cs: _Chunk, c: int) -> None:
        cs.c = c
        cs.fill = 0
        cs.qfill = 0
        cs.x0 = float(self.store.span(c * self.C, c * self.C + 1)[0])

    def _extend_chunk(self, cs: _Chunk, upto: int) -> None:
        """Accumulate the chunk's samples up to (local) position upto (numpy)."""
        f = cs.fill
        if upto <= f:
            return
        s = cs.c * self.C
        y = self.store.span(s + f, s + upto) - cs.x0
        n = upto - f
        srcs = (y, y * self.plan.ramp[f:upto] if self._ramp_used else None)
        for k, t in enumerate(self.plan.terms):
            src = srcs[t.source]
            P = cs.P[k]
            if t.real:
                v = np.multiply(src, t.zr[f:upto])
                if f:
                    v[0] += P[f].real
                np.cumsum(v, out=P.real[f + 1 : upto + 1])
            else:
                v = np.empty(n, dtype=complex)
                np.multiply(src, t.zr[f:upto], out=v.real)
                np.multiply(src, t.zi[f:upto], out=v.imag)
                if f:
                    v[0] += P[f]
                np.cumsum(v, out=P[f + 1 : upto + 1])
        cs.fill = upto

    def _project(self, cs: _Chunk, l0: int, l1: int, hop: int, out: np.ndarray) -> None:
        """out (rows, n) = steps 1–4 for windows l0 … l1 of the chunk (local, step hop)."""
        K = self.K
        plan = self.plan
        sl = slice(l0, l1 + 1, hop)
        sk = slice(l0 + K, l1 + 1 + K, hop)
        out[...] = 0.0
        lo = plan.line_offset[sl]
        diffs = []
        for k, t in enumerate(plan.terms):
            d = cs.P[k, sk] - cs.P[k, sl]
            dr, di = d.real, (None if t.real else d.imag)
            diffs.append((dr, di))
            if t.base >= 0:
                br, bi = diffs[t.base]
                dr = dr - lo * br
                if di is not None:
                    di = di - lo * bi
            if di is None:
                out += dr * t.wa[:, None]
            else:
                zbr, zbi = t.zbr[sl], t.zbi[sl]
                er = dr * zbr - di * zbi
                ei = dr * zbi + di * zbr
                out += ei * t.wa[:, None]
                out += er * t.wb[:, None]
        if self.taps:
            s = cs.c * self.C
            xs = self.store.span(s + l0, s + l1 + K)
            for k, tap in enumerate(self.taps):
                y = xs[tap : tap + (l1 - l0) + 1 : hop] - cs.x0
                out += plan.tap_w[:, k : k + 1] * y
        out += cs.x0 * plan.level[:, None]

    def _chunk_compiled(
        self, cs: _Chunk, s: int, upto: int, l0: int, l1: int, hop: int, out
    ) -> None:
        kn = kernels()
        f = cs.fill
        if upto > f:
            kn.extend_chunk(
                self.store.span(s + f, s + upto),
                cs.x0,
                f,
                cs.P,
                self._k_source,
                self._k_real,
                self._k_zr,
                self._k_zi,
                self.plan.ramp,
            )
            cs.fill = upto
        xs = self.store.span(s + l0, s + l1 + self.K) if self.taps else self._k_dummy
        args = (
            cs.P,
            self._k_real,
            self._k_base,
            self.plan.line_offset,
            self._k_wa,
            self._k_wb,
            self._k_zbr,
            self._k_zbi,
            xs,
            self.plan.taps,
            self._k_tap_w,
            cs.x0,
            self.plan.level,
            out,
        )
        if hop == 1:
            kn.project(l0, l1 - l0 + 1, self.K, *args)
        else:
            kn.project_strided(l0, l1, hop, self.K, *args)

    # -- windows -------------------------------------------------------------------------
    def windows(self, j0: int, j1: int, hop: int = 1, out: np.ndarray | None = None):
        """Ẑ (rows, n) of windows j0, j0 + hop, …, ≤ j1 (counted from the restart), into
        ``out`` when given; every window must be complete (j1 + K ≤ store.count) and its
        samples still in the store."""
        n = len(range(j0, j1 + 1, hop))
        if out is None:
            out = np.empty((self.rows, n))
        if not self.sliding:
            self._direct(j0, j1, hop, out)
            return out
        count = self.store.count
        if self._edges:
            self._advance_edges(count)
        C = self.C
        jm = ((j0 + j1) // 2 // C) * C  # a chunk boundary near the middle
        jm += (j0 - jm) % hop
        if _split(n) and j0 < jm <= j1:
            # bulk: the halves on two cores (numpy and the kernels release the GIL); the
            # second half starts a fresh chunk, so every window sees the same arithmetic
            if self._spare is None:
                self._spare = self._new_chunk()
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
        compiled = backend(out.shape[1]) == "compiled"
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
            lin = out[: self._lin, pos : pos + m]
            upto = min(count - s, C + K - 1)
            if compiled:
                self._chunk_compiled(cs, s, upto, j - s, hi - s, hop, lin)
            else:
                self._extend_chunk(cs, upto)
                self._project(cs, j - s, hi - s, hop, lin)
            if self.quad is not None:
                qout = out[self._lin :, pos : pos + m]
                if compiled:
                    self._quad_compiled(cs, s, upto, j - s, hi - s, hop, qout)
                else:
                    self._quad_extend(cs, upto)
                    self._quad_project(cs, j - s, hi - s, hop, qout)
            pos += m
            j = hi + hop

    # -- χ² sums (numpy; ``_quad_compiled`` the same floats in one compiled pass) ---------
    def _quad_extend(self, cs: _Chunk, upto: int) -> None:
        """The chunk's χ² prefix sums up to (local) position upto: S[0] of y² (white,
        white + AR(1)) or of (y_q − ρ·y_(q−1))² (AR(1), q ≥ 1), and for white + AR(1)
        the one-pole F_q = r·G_(q−1), G_q = y_q + r·G_(q−1), and S[1] of y·F."""
        f = cs.qfill
        if upto <= f:
            return
        q = self.quad
        s = cs.c * self.C
        y = self.store.span(s + f, s + upto) - cs.x0
        S = cs.S
        if q.kind == "ar1":
            prev = np.empty_like(y)
            prev[0] = cs.ylast
            prev[1:] = y[:-1]
            e = y - q.rho * prev
            if not f:
                e[0] = 0.0
            v = e * e
        else:
            v = y * y
        if f:
            v[0] += S[0, f]
        np.cumsum(v, out=S[0, f + 1 : upto + 1])
        if q.kind == "white_ar1":
            r = q.r
            G = lfilter(_ONE, (1.0, -r), y, zi=np.array([r * cs.glast]) if f else np.zeros(1))[0]
            F = cs.F[f:upto]
            F[0] = r * cs.glast if f else 0.0
            np.multiply(G[:-1], r, out=F[1:])
            v = y * F
            if f:
                v[0] += S[1, f]
            np.cumsum(v, out=S[1, f + 1 : upto + 1])
            cs.glast = float(G[-1])
        cs.ylast = float(y[-1])
        cs.qfill = upto

    def _quad_compiled(
        self, cs: _Chunk, s: int, upto: int, l0: int, l1: int, hop: int, out
    ) -> None:
        """``_quad_extend`` and ``_quad_project`` in the compiled loops (the same floats)."""
        f = cs.qfill
        q = self.quad
        kind = _QUAD_KIND[q.kind]
        if upto > f:
            kn = kernels()
            cs.ylast, cs.glast = kn.quad_extend(
                self.store.span(s + f, s + upto),
                cs.x0,
                f,
                kind,
                float(getattr(q, "rho", 0.0)),
                float(getattr(q, "r", 0.0)),
                cs.S,
                cs.F,
                cs.ylast,
                cs.glast,
            )
            cs.qfill = upto
        if hop != 1:
            self._quad_project(cs, l0, l1, hop, out)
            return
        xs = self.store.span(s + l0, s + l1 + 1) if kind == 1 else self._k_dummy
        kernels().quad_project(cs.S, cs.F, xs, cs.x0, l0, self.K, kind, out)

    def _quad_project(self, cs: _Chunk, l0: int, l1: int, hop: int, out: np.ndarray) -> None:
        """The χ² rows of windows l0 … l1 of the chunk (see ``Chi2Form.ROWS``)."""
        K, S, q = self.K, cs.S, self.quad
        sl = slice(l0, l1 + 1, hop)
        sk = slice(l0 + K, l1 + 1 + K, hop)
        out[0] = cs.x0
        if q.kind == "ar1":
            np.subtract(S[0, sk], S[0, l0 + 1 : l1 + 2 : hop], out=out[1])
            s = cs.c * self.C
            y = self.store.span(s + l0, s + l1 + 1)[::hop] - cs.x0
            np.multiply(y, y, out=out[2])
        else:
            np.subtract(S[0, sk], S[0, sl], out=out[1])
        if q.kind == "white_ar1":
            np.subtract(S[1, sk], S[1, sl], out=out[2])
            out[3] = cs.F[sl]

    def one(self, j: int) -> tuple[float, ...]:
        """Ẑ of window j, the newest (j + K = store.count), in Python floats: bitwise
        ``windows(j, j)[:, 0]`` (tested), at a fraction of its cost when samples arrive
        one at a time."""
        if not self.sliding:
            return tuple(self.windows(j, j)[:, 0].tolist())
        store = self.store
        count = store.count
        K, C = self.K, self.C
        if self._edges:
            if self._e_fill == count - 1:
                x = store.span(count - 1, count).item(0)
                for ed in self._edges:
                    ed.one_sample(x, count - 1, store)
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
            sc.extend_one(cs)
        else:
            self._extend_chunk(cs, need)
        if self.quad is None:
            return sc.project_one(cs, j - s, j)
        if cs.qfill == need - 1:
            sc.quad_extend_one(cs)
        else:
            self._quad_extend(cs, need)
        return sc.project_rows(cs, j - s, j) + sc.quad_row(cs, j - s)

    def _direct(self, j0: int, j1: int, hop: int, out: np.ndarray) -> None:
        """General noise: each window's weighted sum on its own (compiled, i ascending)."""
        x = self.store.span(j0, j1 + self.K)
        kn = kernels()
        n = out.shape[1]
        if _split(n):
            h = n // 2
            fut = _pool().submit(kn.direct, x[h * hop :], self._D, hop, out[:, h:])
            kn.direct(x, self._D, hop, out[:, :h])
            fut.result()
        else:
            kn.direct(x, self._D, hop, out)


class _Edge:
    """One edge root's block filters (mirrored per-sample arrays of 2L, per-block sums)."""

    def __init__(self, root, B, L, NB) -> None:
        self.root = root
        self.r, self.B, self.L, self.NB = root.r, B, L, NB
        self.wl = (root.wh.tolist(), root.wt.tolist())
        self.lists = {k: getattr(root, k).tolist() for k in ("tA", "tB", "tG", "tC", "tD", "fwd")}
        self.HB, self.RB, self.Q, self.G = (np.zeros(2 * L) for _ in range(4))
        self.Hb, self.Tb = np.zeros(NB), np.zeros(NB)
        self.qc = 0.0  # Q at the last sample seen
        self.g = 0.0  # G at the last sample seen
        self._a = (1.0, -root.r)

    def whole_blocks(self, x2, b: int) -> tuple[float, float]:
        """Complete blocks b, b+1, … given as the rows of x2 (nb, B)."""
        nb, B = x2.shape
        L = self.L
        fwd = self.root.fwd
        q = np.cumsum(x2 * fwd, axis=1)
        g = lfilter(_ONE, self._a, x2, axis=1)
        # the backward quantities on the blocks reversed once (bwd reversed is fwd: the
        # products and the order of the sums are those of _finish_block)
        xr = np.ascontiguousarray(x2[:, ::-1])
        hb = lfilter(_ONE, self._a, xr, axis=1)[:, ::-1]
        xr *= fwd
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
        t = x * self.root.fwd[o : o + x.size]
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
        rb = np.cumsum((xb * self.root.bwd)[::-1])[::-1]
        p = start % L
        _put(self.HB, p, hb, L)
        _put(self.RB, p, rb, L)
        b = start // B
        self.Hb[b % self.NB] = hb[0]
        self.Tb[b % self.NB] = self.g

    def one_sample(self, x: float, m: int, store) -> None:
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
            self._finish_block(store.span(m - o, m + 1), m - o)


class _Scalars:
    """Python-float copies of an evaluator's tables and the per-window arithmetic of
    ``Evaluator._project``/``_edge_terms`` for one window, operation for operation
    (rows unrolled: locals are several times faster than list items here)."""

    def __init__(self, ev: Evaluator) -> None:
        plan = ev.plan
        self.ev = ev
        self.n_rows = R = plan.rows
        # any number of rows (``project_rows``: the χ² plan's full fit and edge sums)
        # per term: (source, real, base, wa, wb, zbr, zbi) — coefficients as lists
        self.rterms = [
            (
                t.source,
                t.real,
                t.base,
                t.wa.tolist(),
                None if t.real else t.wb.tolist(),
                None if t.real else t.zbr.tolist(),
                None if t.real else t.zbi.tolist(),
            )
            for t in plan.terms
        ]
        self.zero_rows = [0.0] * R
        self.level_rows = plan.level.tolist()
        self.tap_rows = plan.tap_w.T.tolist() if ev.taps else []  # per tap: R weights
        self.edge_w = [(ed.root.wh[:R].tolist(), ed.root.wt[:R].tolist()) for ed in ev._edges]
        q = ev.quad
        if q is not None:
            self.qkind = q.kind
            self.rho = float(getattr(q, "rho", 0.0))
            self.qr = float(getattr(q, "r", 0.0))
        # below: the tables of ``extend_one`` and, unrolled, of ``project_one`` (3 rows)
        # per term: (source, real, base, zr, zi, wa0, wa1, wa2, wb0, wb1, wb2, zbr, zbi)
        # as lists and floats (indexing a list is ~20× a numpy item() call)
        self.terms = [
            (
                t.source,
                t.real,
                t.base,
                t.zr.tolist(),
                None if t.real else t.zi.tolist(),
                *t.wa[:3].tolist(),
                *([None] * 3 if t.real else t.wb[:3].tolist()),
                None if t.real else t.zbr.tolist(),
                None if t.real else t.zbi.tolist(),
            )
            for t in plan.terms
        ]
        self.ramp = plan.ramp.tolist()
        self.line_offset = plan.line_offset.tolist()
        self.level = plan.level.tolist()
        self.taps = list(zip(ev.taps, plan.tap_w.T.tolist(), strict=True)) if ev.taps else []

    def extend_one(self, cs: _Chunk) -> None:
        ev = self.ev
        f = cs.fill
        s = cs.c * ev.C
        y = ev.store.span(s + f, s + f + 1).item(0) - cs.x0
        srcs = (y, y * self.ramp[f])
        P = cs.P
        for k, t in enumerate(self.terms):
            v = srcs[t[0]]
            tr = v * t[3][f]
            if t[1]:
                P[k, f + 1] = (P.item(k, f).real + tr) if f else tr
            else:
                ti = v * t[4][f]
                if f:
                    p = P.item(k, f)
                    P[k, f + 1] = complex(p.real + tr, p.imag + ti)
                else:
                    P[k, f + 1] = complex(tr, ti)
        cs.fill = f + 1

    def project_one(self, cs: _Chunk, l: int, j: int):
        ev = self.ev
        K = ev.K
        lk = l + K
        P = cs.P
        a0 = a1 = a2 = 0.0
        diffs = []
        lo = self.line_offset[l]
        for k, (_, real, base, _, _, wa0, wa1, wa2, wb0, wb1, wb2, zbr, zbi) in enumerate(
            self.terms
        ):
            a, b = P.item(k, lk), P.item(k, l)
            dr = a.real - b.real
            if real:
                diffs.append((dr, None))
                if base >= 0:
                    dr = dr - lo * diffs[base][0]
                a0 += dr * wa0
                a1 += dr * wa1
                a2 += dr * wa2
            else:
                di = a.imag - b.imag
                diffs.append((dr, di))
                if base >= 0:
                    br, bi = diffs[base]
                    dr = dr - lo * br
                    di = di - lo * bi
                cr, ci = zbr[l], zbi[l]
                er = dr * cr - di * ci
                ei = dr * ci + di * cr
                a0 += ei * wa0
                a0 += er * wb0
                a1 += ei * wa1
                a1 += er * wb1
                a2 += ei * wa2
                a2 += er * wb2
        x0 = cs.x0
        if self.taps:
            s = cs.c * ev.C
            xs = ev.store.span(s + l, s + l + K)
            for tap, w in self.taps:
                y = xs.item(tap) - x0
                a0 += w[0] * y
                a1 += w[1] * y
                a2 += w[2] * y
        lv = self.level
        a0 += x0 * lv[0]
        a1 += x0 * lv[1]
        a2 += x0 * lv[2]
        if ev._edges:
            B, L = ev.B, ev.L
            o1 = j % B
            nb = (j // B + 1) % ev.NB
            pj = j % L
            pe = (j + K - 1) % L
            for ed in ev._edges:
                t = ed.lists
                head = ed.HB.item(pj) + t["tA"][o1] * ed.Hb.item(nb)
                head = head + t["tB"][o1] * ed.Q.item(pe)
                tail = t["tG"][o1] * ed.G.item(pe)
                tail = tail + t["tC"][o1] * ed.Tb.item(nb)
                tail = tail + t["tD"][o1] * ed.RB.item(pj)
                wh, wt = ed.wl
                a0 += wh[0] * head
                a0 += wt[0] * tail
                a1 += wh[1] * head
                a1 += wt[1] * tail
                a2 += wh[2] * head
                a2 += wt[2] * tail
        return a0, a1, a2

    def project_rows(self, cs: _Chunk, l: int, j: int) -> tuple:
        """``project_one`` for any number of rows: the same operations, each row's in
        the same order (a list comprehension per step: one Python loop over the rows)."""
        ev = self.ev
        K = ev.K
        lk = l + K
        P = cs.P
        acc = self.zero_rows
        diffs = []
        lo = ev.plan.line_offset.item(l)
        for k, (_, real, base, wa, wb, zbr, zbi) in enumerate(self.rterms):
            a, b = P.item(k, lk), P.item(k, l)
            dr = a.real - b.real
            if real:
                diffs.append((dr, None))
                if base >= 0:
                    dr = dr - lo * diffs[base][0]
                acc = [v + dr * w for v, w in zip(acc, wa, strict=True)]
            else:
                di = a.imag - b.imag
                diffs.append((dr, di))
                if base >= 0:
                    br, bi = diffs[base]
                    dr = dr - lo * br
                    di = di - lo * bi
                cr, ci = zbr[l], zbi[l]
                er = dr * cr - di * ci
                ei = dr * ci + di * cr
                acc = [(v + ei * ca) + er * cb for v, ca, cb in zip(acc, wa, wb, strict=True)]
        x0 = cs.x0
        if self.tap_rows:
            s = cs.c * ev.C
            xs = ev.store.span(s + l, s + l + K)
            for tap, w in zip(ev.taps, self.tap_rows, strict=True):
                y = xs.item(tap) - x0
                acc = [v + wr * y for v, wr in zip(acc, w, strict=True)]
        acc = [v + x0 * lv for v, lv in zip(acc, self.level_rows, strict=True)]
        if ev._edges:
            B, L = ev.B, ev.L
            o1 = j % B
            nb = (j // B + 1) % ev.NB
            pj = j % L
            pe = (j + K - 1) % L
            for ed, (wh, wt) in zip(ev._edges, self.edge_w, strict=True):
                t = ed.lists
                head = ed.HB.item(pj) + t["tA"][o1] * ed.Hb.item(nb)
                head = head + t["tB"][o1] * ed.Q.item(pe)
                tail = t["tG"][o1] * ed.G.item(pe)
                tail = tail + t["tC"][o1] * ed.Tb.item(nb)
                tail = tail + t["tD"][o1] * ed.RB.item(pj)
                acc = [(v + h * head) + u * tail for v, h, u in zip(acc, wh, wt, strict=True)]
        return tuple(acc)

    # -- χ² sums, one sample (the operations of ``Evaluator._quad_extend``) ---------------
    def quad_extend_one(self, cs: _Chunk) -> None:
        ev = self.ev
        f = cs.qfill
        s = cs.c * ev.C
        y = ev.store.span(s + f, s + f + 1).item(0) - cs.x0
        S = cs.S
        if self.qkind == "ar1":
            e = y - self.rho * cs.ylast
            v = e * e if f else 0.0
        else:
            v = y * y
        S[0, f + 1] = (S.item(0, f) + v) if f else v
        if self.qkind == "white_ar1":
            r = self.qr
            if f:
                zi = r * cs.glast
                g = 1.0 * y + zi  # lfilter's y = b0·x + z, z = r·G_(q−1)
                F = zi
            else:
                g = 1.0 * y + 0.0
                F = 0.0
            cs.F[f] = F
            v = y * F
            S[1, f + 1] = (S.item(1, f) + v) if f else v
            cs.glast = g
        cs.ylast = y
        cs.qfill = f + 1

    def quad_row(self, cs: _Chunk, l: int) -> tuple:
        """The χ² rows of window l of the chunk (``Evaluator._quad_project`` for one)."""
        K, S = self.ev.K, cs.S
        if self.qkind == "ar1":
            s = cs.c * self.ev.C
            y = self.ev.store.span(s + l, s + l + 1).item(0) - cs.x0
            return (cs.x0, S.item(0, l + K) - S.item(0, l + 1), y * y)
        if self.qkind == "white_ar1":
            return (
                cs.x0,
                S.item(0, l + K) - S.item(0, l),
                S.item(1, l + K) - S.item(1, l),
                cs.F.item(l),
            )
        return (cs.x0, S.item(0, l + K) - S.item(0, l))


class Finisher:
    """§5 steps 4–5 for linear-fit states: amplitude, phase, Δα_H (the compensation, an
    ``OddPolynomial`` or None), α̂_0H and the acceleration (K_α·α̂_0H). ``scalar`` in
    Python floats; ``fill`` on arrays (numpy, compiled for bulk, halves on two threads):
    the same floats either way (tested)."""

    def __init__(self, compensate, k_alpha: float) -> None:
        self.compensate = compensate
        self.k_alpha = float(k_alpha)
        if compensate is None:
            self._coef = (0, np.zeros((1, 1)), np.zeros((1, 1)), 0)
        else:
            self._coef = (
                compensate.order,
                np.ascontiguousarray(compensate.f, float),
                np.ascontiguousarray(compensate.g, float),
                1,
            )

    def scalar(self, h: float, c: float, s: float):
        """(amplitude, Δα_H, α̂_0H, acceleration) of one window in floats."""
        comp = self.compensate
        delta = 0.0 if comp is None else comp.scalar(c, s)
        a0 = h - delta
        return math.sqrt(c * c + s * s), delta, a0, self.k_alpha * a0

    def fill(self, z, amplitude, delta, alpha_0h, acceleration, phase=None) -> None:
        """Finish the states z (≥ 3, n) into the given arrays (phase: None to skip)."""
        n = z.shape[1]
        if _split(n):
            h = n // 2
            fut = _pool().submit(
                self._fill,
                z[:, h:],
                amplitude[h:],
                delta[h:],
                alpha_0h[h:],
                acceleration[h:],
                None if phase is None else phase[h:],
            )
            self._fill(
                z[:, :h],
                amplitude[:h],
                delta[:h],
                alpha_0h[:h],
                acceleration[:h],
                None if phase is None else phase[:h],
            )
            fut.result()
        else:
            self._fill(z, amplitude, delta, alpha_0h, acceleration, phase)

    def _fill(self, z, amplitude, delta, alpha_0h, acceleration, phase) -> None:
        n = z.shape[1]
        if backend(n) == "compiled":
            kernels().finish(z, *self._coef, self.k_alpha, amplitude, delta, alpha_0h, acceleration)
        else:
            for a in range(0, n, _FINISH_CHUNK):  # pieces: temporaries stay in cache
                b = min(a + _FINISH_CHUNK, n)
                h, c, s = z[0, a:b], z[1, a:b], z[2, a:b]
                c2, s2 = c * c, s * s
                np.sqrt(c2 + s2, out=amplitude[a:b])
                if self.compensate is not None:
                    self.compensate(c, s, c2, s2, out=delta[a:b])
                else:
                    delta[a:b] = 0.0
                np.subtract(h, delta[a:b], out=alpha_0h[a:b])
                np.multiply(alpha_0h[a:b], self.k_alpha, out=acceleration[a:b])
        if phase is not None:
            np.arctan2(z[2], z[1], out=phase)


def chi2_finish(rows: np.ndarray, params: tuple, out: np.ndarray) -> None:
    """χ² of every window from an evaluator's rows (``_kernels.chi2_rows`` with
    ``params``), halves on two threads for large batches: elementwise, so the floats of
    a window are the same either way."""
    n = out.shape[0]
    kn = kernels()
    if _split(n):
        h = n // 2
        fut = _pool().submit(kn.chi2_rows, rows[:, h:], *params, out[h:])
        kn.chi2_rows(rows[:, :h], *params, out[:h])
        fut.result()
    else:
        kn.chi2_rows(rows, *params, out)


# Windows finished per numpy step: keeps the compensation's temporaries in cache.
_FINISH_CHUNK = 16384


def _view(arr, a: int, n: int, L: int):
    """n consecutive positions from a of a mirrored array (length 2L)."""
    p = a % L
    return arr[p : p + n]


def _put(arr: np.ndarray, p: int, v: np.ndarray, L: int) -> None:
    """Write v at ring position p of a mirrored array (length 2L)."""
    m = v.size
    n1 = min(m, L - p)
    arr[p : p + n1] = v[:n1]
    arr[p + L : p + L + n1] = v[:n1]
    if n1 < m:
        arr[: m - n1] = v[n1:]
        arr[L : L + m - n1] = v[n1:]
