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

__all__ = ["extend_chunk", "project", "edge_blocks", "edge_terms", "finish"]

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
    if has_line:
        pr = P0c[f].real if f else 0.0
        pi = P0c[f].imag if f else 0.0
        for i in range(n):
            q = f + i
            tr = y[i]
            ti = y[i] * ramp[q]
            if q:
                pr = pr + tr
                pi = pi + ti
            else:
                pr = tr
                pi = ti
            P0c[q + 1] = complex(pr, pi)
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
def project(l0, l1, hop, K, P0r, P0c, has_line, Pf, Pt, c0, cline, delta0, line_offset,
            TA, TB, tTA, tTB, texp_of, xs, taps, tap_w, x0, dsum, out):
    """``StreamPlan._project``: out (3, n) for windows l0 … l1 (step hop) of the chunk;
    xs the chunk's samples from l0 (for the taps)."""
    n_exp = Pf.shape[0]
    n_texp = Pt.shape[0]
    n_taps = taps.size
    dr = np.empty(max(n_exp, 1))
    di = np.empty(max(n_exp, 1))
    w = 0
    for l in range(l0, l1 + 1, hop):
        lk = l + K
        if has_line:
            sr = P0c[lk].real - P0c[l].real
            si = P0c[lk].imag - P0c[l].imag
            pl = delta0 * (si - line_offset[l] * sr)
            o0 = c0[0] * sr + cline[0] * pl
            o1 = c0[1] * sr + cline[1] * pl
            o2 = c0[2] * sr + cline[2] * pl
        else:
            p0 = P0r[lk] - P0r[l]
            o0 = c0[0] * p0
            o1 = c0[1] * p0
            o2 = c0[2] * p0
        for k in range(n_exp):
            a = Pf[k, lk]
            b = Pf[k, l]
            r_ = a.real - b.real
            i_ = a.imag - b.imag
            dr[k] = r_
            di[k] = i_
            o0 += r_ * TA[k, 0, l]
            o1 += r_ * TA[k, 1, l]
            o2 += r_ * TA[k, 2, l]
            o0 += i_ * TB[k, 0, l]
            o1 += i_ * TB[k, 1, l]
            o2 += i_ * TB[k, 2, l]
        if n_texp:
            lo = line_offset[l]
            for k in range(n_texp):
                a = Pt[k, lk]
                b = Pt[k, l]
                q = texp_of[k]
                ur = (a.real - b.real) - lo * dr[q]
                ui = (a.imag - b.imag) - lo * di[q]
                o0 += ur * tTA[k, 0, l]
                o1 += ur * tTA[k, 1, l]
                o2 += ur * tTA[k, 2, l]
                o0 += ui * tTB[k, 0, l]
                o1 += ui * tTB[k, 1, l]
                o2 += ui * tTB[k, 2, l]
        for k in range(n_taps):
            y = xs[l - l0 + taps[k]] - x0
            o0 += tap_w[0, k] * y
            o1 += tap_w[1, k] * y
            o2 += tap_w[2, k] * y
        o0 += x0 * dsum[0]
        o1 += x0 * dsum[1]
        o2 += x0 * dsum[2]
        out[0, w] = o0
        out[1, w] = o1
        out[2, w] = o2
        w += 1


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
