"""Compiled (numba) loops for the evaluator's bulk path: the same IEEE operations in the
same order as its numpy code (the order of operations of
:mod:`accel_rt.estimation.evaluate`), one pass over the samples instead of one per
operation.

Every function here mirrors a numpy method of ``evaluate`` operation for operation (real
arithmetic only, no fused multiply-add: numba uses none without fastmath), so the floats
are bit for bit those of the numpy path — tested in ``tests/test_stream_plan.py`` on
every estimator configuration there. Compiled on first use through
``accel_rt.jit.load_compiled`` (which calls :func:`warm`) and cached on disk
(``cache=True``); nothing is compiled at import.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "extend_chunk",
    "project",
    "project_strided",
    "edge_blocks",
    "edge_terms",
    "finish",
    "direct",
    "chi2_rows",
    "quad_extend",
    "quad_project",
    "warm",
]

_opts = {"cache": True, "nogil": True, "error_model": "numpy", "boundscheck": False}


@njit(**_opts)
def extend_chunk(xs, x0, f, P, source, real, zr, zi, ramp):
    """``Evaluator._extend_chunk``: the terms' prefix sums P (terms, C+K+1) of the chunk's
    samples xs (local positions f, f+1, …). One loop per term: each is a chain of
    additions (the carry), so they are kept apart."""
    n = xs.size
    y = np.empty(n)
    for i in range(n):
        y[i] = xs[i] - x0
    yr = np.empty(n)
    for k in range(P.shape[0]):
        if source[k] == 1:
            for i in range(n):
                yr[i] = y[i] * ramp[f + i]
            break
    for k in range(P.shape[0]):
        src = yr if source[k] == 1 else y
        if real[k]:
            _prefix_real(src, f, P[k], zr[k])
        else:
            _prefix(src, f, P[k], zr[k], zi[k])


@njit(**_opts)
def _prefix_real(y, f, P, zr):
    """Re P[q+1] = Re P[q] + y·z^q (q = f, f+1, …; P[1] = y·z^0 at the chunk start)."""
    pr = P[f].real if f else 0.0
    for i in range(y.size):
        q = f + i
        tr = y[i] * zr[q]
        if q:
            pr = pr + tr
        else:
            pr = tr
        P[q + 1] = complex(pr, 0.0)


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
def project_strided(
    l0, l1, hop, K, P, real, base, line_offset, wa, wb, zbr, zbi, xs, taps, tap_w, x0, level, out
):
    """``Evaluator._project``: out (rows, n) for windows l0 … l1 (step hop) of the chunk;
    xs the chunk's samples from l0 (for the taps). The general case (hop > 1); ``project``
    is the same arithmetic for hop 1 written for the compiler to vectorize."""
    n = out.shape[1]
    rows = out.shape[0]
    nt = P.shape[0]
    n_taps = taps.size
    dr = np.empty(nt)
    di = np.empty(nt)
    for w in range(n):
        l = l0 + w * hop
        lo = line_offset[l]
        for r in range(rows):
            out[r, w] = 0.0
        for k in range(nt):
            a = P[k, l + K]
            b = P[k, l]
            dr[k] = a.real - b.real
            di[k] = a.imag - b.imag
            ur = dr[k]
            ui = di[k]
            q = base[k]
            if q >= 0:
                ur = ur - lo * dr[q]
                ui = ui - lo * di[q]
            if real[k]:
                for r in range(rows):
                    out[r, w] += ur * wa[k, r]
            else:
                er = ur * zbr[k, l] - ui * zbi[k, l]
                ei = ur * zbi[k, l] + ui * zbr[k, l]
                for r in range(rows):
                    out[r, w] += ei * wa[k, r]
                    out[r, w] += er * wb[k, r]
        for k in range(n_taps):
            y = xs[w * hop + taps[k]] - x0
            for r in range(rows):
                out[r, w] += tap_w[r, k] * y
        for r in range(rows):
            out[r, w] += x0 * level[r]


@njit(**_opts)
def project(
    l0, n, K, P, real, base, line_offset, wa, wb, zbr, zbi, xs, taps, tap_w, x0, level, out
):
    """``project_strided`` for hop 1 (windows l0 … l0+n−1 of the chunk): in blocks of
    windows, one term at a time over unit-stride, C-contiguous arrays, so that each step
    is a loop the compiler vectorizes. Same operations, same order, per window; the rows
    read only constants and the block's E (no per-row tables: the cost of a row is two
    multiply-adds a window)."""
    rows = out.shape[0]
    nt = P.shape[0]
    n_taps = taps.size
    NBK = 512
    ob = np.empty((rows, NBK))
    dr = np.empty((nt, NBK))
    di = np.empty((nt, NBK))
    ur = np.empty(NBK)
    ui = np.empty(NBK)
    er = np.empty(NBK)
    ei = np.empty(NBK)
    for b0 in range(0, n, NBK):
        m = min(NBK, n - b0)
        lb = l0 + b0
        for r in range(rows):
            for w in range(m):
                ob[r, w] = 0.0
        for k in range(nt):
            for w in range(m):
                dr[k, w] = P[k, lb + w + K].real - P[k, lb + w].real
            if not real[k]:
                for w in range(m):
                    di[k, w] = P[k, lb + w + K].imag - P[k, lb + w].imag
            q = base[k]
            if q >= 0:
                for w in range(m):
                    ur[w] = dr[k, w] - line_offset[lb + w] * dr[q, w]
                if not real[k]:
                    for w in range(m):
                        ui[w] = di[k, w] - line_offset[lb + w] * di[q, w]
                u_r = ur
                u_i = ui
            else:
                u_r = dr[k]
                u_i = di[k]
            if real[k]:
                for r in range(rows):
                    c = wa[k, r]
                    for w in range(m):
                        ob[r, w] += u_r[w] * c
            else:
                for w in range(m):
                    er[w] = u_r[w] * zbr[k, lb + w] - u_i[w] * zbi[k, lb + w]
                    ei[w] = u_r[w] * zbi[k, lb + w] + u_i[w] * zbr[k, lb + w]
                for r in range(rows):
                    ca = wa[k, r]
                    cb = wb[k, r]
                    for w in range(m):
                        ob[r, w] += ei[w] * ca
                        ob[r, w] += er[w] * cb
        for k in range(n_taps):
            t = taps[k]
            for r in range(rows):
                c = tap_w[r, k]
                for w in range(m):
                    ob[r, w] += c * (xs[b0 + w + t] - x0)
        for r in range(rows):
            lv = x0 * level[r]
            for w in range(m):
                ob[r, w] += lv
        for r in range(rows):
            for w in range(m):
                out[r, b0 + w] = ob[r, w]


@njit(**_opts)
def direct(x, D, hop, out):
    """General noise: out[r, w] = Σ_i D[r, i]·x[w·hop + i], i ascending from 0.0 — per
    window the same order whatever the batch. Blocks of windows only group the loads
    (the inner loop runs over windows and vectorizes), four taps per pass keep each
    partial sum in a register: ((a + d_i·x_i) + d_(i+1)·x_(i+1)) + …, still in order."""
    rows, K = D.shape
    n = out.shape[1]
    NBK = 256
    acc = np.empty(NBK)
    for b0 in range(0, n, NBK):
        m = min(NBK, n - b0)
        for r in range(rows):
            for w in range(m):
                acc[w] = 0.0
            i = 0
            while i + 4 <= K:
                d0 = D[r, i]
                d1 = D[r, i + 1]
                d2 = D[r, i + 2]
                d3 = D[r, i + 3]
                if hop == 1:
                    xv = x[b0 + i : b0 + i + m + 3]
                    for w in range(m):
                        acc[w] = (
                            ((acc[w] + d0 * xv[w]) + d1 * xv[w + 1]) + d2 * xv[w + 2]
                        ) + d3 * xv[w + 3]
                else:
                    for w in range(m):
                        p = (b0 + w) * hop + i
                        acc[w] = (((acc[w] + d0 * x[p]) + d1 * x[p + 1]) + d2 * x[p + 2]) + d3 * x[
                            p + 3
                        ]
                i += 4
            while i < K:
                d0 = D[r, i]
                for w in range(m):
                    acc[w] = acc[w] + d0 * x[(b0 + w) * hop + i]
                i += 1
            for w in range(m):
                out[r, b0 + w] = acc[w]


@njit(**_opts)
def edge_blocks(x, xs0, m0, B, L, r, fwd, bwd, Q, G, HB, RB, Hb, Tb, NB, qc, g):
    """``evaluate._Edge.part_block``/``whole_blocks``/``one_sample`` for samples m0 … (x holds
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
def edge_terms(j0, j1, hop, K, B, L, NB, HB, RB, Q, G, Hb, Tb, tA, tB, tG, tC, tD, wh, wt, out):
    """``Evaluator._edge_terms`` for one root: out (rows, n) += the edge transients —
    head and tail of a block of windows first, then each row over the block (unit
    stride; the same operations per element)."""
    o1 = j0 % B
    b1 = j0 // B
    nb = (b1 + 1) % NB
    pj = j0 % L
    pe = (j0 + K - 1) % L
    n = out.shape[1]
    rows = out.shape[0]
    NBK = 512
    hd = np.empty(NBK)
    tl = np.empty(NBK)
    for b0 in range(0, n, NBK):
        m = min(NBK, n - b0)
        for w in range(m):
            head = HB[pj] + tA[o1] * Hb[nb]
            hd[w] = head + tB[o1] * Q[pe]
            tail = tG[o1] * G[pe]
            tail = tail + tC[o1] * Tb[nb]
            tl[w] = tail + tD[o1] * RB[pj]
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
        for r in range(rows):
            ch = wh[r]
            ct = wt[r]
            for w in range(m):
                out[r, b0 + w] += ch * hd[w]
                out[r, b0 + w] += ct * tl[w]


@njit(**_opts)
def finish(z, order, fcoef, gcoef, kind, k_alpha, amplitude, delta, alpha_0h, acceleration):
    """``Finisher.fill`` without the phase: kind 0 no compensation,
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


@njit(**_opts)
def quad_extend(xs, x0, f, kind, rho, r, S, F, ylast, glast):
    """``Evaluator._quad_extend`` in one pass (kind 0 white, 1 AR(1), 2 white + AR(1)):
    the cumsum's sequential adds (a prefix's floats whatever the cut) and lfilter's
    one-pole step G_q = 1.0·y_q + z, z = r·G_(q−1) (z = 0.0 at the restart); returns
    the carries (last y, last G)."""
    n = xs.shape[0]
    s0 = S[0, f]
    s1 = S[1, f]
    prev = ylast
    g = glast
    for q in range(n):
        m = f + q
        y = xs[q] - x0
        if kind == 1:
            e = y - rho * prev
            if m == 0:
                e = 0.0
            v = e * e
        else:
            v = y * y
        s0 = (s0 + v) if m else v
        S[0, m + 1] = s0
        if kind == 2:
            z = r * g if m else 0.0
            F[m] = z
            v1 = y * z
            s1 = (s1 + v1) if m else v1
            S[1, m + 1] = s1
            g = 1.0 * y + z
        prev = y
    return prev, g


@njit(**_opts)
def quad_project(S, F, xs, x0, l0, K, kind, out):
    """``Evaluator._quad_project`` for hop 1: the χ² rows of windows l0 … of the chunk
    (xs its samples from l0, read for AR(1))."""
    n = out.shape[1]
    for w in range(n):
        out[0, w] = x0
    if kind == 1:
        for w in range(n):
            out[1, w] = S[0, l0 + w + K] - S[0, l0 + w + 1]
        for w in range(n):
            y = xs[w] - x0
            out[2, w] = y * y
    else:
        for w in range(n):
            out[1, w] = S[0, l0 + w + K] - S[0, l0 + w]
    if kind == 2:
        for w in range(n):
            out[2, w] = S[1, l0 + w + K] - S[1, l0 + w]
        for w in range(n):
            out[3, w] = F[l0 + w]


@njit(**_opts)
def _q2_three(rows, lin, B, q2):
    """chi2_rows' Q2 for p = 3, unrolled (the general order: a, b ascending)."""
    b00, b01, b02 = B[0, 0], B[0, 1], B[0, 2]
    b10, b11, b12 = B[1, 0], B[1, 1], B[1, 2]
    b20, b21, b22 = B[2, 0], B[2, 1], B[2, 2]
    r0, r1, r2, rl = rows[0], rows[1], rows[2], rows[lin]
    for w in range(q2.shape[0]):
        z0 = r0[w] - rl[w]
        z1 = r1[w]
        z2 = r2[w]
        q2[w] = (
            z0 * ((b00 * z0 + b01 * z1) + b02 * z2) + z1 * ((b10 * z0 + b11 * z1) + b12 * z2)
        ) + z2 * ((b20 * z0 + b21 * z1) + b22 * z2)


