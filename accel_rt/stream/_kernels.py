"""Compiled (numba) loops for ``StreamPlan``'s bulk path: the same IEEE operations in the
same order as its numpy code, one pass over the samples instead of one per operation.

Every function here mirrors a numpy method of ``accel_rt.stream.plan`` operation for
operation (real arithmetic only, no fused multiply-add: numba uses none without
fastmath), so the floats are bit for bit those of the numpy path — tested in
``tests/test_stream_plan.py`` on every estimator configuration there. Compiled on first
use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["extend_chunk", "project", "project_strided", "edge_blocks", "edge_terms",
           "finish"]

_opts = {"cache": True, "nogil": True, "error_model": "numpy", "boundscheck": False}


@njit(**_opts)
def extend_chunk(xs, x0, f, P0r, P0c, has_line, Pf, Pt, ramp, zr, zi, tzr, tzi):
    """``StreamPlan._extend_chunk``: prefix sums of the chunk's samples xs (local
    positions f, f+1, …). P0r (real) is used without a line column, P0c with one. One
    loop per family: each is a chain of additions (the carry), so they are kept apart."""
    n = xs.size
    y = np.empty(n)
    for i in range(n):
        y[i] = xs[i] - x0
    if has_line:  # y + i·y·m: the same prefix with z^m = 1 + i·m (y·1.0 is y exactly)
        _prefix(y, f, P0c, np.ones(f + n), ramp)
    else:
        pr = P0r[f] if f else 0.0
        for i in range(n):
            q = f + i
            if q:
                pr = pr + y[i]
            else:
                pr = y[i]
            P0r[q + 1] = pr
    for k in range(Pf.shape[0]):
        _prefix(y, f, Pf[k], zr[k], zi[k])
    if Pt.shape[0]:
        yr = np.empty(n)
        for i in range(n):
            yr[i] = y[i] * ramp[f + i]
        for k in range(Pt.shape[0]):
            _prefix(yr, f, Pt[k], tzr[k], tzi[k])


@njit(**_opts)
def _prefix(y, f, P, zr, zi):
    """P[q+1] = P[q] + y·z^q (q = f, f+1, …; P[1] = y·z^0 at the chunk start)."""
    pr = P[f].real if f else 0.0
    pi = P[f].imag if f else 0.0
    for i in range(y.size):
        q = f + i
        tr = y[i] * zr[q]
        ti = y[i] * zi[q]
        if q:
            pr = pr + tr
            pi = pi + ti
        else:
            pr = tr
            pi = ti
        P[q + 1] = complex(pr, pi)


@njit(**_opts)
def project_strided(l0, l1, hop, K, P0r, P0c, has_line, Pf, Pt, c0, cline, delta0, line_offset,
            TA, TB, tTA, tTB, texp_of, xs, taps, tap_w, x0, dsum, out):
    """``StreamPlan._project``: out (3, n) for windows l0 … l1 (step hop) of the chunk;
    xs the chunk's samples from l0 (for the taps). The general case (hop > 1); ``project``
    is the same arithmetic for hop 1 written for the compiler to vectorize."""
    n = out.shape[1]
    n_exp = Pf.shape[0]
    n_texp = Pt.shape[0]
    n_taps = taps.size
    NBK = 256
    dr = np.empty((max(n_exp, 1), NBK))
    di = np.empty((max(n_exp, 1), NBK))
    for b0 in range(0, n, NBK):
        m = min(NBK, n - b0)
        lb = l0 + b0 * hop
        if has_line:
            for w in range(m):
                l = lb + w * hop
                sr = P0c[l + K].real - P0c[l].real
                si = P0c[l + K].imag - P0c[l].imag
                pl = delta0 * (si - line_offset[l] * sr)
                out[0, b0 + w] = c0[0] * sr + cline[0] * pl
                out[1, b0 + w] = c0[1] * sr + cline[1] * pl
                out[2, b0 + w] = c0[2] * sr + cline[2] * pl
        else:
            for w in range(m):
                l = lb + w * hop
                p0 = P0r[l + K] - P0r[l]
                out[0, b0 + w] = c0[0] * p0
                out[1, b0 + w] = c0[1] * p0
                out[2, b0 + w] = c0[2] * p0
        for k in range(n_exp):
            for w in range(m):
                l = lb + w * hop
                a = Pf[k, l + K]
                b = Pf[k, l]
                dr[k, w] = a.real - b.real
                di[k, w] = a.imag - b.imag
            for r in range(3):
                for w in range(m):
                    l = lb + w * hop
                    out[r, b0 + w] += dr[k, w] * TA[k, r, l]
                for w in range(m):
                    l = lb + w * hop
                    out[r, b0 + w] += di[k, w] * TB[k, r, l]
        for k in range(n_texp):
            q = texp_of[k]
            for w in range(m):
                l = lb + w * hop
                a = Pt[k, l + K]
                b = Pt[k, l]
                lo = line_offset[l]
                ur = (a.real - b.real) - lo * dr[q, w]
                ui = (a.imag - b.imag) - lo * di[q, w]
                for r in range(3):
                    out[r, b0 + w] += ur * tTA[k, r, l]
                    out[r, b0 + w] += ui * tTB[k, r, l]
        for k in range(n_taps):
            for w in range(m):
                y = xs[b0 * hop + w * hop + taps[k]] - x0
                out[0, b0 + w] += tap_w[0, k] * y
                out[1, b0 + w] += tap_w[1, k] * y
                out[2, b0 + w] += tap_w[2, k] * y
        for r in range(3):
            lv = x0 * dsum[r]
            for w in range(m):
                out[r, b0 + w] += lv


@njit(**_opts)
def project(l0, n, K, P0r, P0c, has_line, Pf, Pt, c0, cline, delta0, line_offset,
            TA, TB, tTA, tTB, texp_of, xs, taps, tap_w, x0, dsum, out):
    """``project_strided`` for hop 1 (windows l0 … l0+n−1 of the chunk): in blocks of
    windows, one term at a time over unit-stride, C-contiguous arrays, so that each step
    is a loop the compiler vectorizes. Same operations, same order, per window."""
    n_exp = Pf.shape[0]
    n_texp = Pt.shape[0]
    n_taps = taps.size
    NBK = 512
    ob = np.empty((3, NBK))
    dr = np.empty((max(n_exp, 1), NBK))
    di = np.empty((max(n_exp, 1), NBK))
    ur = np.empty(NBK)
    ui = np.empty(NBK)
    for b0 in range(0, n, NBK):
        m = min(NBK, n - b0)
        lb = l0 + b0
        if has_line:
            for w in range(m):
                sr = P0c[lb + w + K].real - P0c[lb + w].real
                si = P0c[lb + w + K].imag - P0c[lb + w].imag
                pl = delta0 * (si - line_offset[lb + w] * sr)
                ob[0, w] = c0[0] * sr + cline[0] * pl
                ob[1, w] = c0[1] * sr + cline[1] * pl
                ob[2, w] = c0[2] * sr + cline[2] * pl
        else:
            for w in range(m):
                p0 = P0r[lb + w + K] - P0r[lb + w]
                ob[0, w] = c0[0] * p0
                ob[1, w] = c0[1] * p0
                ob[2, w] = c0[2] * p0
        for k in range(n_exp):
            for w in range(m):
                dr[k, w] = Pf[k, lb + w + K].real - Pf[k, lb + w].real
                di[k, w] = Pf[k, lb + w + K].imag - Pf[k, lb + w].imag
            for r in range(3):
                for w in range(m):
                    ob[r, w] += dr[k, w] * TA[k, r, lb + w]
                for w in range(m):
                    ob[r, w] += di[k, w] * TB[k, r, lb + w]
        for k in range(n_texp):
            q = texp_of[k]
            for w in range(m):
                lo = line_offset[lb + w]
                ur[w] = (Pt[k, lb + w + K].real - Pt[k, lb + w].real) - lo * dr[q, w]
                ui[w] = (Pt[k, lb + w + K].imag - Pt[k, lb + w].imag) - lo * di[q, w]
            for r in range(3):
                for w in range(m):
                    ob[r, w] += ur[w] * tTA[k, r, lb + w]
                for w in range(m):
                    ob[r, w] += ui[w] * tTB[k, r, lb + w]
        for k in range(n_taps):
            t = taps[k]
            for r in range(3):
                c = tap_w[r, k]
                for w in range(m):
                    ob[r, w] += c * (xs[b0 + w + t] - x0)
        for r in range(3):
            lv = x0 * dsum[r]
            for w in range(m):
                ob[r, w] += lv
        for r in range(3):
            for w in range(m):
                out[r, b0 + w] = ob[r, w]


@njit(**_opts)
def edge_blocks(x, xs0, m0, B, L, r, fwd, bwd, Q, G, HB, RB, Hb, Tb, NB, qc, g):
    """``_Edge.part_block``/``whole_blocks``/``one_sample`` for samples m0 … (x holds
    samples xs0 … with xs0 the start of m0's block): forward Q, G per sample; at each
    block's end its backward HB, RB and the block sums. Returns the state (Q, G at the
    last sample)."""
    n = x.size
    i = m0 - xs0
    o = i  # offset in the block (xs0 is a block start)
    p = m0 % L
    while i < n:
        xi = x[i]
        if o:
            qv = xi * fwd[o] + qc
            gv = xi + r * g
        else:
            qv = xi * fwd[0]
            gv = xi
        Q[p] = qv
        Q[p + L] = qv
        G[p] = gv
        G[p + L] = gv
        qc = qv
        g = gv
        if o == B - 1:  # the block x[i−B+1 … i] is complete
            s = xs0 + i - o
            h = 0.0
            acc = 0.0
            pk = (s + B - 1) % L
            for k in range(B - 1, -1, -1):
                xk = x[i - (B - 1) + k]
                if k == B - 1:
                    h = xk
                    acc = xk * bwd[k]
                else:
                    h = xk + r * h
                    acc = acc + xk * bwd[k]
                HB[pk] = h
                HB[pk + L] = h
                RB[pk] = acc
                RB[pk + L] = acc
                pk = pk - 1 if pk else L - 1
            b = s // B
            Hb[b % NB] = h
            Tb[b % NB] = g
            o = 0
        else:
            o += 1
        i += 1
        p = p + 1 if p < L - 1 else 0
    return qc, g


@njit(**_opts)
def edge_terms(j0, j1, hop, K, B, L, NB, HB, RB, Q, G, Hb, Tb, tA, tB, tG, tC, tD, wh, wt,
               out):
    """``StreamPlan._edge_terms`` for one root: out (3, n) += the edge transients."""
    o1 = j0 % B
    b1 = j0 // B
    nb = (b1 + 1) % NB
    pj = j0 % L
    pe = (j0 + K - 1) % L
    n = out.shape[1]
    for w in range(n):
        head = HB[pj] + tA[o1] * Hb[nb]
        head = head + tB[o1] * Q[pe]
        tail = tG[o1] * G[pe]
        tail = tail + tC[o1] * Tb[nb]
        tail = tail + tD[o1] * RB[pj]
        out[0, w] += wh[0] * head
        out[1, w] += wh[1] * head
        out[2, w] += wh[2] * head
        out[0, w] += wt[0] * tail
        out[1, w] += wt[1] * tail
        out[2, w] += wt[2] * tail
        o1 += hop
        while o1 >= B:
            o1 -= B
            nb = nb + 1 if nb < NB - 1 else 0
        pj += hop
        if pj >= L:
            pj -= L
        pe += hop
        if pe >= L:
            pe -= L


@njit(**_opts)
def finish(z, order, fcoef, gcoef, kind, k_alpha, amplitude, delta, alpha_0h, acceleration):
    """``WindowEstimator._finish_range`` without the phase: kind 0 no compensation,
    1 an odd polynomial c·F(c², s²) + s·G(c², s²) (Horner as ``OddPolynomial._horner``),
    in blocks of windows so that each step is a vectorizable loop."""
    n = z.shape[1]
    nb = 256
    c2 = np.empty(nb)
    s2 = np.empty(nb)
    F = np.empty(nb)
    Gv = np.empty(nb)
    qf = np.empty(nb)
    qg = np.empty(nb)
    for a0 in range(0, n, nb):
        m = min(nb, n - a0)
        for w in range(m):
            c = z[1, a0 + w]
            s = z[2, a0 + w]
            c2[w] = c * c
            s2[w] = s * s
            amplitude[a0 + w] = math.sqrt(c2[w] + s2[w])
        if kind == 1:
            for a in range(order, -1, -1):
                cf = fcoef[a, order - a]
                cg = gcoef[a, order - a]
                for w in range(m):
                    qf[w] = cf
                    qg[w] = cg
                for b in range(order - a - 1, -1, -1):
                    cf = fcoef[a, b]
                    cg = gcoef[a, b]
                    for w in range(m):
                        qf[w] = qf[w] * s2[w] + cf
                        qg[w] = qg[w] * s2[w] + cg
                if a == order:
                    for w in range(m):
                        F[w] = qf[w]
                        Gv[w] = qg[w]
                else:
                    for w in range(m):
                        F[w] = F[w] * c2[w] + qf[w]
                        Gv[w] = Gv[w] * c2[w] + qg[w]
            for w in range(m):
                d = z[1, a0 + w] * F[w]
                d += z[2, a0 + w] * Gv[w]
                delta[a0 + w] = d
        else:
            for w in range(m):
                delta[a0 + w] = 0.0
        for w in range(m):
            a0h = z[0, a0 + w] - delta[a0 + w]
            alpha_0h[a0 + w] = a0h
            acceleration[a0 + w] = a0h * k_alpha
