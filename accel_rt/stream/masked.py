"""Exact GLS on the samples present: windows with missing samples.

A window of K samples with the samples at positions M (|M| = g) missing is estimated by
GLS on the samples present, with R restricted to them. That equals GLS on the full
window with one indicator column per missing sample, for any R, and the block
(Schur/Woodbury) form of that augmented fit needs only precomputed full-window
quantities plus g columns of R⁻¹:

    P = R⁻¹ − R⁻¹H (HᵀR⁻¹H)⁻¹ HᵀR⁻¹            (residual precision)
    β̂_M = D x − D[:, M] · P_MM⁻¹ · (P x)_M
    cov_M = cov + D[:, M] · P_MM⁻¹ · D[:, M]ᵀ

with D = (HᵀR⁻¹H)⁻¹HᵀR⁻¹ the full-window weights (all p columns), P_MM = (R⁻¹)_MM −
(R⁻¹H)_M D[:, M] and (P x)_M = (R⁻¹x)_M − (R⁻¹H)_M D x. The weights on the missing
samples come out exactly zero, so their stored values never matter. Cost per window:
O(K·(p + g)) for the products with x and O(g³) for the small solve; the columns R⁻¹e_k
come from one structured solve: for K ≤ FULL_INVERSE_MAX_K the whole R⁻¹ is built once on
the first gap (a gap slides through every position), beyond that columns are solved
and cached by position.

Compensation (refined mode): the masked weights are not the full window's, so the
full-window bias map Δα_H(α̂_C, α̂_S) misses part of a masked window's bias (up to 4e-8 rad
with a 50-sample gap at 2°). ``MaskedCompensation`` (accel_rt.estimation.compensation)
models P·s of the exact swings; with the Q factor of the solve above, the masked window's
Δα_H costs O(g·k + g²) more (``estimate_many(..., delta=True)``, ``set_compensation``).
"""

from __future__ import annotations

from collections import OrderedDict
from operator import mul

import numpy as np
import scipy.linalg as sla
from scipy.linalg import lapack

from ..estimation import AR1Noise, WhiteNoise, WindowEstimator
from ..estimation.compensation import MaskedCompensation, RefinedCompensation

__all__ = ["MaskedSolver", "FULL_INVERSE_MAX_K"]

#: The fixed-point solve for the full-window states u of a masked window stops when a step
#: moves them by less than this fraction of the refined map's amplitude scale (the bias
#: changes by ≈ 3·Δα_H/A per unit of u: far below rounding), or after _FIXED_POINT_STEPS.
_FIXED_POINT_TOL = 1e-10
_FIXED_POINT_STEPS = 8

#: Up to this window length the full R⁻¹ is kept (K²·8 bytes: 32 MB at K = 2000).
FULL_INVERSE_MAX_K = 4096