@njit(**_opts)
def _q2_five(rows, lin, B, q2):
    """chi2_rows' Q2 for p = 5 (the default instrument: level, sinusoid pair, robust
    pair), unrolled: the general order (a, b ascending, each sum from its first
    product), all in registers."""
    b00, b01, b02, b03, b04 = B[0, 0], B[0, 1], B[0, 2], B[0, 3], B[0, 4]
    b10, b11, b12, b13, b14 = B[1, 0], B[1, 1], B[1, 2], B[1, 3], B[1, 4]
    b20, b21, b22, b23, b24 = B[2, 0], B[2, 1], B[2, 2], B[2, 3], B[2, 4]
    b30, b31, b32, b33, b34 = B[3, 0], B[3, 1], B[3, 2], B[3, 3], B[3, 4]
    b40, b41, b42, b43, b44 = B[4, 0], B[4, 1], B[4, 2], B[4, 3], B[4, 4]
    r0, r1, r2, r3, r4, rl = rows[0], rows[1], rows[2], rows[3], rows[4], rows[lin]
    for w in range(q2.shape[0]):
        z0 = r0[w] - rl[w]
        z1 = r1[w]
        z2 = r2[w]
        z3 = r3[w]
        z4 = r4[w]
        s0 = (((b00 * z0 + b01 * z1) + b02 * z2) + b03 * z3) + b04 * z4
        s1 = (((b10 * z0 + b11 * z1) + b12 * z2) + b13 * z3) + b14 * z4
        s2 = (((b20 * z0 + b21 * z1) + b22 * z2) + b23 * z3) + b24 * z4
        s3 = (((b30 * z0 + b31 * z1) + b32 * z2) + b33 * z3) + b34 * z4
        s4 = (((b40 * z0 + b41 * z1) + b42 * z2) + b43 * z3) + b44 * z4
        q2[w] = (((z0 * s0 + z1 * s1) + z2 * s2) + z3 * s3) + z4 * s4


