"""The weight plan: how the 3×K weights D of a ``WindowEstimator`` are applied to every
window of a stream, decomposed once at construction (``WindowEstimator.plan``).

Each weight row is split as d_r = H·c_r + e_r: a combination of the model's own columns
(which are closed under a time shift, see :mod:`~accel_rt.estimation.design`) plus a
residual e_r. The projection of a window on a shift-invariant column family is a
difference of two prefix sums (O(1) per window); the residual is a few edge *taps*
(white or AR(1) noise: corner entries of R⁻¹) or, for white + AR(1) noise, the geometric
edge transients a·r^i + b·r^(K−1−i) of one root r per model (``NoiseModel.edge_roots``).
When the residual is not sparse (general noise) there is no such structure and each
window is a direct weighted sum (``sliding`` is False).

The column families become *terms* here, in :func:`_terms` — the one place that knows
the families: every term is a prefix sum P_k[m] = Σ_{q<m} s_k[q]·y_q·z_k^q of the
chunk's samples (y = x − x0, s_k = 1 or the ramp m, z_k^m a real or complex table) whose
window difference (less ``line_offset`` × the difference of a *base* term, for the
families that are a ramp times another one) is folded into the output rows by one
coefficient per row (real terms) or by a back-rotation z^(1−l) of the difference and two
coefficients per row (sinusoid terms) — see :mod:`~accel_rt.estimation.evaluate` for the order of
operations. A new column family is a new entry there; the evaluator's backends are
generic over terms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["WeightPlan", "Term", "EdgeRoot", "SOURCES"]

# Residual weight mass below this fraction of a row's ℓ1 norm is rounding, not structure.
_TAP_MASS = 1e-12
# The sliding-sum path handles up to this many leftover taps; beyond, direct sums.
_MAX_TAPS = 16

#: Sample sequences a term's prefix sum can run over: y, or y times the ramp m.
SOURCES = ("y", "y·m")


@dataclass(frozen=True, eq=False)
class Term:
    """One prefix-sum term of the plan.

    ``name`` (for messages), ``source`` an index into :data:`SOURCES`, ``zr``/``zi`` the
    table z^m (m < C + K; ``zi`` None for a real term), ``base`` the index of an earlier
    term whose difference, times ``line_offset[l]``, is subtracted first (−1: none).
    Folding into the rows: a real term adds u·wa[r]; a complex term first turns its
    difference u into E = u·z^(1−l) (``zbr``/``zbi``: the back-rotation z^(1−l), l < C,
    one table per term, not per row) and adds Im(E)·wa[r] + Re(E)·wb[r], so that the
    per-row work is two products with constants whatever the number of rows.
    """

    name: str
    source: int
    zr: np.ndarray
    zi: np.ndarray | None
    wa: np.ndarray
    wb: np.ndarray | None
    zbr: np.ndarray | None = None
    zbi: np.ndarray | None = None
    base: int = -1

    @property
    def real(self) -> bool:
        return self.zi is None


@dataclass(frozen=True, eq=False)
class EdgeRoot:
    """The edge transients of one root r (white + AR(1) noise), in blocks of B samples.

    Window j adds wh·head(j) + wt·tail(j) with head(j) = Σ_{i<K} r^i x_{j+i} and
    tail(j) = Σ_{i<K} r^(K−1−i) x_{j+i}, assembled from per-block filters with the
    offset tables tA … tD (indexed by j mod B; see ``evaluate``); fwd = r^i, bwd =
    r^(B−1−i) (i < B).
    """

    r: float
    wh: np.ndarray
    wt: np.ndarray
    tA: np.ndarray
    tB: np.ndarray
    tG: np.ndarray
    tC: np.ndarray
    tD: np.ndarray
    fwd: np.ndarray
    bwd: np.ndarray


class WeightPlan:
    """How to apply the weights D (rows × K) to every window; built once.

    Attributes: ``K``; ``rows`` (3: α_H, α_C, α_S; room for extra per-window sums);
    ``weights`` D; ``sliding`` (False: general noise, direct sums); and, when sliding:
    ``families`` (the design's), ``coef`` (rows, p) the c_r, ``taps``/``tap_w`` the
    leftover taps and their weights (rows, ntaps), ``edges`` (:class:`EdgeRoot` per
    edge root, ``edge_roots`` their r, ``edge_w`` (rows, 2·roots)), ``B`` the edge
    block length ⌊K/2⌋, ``dsum`` the row sums of D, ``level`` the weight of the chunk's
    level x0 (dsum less the edges' share: the edges run on raw x), ``chunk`` C (prefix
    sums restart every C windows), ``ramp`` m (m < C + K), ``line_offset``
    l − 1 + (K+1)/2 (l < C), ``terms`` (:class:`Term`) and ``tables`` {family columns:
    (z^m, z^(1−j))}.
    """

    def __init__(
        self, D: np.ndarray, design, H: np.ndarray, edge_roots=(), extra=None, edge_rows=False
    ) -> None:
        K = D.shape[1]
        self.K = K
        dsum = [D.sum(axis=1)]
        self.edge_roots = tuple(float(r) for r in edge_roots)
        coef, self.edge_w, resid, keep = _decompose(D, H, self.edge_roots)
        taps = np.nonzero(np.any(keep, axis=0))[0]
        self.sliding = bool(taps.size <= _MAX_TAPS and K >= 8)
        # Extra rows (the rest of the full fit, the edge sums: for the χ²) are decomposed
        # on their own and appended, so that the first rows' floats are those of the plan
        # without them: their coefficients are the same, and a tap only they need gets
        # the weight 0.0 in the first rows (adding 0.0·y changes no float).
        n_main = D.shape[0]
        i = np.arange(K)
        heads = [c for r in self.edge_roots for c in (r**i, r ** (K - 1 - i))]
        n_extra = 0 if extra is None else extra.shape[0]
        n_edge = len(heads) if edge_rows else 0
        if n_extra:
            c2, w2, r2, k2 = _decompose(extra, H, self.edge_roots)
            old = np.zeros(K, dtype=bool)
            old[taps] = True
            taps = np.nonzero(old | np.any(k2, axis=0))[0]
            resid = np.vstack([np.where(old, resid, 0.0), r2])
            coef = np.hstack([coef, c2])
            self.edge_w = np.vstack([self.edge_w, w2])
            D = np.vstack([D, extra])
            dsum.append(extra.sum(axis=1))
        if n_edge:
            # the edge sums themselves: exactly the edge filters (no terms, taps, level)
            D = np.vstack([D, np.asarray(heads)])
            dsum.append(np.asarray(heads).sum(axis=1))
            coef = np.hstack([coef, np.zeros((coef.shape[0], n_edge))])
            resid = np.vstack([resid, np.zeros((n_edge, K))])
            self.edge_w = np.vstack([self.edge_w, np.eye(n_edge)])
        rows = D.shape[0]
        self.rows = rows
        #: rows: the given D's first, then ``extra``'s, then the edge sums (2 per root).
        self.n_main, self.n_extra, self.n_edge = n_main, n_extra, n_edge
        self.weights = D
        self.dsum = np.concatenate(dsum)
        self.families = design.families()
        if not self.sliding:
            return
        self.coef = np.ascontiguousarray(coef.T)  # (rows, p)
        self.taps = taps.astype(np.int64)
        self.tap_w = np.ascontiguousarray(resid[:, taps])  # (rows, ntaps)
        self.delta0 = design.delta0
        exp_f = [f for f in self.families if f.kind in ("exp", "texp")]
        decay = max([-f.lam.real for f in exp_f] + [0.0])
        # Prefix sums of a decaying exponential lose e^(decay·n) digits over n samples.
        limit = int(3.0 / decay) if decay > 0 else 1 << 30
        # Ramp-weighted prefix sums (drift, robust) lose digits as chunk²: keep them short.
        ramped = any(f.kind in ("texp", "line") for f in self.families)
        longest = 8192 if ramped else 32768
        self.chunk = C = max(64, min(max(2 * K, longest), limit))
        self.ramp = np.arange(C + K, dtype=float)
        self.line_offset = np.arange(C) - 1 + (K + 1) / 2.0
        self.tables = {}
        for f in exp_f:
            if f.columns not in self.tables:
                zpow = np.exp(f.lam * np.arange(C + K))
                zback = np.exp(f.lam) * np.exp(-f.lam * np.arange(C))
                self.tables[f.columns] = (zpow, zback)
        self.terms = _terms(self)
        # The edges: block tables; they run on raw x, so the level's share leaves dsum.
        self.B = B = K // 2
        level = self.dsum.copy()
        self.edges = []
        for k, r in enumerate(self.edge_roots):
            rp = r ** np.arange(2 * B + 2, dtype=float)
            o1 = np.arange(B)
            o3 = o1 + K - 2 * B - 1
            has3 = (o3 >= 0).astype(float)
            wh = np.ascontiguousarray(self.edge_w[:, 2 * k])
            wt = np.ascontiguousarray(self.edge_w[:, 2 * k + 1])
            level -= float(np.sum(r ** np.arange(K, dtype=float))) * (wh + wt)
            self.edges.append(
                EdgeRoot(
                    r,
                    wh,
                    wt,
                    tA=rp[B - o1],
                    tB=rp[2 * B - o1] * has3,
                    tG=has3,
                    tC=rp[o3 + 1],
                    tD=rp[o3 + 1 + B],
                    fwd=rp[:B].copy(),
                    bwd=rp[:B][::-1].copy(),
                )
            )
        self.edges = tuple(self.edges)
        if n_edge:
            level[rows - n_edge :] = 0.0
        self.level = level


def _decompose(D, H, edge_roots):
    """(coef (p, rows), edge_w (rows, 2·roots), resid (rows, K), keep (rows, K)) of
    d_r = H·c_r + edges + e_r; keep marks the residual entries that are structure."""
    rows, K = D.shape
    i = np.arange(K)
    edges = [c for r in edge_roots for c in (r**i, r ** (K - 1 - i))]
    if edges:
        # The structure is exact over the whole window: fit everything at once.
        G = np.column_stack([H, *edges])
        coef, *_ = np.linalg.lstsq(G, D.T, rcond=None)
        edge_w = np.ascontiguousarray(coef[H.shape[1] :].T)  # (rows, 2·n_roots)
        coef = coef[: H.shape[1]]
        resid = D - (G @ np.vstack([coef, edge_w.T])).T
    else:
        edge_w = np.zeros((rows, 0))
        mid = slice(K // 4, K - K // 4)
        coef, *_ = np.linalg.lstsq(H[mid], D[:, mid].T, rcond=None)
        resid = D - (H @ coef).T
    # Drop the smallest residual entries while their total stays below _TAP_MASS of the
    # row's ℓ1 norm: that changes any output by at most _TAP_MASS·Σ|d_r|·max|x|.
    mag = np.abs(resid)
    order = np.argsort(mag, axis=1)
    cum = np.cumsum(np.take_along_axis(mag, order, axis=1), axis=1)
    keep = np.zeros_like(mag, dtype=bool)
    budget = _TAP_MASS * np.abs(D).sum(axis=1, keepdims=True)
    np.put_along_axis(keep, order, cum > budget, axis=1)
    return coef, edge_w, resid, keep


def _terms(plan: WeightPlan) -> tuple[Term, ...]:
    """The column families as prefix-sum terms: THE place to add a family.

    * const: Σ y (real), folded with the constant column's coefficients;
    * line (drift): Σ m·y less line_offset·Σ y, folded with δ0·c_line: Σ_i y_(j+i−1)·
      (i − c0)·δ0 = δ0·(Σ m·y_m − (j − 1 + c0)·Σ y_m);
    * exp (sinusoid pair, damped or not): E(j) = z^(1−j)·Σ_{m=j}^{j+K−1} y_m z^m,
      Im → the sin column, Re → the cos column: folded as a·Im(E) + b·Re(E);
    * texp (robust): Σ_i y_(j+i−1)·(i − c0)/K·z^i = z^(1−j)/K·(Σ m·y_m z^m −
      (j − 1 + c0)·Σ y_m z^m), based on the exp term of the same exponent.
    """
    K, coef = plan.K, plan.coef
    C = plan.chunk
    ones = np.ones(C + K)
    terms: list[Term] = []
    index = {}

    def column(i, scale=1.0):
        return np.ascontiguousarray(coef[:, i] * scale)

    for f in plan.families:
        if f.kind == "const":
            index[("const",)] = len(terms)
            terms.append(Term("const", 0, ones, None, column(f.columns[0]), None))
    for f in plan.families:
        if f.kind == "line":
            terms.append(
                Term(
                    "line",
                    1,
                    ones,
                    None,
                    column(f.columns[0], plan.delta0),
                    None,
                    base=index[("const",)],
                )
            )
        elif f.kind == "exp":
            zpow, zback = plan.tables[f.columns]
            index[("exp", f.lam)] = len(terms)
            terms.append(_complex_term(f"exp{f.columns}", 0, zpow, zback, coef, f.columns, 1.0))
    for f in plan.families:
        if f.kind == "texp":
            zpow, zback = plan.tables[f.columns]
            terms.append(
                _complex_term(
                    f"texp{f.columns}",
                    1,
                    zpow,
                    zback,
                    coef,
                    f.columns,
                    1.0 / K,
                    base=index[("exp", f.lam)],
                )
            )
    for t in terms:
        if t.base >= 0 and terms[t.base].real != t.real:
            raise AssertionError(f"term {t.name}: its base must be as real as itself")
    return tuple(terms)


def _complex_term(name, source, zpow, zback, coef, columns, scale, base=-1):
    """A sinusoid family's term: wa the Im column's coefficients a, wb the Re column's b
    (times ``scale``), and the back-rotation z^(1−l) as two real tables."""
    return Term(
        name,
        source,
        np.ascontiguousarray(zpow.real),
        np.ascontiguousarray(zpow.imag),
        np.ascontiguousarray(coef[:, columns[0]] * scale),
        np.ascontiguousarray(coef[:, columns[1]] * scale),
        np.ascontiguousarray(zback.real),
        np.ascontiguousarray(zback.imag),
        base=base,
    )