class MaskedSolver:
    """Masked-window GLS for one ``WindowEstimator`` (its design, noise and K)."""

    def __init__(self, est: WindowEstimator, cache_columns: int = 256) -> None:
        self.K = K = est.window
        H = est.design.matrix()
        self._noise = est.noise
        comps = est.noise.components()
        n_ar1 = sum(isinstance(c, AR1Noise) for c in comps)
        structured = all(isinstance(c, WhiteNoise | AR1Noise) for c in comps) and n_ar1 <= 1
        self._factor = None
        if not structured and K <= 3000:
            # a general Toeplitz R: factor once here instead of once per solve
            self._factor = sla.cho_factor(est.noise.covariance(K), check_finite=False)
        self.H = H
        A = self._solve(H)  # R⁻¹H (K, p)
        B = H.T @ A
        B = 0.5 * (B + B.T)
        chol = sla.cho_factor(B)
        self.D = np.ascontiguousarray(sla.cho_solve(chol, A.T))  # (p, K)
        self.cov = sla.cho_solve(chol, np.eye(B.shape[0]))  # (p, p)
        self.A = A
        self.p = H.shape[1]
        self._cols: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cache_columns = int(cache_columns)
        self._rinv = None
        self._est = est
        comp = est.bias_map
        #: the masked windows' exact refined compensation (None for "none" / "paper": those
        #: keep the full-window closed form)
        self.compensation = (
            MaskedCompensation(comp, self.D, A, self._solve)
            if isinstance(comp, RefinedCompensation)
            else None
        )

    def _solve(self, rhs: np.ndarray) -> np.ndarray:
        if self._factor is not None:
            return sla.cho_solve(self._factor, rhs, check_finite=False)
        return self._noise.solve(rhs)

    def rinv_columns(self, positions) -> np.ndarray:
        """R⁻¹e_k for the given window positions: array (K, g)."""
        positions = [int(k) for k in positions]
        missing = [k for k in positions if k not in self._cols]
        if missing:
            E = np.zeros((self.K, len(missing)))
            E[missing, np.arange(len(missing))] = 1.0
            cols = self._solve(E)
            for j, k in enumerate(missing):
                self._cols[k] = np.ascontiguousarray(cols[:, j])
        out = np.empty((self.K, len(positions)))
        for j, k in enumerate(positions):
            col = self._cols[k]
            self._cols.move_to_end(k)
            out[:, j] = col
        while len(self._cols) > max(self._cache_columns, len(positions)):
            self._cols.popitem(last=False)
        return out

    @property
    def rinv(self) -> np.ndarray | None:
        """The full R⁻¹ (K×K), built on first use when K ≤ FULL_INVERSE_MAX_K (a gap
        slides through every window position, so every column is needed eventually:
        one O(K²) structured solve once beats a column solve per window)."""
        if self._rinv is None and self.K <= FULL_INVERSE_MAX_K:
            Ri = self._solve(np.eye(self.K))
            self._rinv = np.ascontiguousarray(0.5 * (Ri + Ri.T))
        return self._rinv

    def rinv_block(self, positions) -> np.ndarray:
        """(R⁻¹)_MM for window positions M: array (g, g)."""
        M = np.asarray(positions, dtype=np.intp)
        Ri = self.rinv
        if Ri is not None:
            return Ri[np.ix_(M, M)]
        todo = [int(k) for k in M if int(k) not in self._cols]
        if todo:
            E = np.zeros((self.K, len(todo)))
            E[todo, np.arange(len(todo))] = 1.0
            cols = self._solve(E)
            for j, k in enumerate(todo):
                self._cols[k] = np.ascontiguousarray(cols[:, j])
        out = np.empty((M.size, M.size))
        cols = self._cols
        for j, k in enumerate(M.tolist()):
            out[j] = cols[k][M]
            cols.move_to_end(k)
        while len(cols) > max(self._cache_columns, M.size):
            cols.popitem(last=False)
        return out

    def _masked_delta(self, z, M, chol, DM) -> float:
        """Δα_H of a masked window with states z (3,), missing M, Q's Cholesky factor chol
        and DM = D[:, M] (``MaskedCompensation``: w = W[M]·φ(u), Δα_H = Δα_H(u) − D[0,M]·Q⁻¹w,
        u = (α̂_C, α̂_S) + D[1:3, M]·Q⁻¹w by fixed point)."""
        comp = self.compensation
        if comp is None:
            return self._est.compensate(float(z[1]), float(z[2]))
        # y = Q⁻¹·W[M]·φ(u) is linear in φ, so the fixed point runs on the 3×k matrix
        # G = D[:3, M]·Q⁻¹·W[M] alone: one solve with 3 right-hand sides (Q symmetric).
        V, _ = lapack.dpotrs(chol[0], DM[:3].T, lower=chol[1])
        gh, gc, gs = (V.T @ comp.columns[M]).tolist()
        c0, s0 = float(z[1]), float(z[2])
        c, s = c0, s0
        tol = _FIXED_POINT_TOL * comp.scale
        for _ in range(_FIXED_POINT_STEPS):
            phi = comp.features(c, s)
            c_new = c0 + sum(map(mul, gc, phi))
            s_new = s0 + sum(map(mul, gs, phi))
            moved = abs(c_new - c) + abs(s_new - s)
            c, s = c_new, s_new
            if moved <= tol:
                break
        h = sum(map(mul, gh, phi))  # φ of the last step (u has moved by ≤ tol since)
        return comp.full.scalar(c, s) - h

    def set_compensation(self, r, windows, delta) -> None:
        """Overwrite Δα_H, α̂_0H and the acceleration of the masked ``windows`` of a
        finished result r (``WindowEstimator.finish`` arrays) with ``delta`` from
        ``estimate_many(..., delta=True)``; a no-op without a MaskedCompensation (the
        full-window closed form is then what those modes define)."""
        if self.compensation is None or not len(windows):
            return
        r.delta_alpha_h[windows] = delta
        a0 = r.alpha_h[windows] - delta
        r.alpha_0h[windows] = a0
        r.acceleration[windows] = a0 * self._est.k_alpha

    def chi2_many(self, X: np.ndarray, missing: list, beta: np.ndarray) -> np.ndarray:
        """χ² of masked windows X (n, K) with their fits ``beta`` (n, p): the GLS residual
        form of the samples present, r_pᵀ·(R_pp)⁻¹·r_p (K − p − g degrees of freedom).

        With r0 the residual, 0 at the missing positions M, and w = R⁻¹·r0 (one
        structured solve), r_pᵀ(R_pp)⁻¹r_p = r0ᵀw − w_Mᵀ·((R⁻¹)_MM)⁻¹·w_M (the Schur
        complement: R_pp⁻¹ is R⁻¹ with M eliminated). Window by window (a window's floats
        whatever the batch); the values stored at M never enter."""
        n = X.shape[0]
        out = np.empty(n)
        HT = self.H.T
        for j in range(n):
            r0 = X[j] - beta[j] @ HT
            M = np.asarray(missing[j], dtype=np.intp)
            r0[M] = 0.0
            w = self._solve(r0)
            q = float(r0 @ w)
            if M.size:
                wM = w[M]
                q -= float(wM @ np.linalg.solve(self.rinv_block(M), wM))
            out[j] = q
        return out

    def estimate_many(self, X: np.ndarray, missing: list, delta: bool = False, chi2: bool = False):
        """Masked estimates of the windows X (n, K), each with its own missing positions.

        Window by window, with products of fixed shapes, so that a window's floats do not
        depend on which other windows share the call (a replay batches differently from
        the live loop). Returns (Z (n, 3), sigma (n,), ok (n,) bool — False where the
        samples present do not identify the model), and with ``delta=True`` also Δα_H (n,)
        of each window (its masked refined compensation, NaN where not ok), then with
        ``chi2=True`` each window's χ² (``chi2_many``; NaN where not ok)."""
        D, A = self.D, self.A
        n = X.shape[0]
        BF = np.empty((n, D.shape[0]))
        for j in range(n):
            BF[j] = D @ X[j]
        Ri = self.rinv
        Y = None if Ri is not None else self._solve(np.ascontiguousarray(X.T))  # (K, n)
        Z = np.empty((n, 3))
        sig = np.empty(n)
        ok = np.ones(n, dtype=bool)
        dl = np.empty(n) if delta else None
        beta = np.empty((n, D.shape[0])) if chi2 else None
        c00 = self.cov[0, 0]
        for j in range(n):
            M = np.asarray(missing[j], dtype=np.intp)
            if M.size == 0:
                Z[j] = BF[j, :3]
                if chi2:
                    beta[j] = BF[j]
                sig[j] = np.sqrt(c00)
                if delta:
                    dl[j] = self._est.compensate(float(Z[j, 1]), float(Z[j, 2]))
                continue
            DM = D[:, M]
            AM = A[M]
            Q = self.rinv_block(M) - AM @ DM
            Q = 0.5 * (Q + Q.T)
            try:
                chol = sla.cho_factor(Q, check_finite=False)
            except np.linalg.LinAlgError:
                ok[j] = False
                Z[j] = np.nan
                sig[j] = np.nan
                if chi2:
                    beta[j] = 0.0
                if delta:
                    dl[j] = np.nan
                continue
            u = (Ri[M] @ X[j] if Y is None else Y[M, j]) - AM @ BF[j]
            y = sla.cho_solve(chol, u, check_finite=False)
            Z[j] = BF[j, :3] - DM[:3] @ y
            if chi2:
                beta[j] = BF[j] - DM @ y
            d0 = DM[0]
            sig[j] = np.sqrt(c00 + d0 @ sla.cho_solve(chol, d0, check_finite=False))
            if delta:
                dl[j] = self._masked_delta(Z[j], M, chol, DM)
        out = (Z, sig, ok) + ((dl,) if delta else ())
        if chi2:
            c2 = self.chi2_many(X, missing, beta)
            c2[~ok] = np.nan
            out += (c2,)
        return out

    def estimate(self, x: np.ndarray, missing: np.ndarray, delta: bool = False):
        """(α̂_H, α̂_C, α̂_S) and σ(α̂_H) of window x with the samples at ``missing``
        (window positions) left out. Returns (z (3,), sigma_alpha_h) — with ``delta=True``
        (z, sigma_alpha_h, Δα_H) — or None when the samples present do not identify the
        model."""
        D, A = self.D, self.A
        M = np.asarray(missing, dtype=np.intp)
        bf = D @ x
        if M.size == 0:
            z = bf[:3].copy()
            sg = float(np.sqrt(self.cov[0, 0]))
            if delta:
                return z, sg, self._est.compensate(float(z[1]), float(z[2]))
            return z, sg
        Ri = self.rinv
        RiE = Ri[:, M] if Ri is not None else self.rinv_columns(M)  # (K, g)
        DM = D[:, M]  # (p, g)
        AM = A[M]  # (g, p)
        Q = RiE[M] - AM @ DM
        Q = 0.5 * (Q + Q.T)
        u = RiE.T @ x - AM @ bf
        try:
            chol = sla.cho_factor(Q, check_finite=False)
        except np.linalg.LinAlgError:
            return None
        y = sla.cho_solve(chol, u, check_finite=False)
        z = bf[:3] - DM[:3] @ y
        d0 = DM[0]
        var = self.cov[0, 0] + d0 @ sla.cho_solve(chol, d0, check_finite=False)
        if delta:
            return z, float(np.sqrt(var)), self._masked_delta(z, M, chol, DM)
        return z, float(np.sqrt(var))

    def weights(self, missing) -> np.ndarray:
        """Masked weights (3, K) for a window with ``missing`` positions (zero there)."""
        eye = np.eye(self.K)
        out = np.empty((3, self.K))
        for k in range(self.K):
            r = self.estimate(eye[k], missing)
            out[:, k] = r[0]
        return out