@njit(**_opts)
def _q2_general(rows, p, lin, B, q2):
    """chi2_rows' Q2 for any p: Σ_a zy_a·(Σ_b B[a, b]·zy_b) from 0.0, a, b ascending (in
    blocks of windows, each step a loop over windows)."""
    n = q2.shape[0]
    NBK = 256
    zy = np.empty((p, NBK))
    bz = np.empty(NBK)
    for b0 in range(0, n, NBK):
        m = min(NBK, n - b0)
        for a in range(p):
            for w in range(m):
                zy[a, w] = rows[a, b0 + w]
        for w in range(m):
            zy[0, w] = zy[0, w] - rows[lin, b0 + w]
            q2[b0 + w] = 0.0
        for a in range(p):
            for w in range(m):
                bz[w] = 0.0
            for b in range(p):
                c_ab = B[a, b]
                for w in range(m):
                    bz[w] += c_ab * zy[b, w]
            for w in range(m):
                q2[b0 + w] += zy[a, w] * bz[w]


@njit(**_opts)
def chi2_rows(rows, p, lin, n_edge, B, kind, inv_s2, rho, scale, c, sd2, esum, beta, out):
    """``WindowEstimator.chi2_states``: per window, ẑ_y = rows[:p] less the level x0
    (rows[lin]) in the constant column; Q2 = Σ_a zy_a·(Σ_b B[a, b]·zy_b) (a, b
    ascending); Q1 from the χ² rows (``Chi2Form.n_rows``: kind 0 white, 1 AR(1),
    2 white + AR(1) with the edge rows lin − 2, lin − 1); out = Q1 − Q2. Elementwise:
    the floats of a window whatever the batch (always this kernel). Each step one flat
    loop over the windows through 1-D row views (the compiler vectorizes those)."""
    n = out.shape[0]
    q2 = np.empty(n)
    if p == 3:
        _q2_three(rows, lin, B, q2)
    elif p == 5:
        _q2_five(rows, lin, B, q2)
    else:
        _q2_general(rows, p, lin, B, q2)
    s1r = rows[lin + 1]
    if kind == 0:
        for w in range(n):
            out[w] = s1r[w] * inv_s2 - q2[w]
    elif kind == 1:
        e0 = 1.0 - rho * rho
        r2 = rows[lin + 2]
        for w in range(n):
            q1 = (s1r[w] + e0 * r2[w]) * scale
            out[w] = q1 - q2[w]
    else:
        b00, b01, b11 = beta[0, 0], beta[0, 1], beta[1, 1]
        lv, hr, tr = rows[lin], rows[lin - 2], rows[lin - 1]
        ir, fr = rows[lin + 2], rows[lin + 3]
        for w in range(n):
            s1 = s1r[w]
            level = lv[w] * esum
            h = hr[w] - level
            t = tr[w] - level
            inner = ir[w] - fr[w] * h
            quad = b00 * h * h + 2.0 * b01 * h * t + b11 * t * t
            ymy = c * (s1 + 2.0 * inner) + quad
            out[w] = (s1 - sd2 * ymy) * inv_s2 - q2[w]


def warm() -> None:
    """Call every kernel once on tiny inputs of the types the evaluator passes (output
    blocks both contiguous and sliced), so that a loader compiles them, or loads them
    from the disk cache, up front instead of at the first bulk batch."""
    K, C, nt, rows = 4, 4, 2, 3
    x = np.linspace(0.0, 1.0, 32)
    P = np.zeros((nt, C + K + 1), dtype=complex)
    source = np.array([0, 1], dtype=np.int64)
    real = np.array([True, False])
    base = np.array([-1, 0], dtype=np.int64)
    zr = np.ones((nt, C + K))
    zi = np.zeros((nt, C + K))
    ramp = np.arange(C + K, dtype=float)
    extend_chunk(x[: C + K - 1], 0.5, 0, P, source, real, zr, zi, ramp)
    line_offset = np.arange(C, dtype=float)
    wa = np.ones((nt, rows))
    wb = np.ones((nt, rows))
    zb = np.ones((nt, C))
    taps = np.array([0], dtype=np.int64)
    tap_w = np.ones((rows, 1))
    level = np.ones(rows)
    wide = np.empty((rows, 2 * C))
    for out in (np.empty((rows, 2)), wide[:, :2]):  # C and A layouts
        project(
            0, 2, K, P, real, base, line_offset, wa, wb, zb, zb, x, taps, tap_w, 0.5, level, out
        )
        project_strided(
            0, 2, 2, K, P, real, base, line_offset, wa, wb, zb, zb, x, taps, tap_w, 0.5, level, out
        )
        direct(x, np.ones((rows, K)), 1, out)
        B, L = 2, 16
        NB = L // B + 4
        arrs = [np.zeros(2 * L) for _ in range(4)]
        Hb, Tb = np.zeros(NB), np.zeros(NB)
        fwd = np.ones(B)
        edge_blocks(x[:8], 0, 0, B, L, 0.5, fwd, fwd, *arrs, Hb, Tb, NB, 0.0, 0.0)
        tab = np.ones(B)
        edge_terms(0, 1, 1, K, B, L, NB, *arrs, Hb, Tb, tab, tab, tab, tab, tab, level, level, out)
    S, F = np.zeros((2, C + K + 1)), np.zeros(C + K)
    for kind in (0, 1, 2):
        quad_extend(x[:4], 0.5, 0, kind, 0.5, 0.5, S, F, 0.0, 0.0)
        for out in (np.empty((4, 2)), np.empty((8, 2 * C))[4:, :2]):
            quad_project(S, F, x[:4], 0.5, 0, K, kind, out)
    for kind in (0, 1, 2):  # χ² rows: sliced (A) and contiguous (C) blocks
        for rr in (np.ones((8, 2 * C))[:, :2], np.ones((8, 2))):
            chi2_rows(
                rr, 3, 3, 2, np.eye(3), kind, 1.0, 0.5, 1.0, 1.0, 1.0, 1.0, np.eye(2), np.empty(2)
            )
    z = np.ones((rows, 2 * C))
    cf = np.zeros((2, 2))
    for zz in (z[:, :2], np.ones((rows, 2))):
        v = [np.empty(2) for _ in range(4)]
        finish(zz, 1, cf, cf, 1, 1.0, *v)
        finish(zz, 0, cf, cf, 0, 1.0, *v)
