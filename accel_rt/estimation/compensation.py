"""Linearization-error compensation Δα_H (METHOD.md §4–5 and past it, §7).

Both modes reduce to the same closed form, an odd polynomial in the linear fit's
(c, s) = (α̂_C, α̂_S):

    Δα_H = c·F(c², s²) + s·G(c², s²)

with F, G small polynomials whose coefficients depend only on the settings. They are
computed here, once; per window the cost is a dozen array operations (nested Horner),
with c², s² shared with the amplitude.

* ``PaperCompensation`` — eq. (17) exactly: Δα_H = d_H·h, with h built from Â, φ̂ of the
  linear fit. Each term of h is sin/cos of φ̂ times a fixed sequence, so d_H·h is four
  precomputed dot products combined with powers of (α̂_C, α̂_S).
* ``RefinedCompensation`` — the bias of α̂_H is, exactly, d_H applied to the true swing
  (d_H annihilates what the basis represents). For the damped nonlinear pendulum (eq. 1)
  the swing is a real-analytic, odd function of its complex amplitude z = A·e^{iφ}, and so
  is the bias: a sum of terms A^n e^{imφ} with n, m odd, |m| ≤ n — an odd polynomial in
  (α̂_C, α̂_S). It is fitted once, at construction, to the estimator's own response to exact
  swings of eq. (1) (DOP853, rtol 1e-12) over the amplitude range of use: no Taylor
  truncation in ξ or in the nonlinearity, so it holds for strong damping, windows of any
  length and amplitudes to ``max_amplitude``; the bias of Â, φ̂ themselves is folded in.
* ``MaskedCompensation`` — the same exactness for windows with missing samples, whose GLS
  weights differ from the full window's (see the class).
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.integrate import solve_ivp

__all__ = [
    "OddPolynomial",
    "paper_compensation",
    "pendulum_swings",
    "RefinedCompensation",
    "MaskedCompensation",
]


class OddPolynomial:
    """Δα_H = c·F(c², s²) + s·G(c², s²); F, G of total degree ≤ L in (c², s²).

    ``f[a, b]``, ``g[a, b]`` multiply (c²)^a (s²)^b, a + b ≤ L (entries beyond are zero).
    """

    def __init__(self, f, g):
        self.f = np.asarray(f, dtype=float)
        self.g = np.asarray(g, dtype=float)
        self.order = self.f.shape[0] - 1

    @staticmethod
    def features(c, s, order):
        """Design rows for fitting: c·c2^a·s2^b then s·c2^a·s2^b, a + b ≤ order."""
        c2, s2 = c * c, s * s
        mono = [c2**a * s2**b for a in range(order + 1) for b in range(order + 1 - a)]
        return np.stack([c * m for m in mono] + [s * m for m in mono])

    @classmethod
    def from_vector(cls, coef, order):
        idx = [(a, b) for a in range(order + 1) for b in range(order + 1 - a)]
        f = np.zeros((order + 1, order + 1))
        g = np.zeros((order + 1, order + 1))
        n = len(idx)
        for k, (a, b) in enumerate(idx):
            f[a, b] = coef[k]
            g[a, b] = coef[n + k]
        return cls(f, g)

    @staticmethod
    def _horner(coef, c2, s2, order):
        """Σ_a (c²)^a Σ_b coef[a, b] (s²)^b by nested Horner (fewest operations measured)."""
        acc = None
        for a in range(order, -1, -1):
            row = coef[a]
            q = row[order - a]
            for b in range(order - a - 1, -1, -1):
                q = q * s2 + row[b]
            acc = q if acc is None else acc * c2 + q
        return acc

    def scalar(self, c: float, s: float) -> float:
        """The same polynomial for one window in Python floats (no numpy call overhead:
        the 1-sample-per-frame hot path); the operations are those of ``__call__``."""
        fl = self.__dict__.get("_float_coef")
        if fl is None:
            fl = self._float_coef = (self.f.tolist(), self.g.tolist())
        c2, s2 = c * c, s * s
        return c * self._horner(fl[0], c2, s2, self.order) + s * self._horner(
            fl[1], c2, s2, self.order
        )

    def __call__(self, c, s, c2=None, s2=None, out=None):
        c = np.asarray(c, dtype=float)
        s = np.asarray(s, dtype=float)
        if c2 is None:
            c2, s2 = c * c, s * s
        F = self._horner(self.f, c2, s2, self.order)
        G = self._horner(self.g, c2, s2, self.order)
        if out is None:
            return c * F + s * G
        np.multiply(c, F, out=out)
        out += s * G
        return out


def fixed_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b (a: (..., n, k), b: (k, m)) summed over k in einsum's own loops, one fixed
    order on one thread: the floats do not depend on the BLAS library's thread count."""
    return np.einsum("...ik,kj->...ij", a, b, optimize=False)


def paper_compensation(d_h, t, omega, xi, delta_omega, include_xi=True) -> OddPolynomial:
    """Eq. (17): h_i = (A³/192) sin 3θ_i − (A³/16) ω t_i cos θ_i − A ξ ω t_i sin θ_i
    + A Δω t_i cos θ_i, θ_i = ω t_i + φ̂; Δα_H = Σ d_H,i h_i, Â, φ̂ from the linear fit.

    Every term is sin/cos of φ̂ times a fixed sequence, so d_H·h needs four dot products:
    s3 = d_H·sin 3ωt, c3 = d_H·cos 3ωt, tc = d_H·(t cos ωt), ts = d_H·(t sin ωt). With
    A cos φ = c, A sin φ = s (A³cos 3φ = c³ − 3cs², A³sin 3φ = 3c²s − s³) this is exactly

        F = tc·Δω − ξω·ts + c²(s3/192 − ω·tc/16) + s²(−3·s3/192 − ω·tc/16)
        G = −ts·Δω − ξω·tc + c²(3·c3/192 + ω·ts/16) + s²(−c3/192 + ω·ts/16)

    With the damped basis the ξ term is left out (the basis already models the decay).
    """
    wt = omega * t
    s3 = d_h @ np.sin(3 * wt)
    c3 = d_h @ np.cos(3 * wt)
    tc = d_h @ (t * np.cos(wt))
    ts = d_h @ (t * np.sin(wt))
    xw = xi * omega if include_xi else 0.0
    f = np.array(
        [
            [tc * delta_omega - xw * ts, -3 * s3 / 192 - omega * tc / 16],
            [s3 / 192 - omega * tc / 16, 0.0],
        ]
    )
    g = np.array(
        [
            [-ts * delta_omega - xw * tc, -c3 / 192 + omega * ts / 16],
            [3 * c3 / 192 + omega * ts / 16, 0.0],
        ]
    )
    return OddPolynomial(f, g)


def pendulum_swings(amplitudes, omega, xi, t):
    """Exact swings of eq. (1) released from rest at each amplitude: array (L, len(t))."""
    amplitudes = np.asarray(amplitudes, dtype=float)
    n = amplitudes.size

    def rhs(_, y):
        th, v = y[:n], y[n:]
        return np.concatenate([v, -2.0 * xi * omega * v - omega * omega * np.sin(th)])

    y0 = np.concatenate([amplitudes, np.zeros(n)])
    sol = solve_ivp(rhs, (0.0, t[-1]), y0, method="DOP853", t_eval=t, rtol=1e-12, atol=1e-15)
    if not sol.success:  # pragma: no cover - DOP853 on a smooth pendulum does not fail
        raise RuntimeError(f"pendulum integration failed: {sol.message}")
    return sol.y[:n]


class RefinedCompensation(OddPolynomial):
    """Δα_H fitted to the estimator's own response to exact swings of eq. (1).

    Eq. (1) is autonomous in the 2-D state (α_v, α_v'), so the bias of a window depends
    only on the state at its start, equivalently on (α̂_C, α̂_S); swings released from rest
    at ``levels`` amplitudes, each viewed through windows sliding over one full period,
    sample that function over the whole range. The odd polynomial of the lowest order
    that fits them to ``tolerance`` is kept; ``fit_error`` is its worst misfit.
    """

    def __init__(self, weights, delta0, omega_true, xi, max_amplitude, levels=10, tolerance=1e-11):
        K = weights.shape[1]
        period = int(np.ceil(2 * np.pi / (omega_true * delta0)))
        shifts = max(period, 64)
        t = np.arange(K + shifts) * delta0
        # Amplitude levels spread to 10 % past the stated range, so the fit interpolates.
        amps = max_amplitude * 1.1 * np.arange(1, levels + 1) / levels
        swings = pendulum_swings(amps, omega_true, xi, t)
        #: the exact training swings of eq. (1), (levels, K + shifts): kept (≈ 10·(K + 200)
        #: floats) so that MaskedCompensation reuses them instead of integrating again
        self.training_swings = swings
        self.scale = float(max_amplitude)
        windows = sliding_window_view(swings, K, axis=1)  # (L, shifts+1, K)
        # (L, shifts+1, 3): true α_H = 0, so α̂_H is the bias; summed in einsum's fixed
        # order, not BLAS's (whose blocking follows its thread count: the map's last bits
        # would depend on OPENBLAS_NUM_THREADS)
        z = fixed_matmul(windows, weights.T)
        bias = z[..., 0].ravel()
        scale = float(max_amplitude)
        u = z[..., 1].ravel() / scale
        v = z[..., 2].ravel() / scale
        # Terms fall off as A²: order 2 (degree 5) is usually enough, 4 is the cap.
        for order in (1, 2, 3, 4):
            basis = self.features(u, v, order)
            coef, *_ = np.linalg.lstsq(basis.T, bias, rcond=None)
            fit_error = float(np.max(np.abs(bias - coef @ basis)))
            if fit_error <= tolerance:
                break
        # Undo the scaling: a term c^(2a+1)·s^(2b) was fitted in u = c/scale.
        n = len(coef) // 2
        idx = [(a, b) for a in range(order + 1) for b in range(order + 1 - a)]
        for k, (a, b) in enumerate(idx):
            coef[k] /= scale ** (2 * (a + b) + 1)
            coef[n + k] /= scale ** (2 * (a + b) + 1)
        poly = OddPolynomial.from_vector(coef, order)
        super().__init__(poly.f, poly.g)
        #: worst misfit of the bias map over the training swings (rad): the mode's own floor
        self.fit_error = fit_error


#: MaskedCompensation keeps the lowest order whose misfit of P·s is at most this fraction
#: of max |P·s| (the masked correction is linear in P·s, so it inherits the fraction).
MASKED_RELATIVE_TOLERANCE = 1e-5
#: training windows per amplitude level for the masked model: the odd polynomial of
#: order ≤ 4 has angular harmonics up to 9, so 48 phases per level over-determine it.
_MASKED_PHASES = 48
#: largest piece of training windows handled at once by MaskedCompensation (floats: 32 MB)
_MASKED_CHUNK_FLOATS = 1 << 22


class MaskedCompensation:
    """Exact refined compensation for a window with the samples at M missing.

    The masked GLS estimate of any window x is ẑ_M = D x − D[:, M]·Q⁻¹·(P x)_M (see
    ``accel_rt.stream.masked``: D the full-window weights, P = R⁻¹ − R⁻¹H D the residual
    precision, Q = P_MM). Applied to an exact swing s of eq. (1) (true α_H = 0) that gives
    the masked bias exactly:

        α̂_H,M = (D s)₀ − D[0, M]·Q⁻¹·(P s)_M,   (α̂_C, α̂_S)_M = u − D[1:3, M]·Q⁻¹·(P s)_M

    with u = ((D s)₁, (D s)₂) the full window's linear-fit states, on which the refined
    map already gives (D s)₀ = Δα_H(u). The full-window map applied to masked states
    misses the second term (≈ 4e-8 rad with a 50-sample gap at 2°). Like the bias, the
    vector P·s is a real-analytic odd function of the swing's state, hence of u: here it is
    fitted once, on the refined compensation's own training swings, as an odd polynomial
    with vector coefficients,

        P·s(u) ≈ Σ_k φ_k(u/scale)·W[:, k]      (φ_k = OddPolynomial.features, order ≤ 4)

    and per masked window (Q already factored by the masked solve)

        w = W[M]·φ(u),  y = Q⁻¹ w,  Δα_H,M = Δα_H(u) − D[0, M]·y,  u = (α̂_C, α̂_S)_M + D[1:3, M]·y

    solved for u by fixed-point iteration from u = (α̂_C, α̂_S)_M (the D[1:3, M]·y shift is
    ~1e-7 of the amplitude: one or two steps). Cost per window O(g·k + g²) for g missing
    samples and k ≤ 30 terms, below the masked solve's O(K·g).
    """

    def __init__(self, refined: RefinedCompensation, D, RiH, solve):
        """``D`` (p, K) full-window weights, ``RiH`` (K, p) R⁻¹H, ``solve`` X ↦ R⁻¹X."""
        swings = refined.training_swings
        K = D.shape[1]
        shifts = swings.shape[1] - K
        step = max(1, shifts // _MASKED_PHASES)
        windows = sliding_window_view(swings, K, axis=1)[:, ::step]  # (L, m, K) view
        n = windows.shape[0] * windows.shape[1]
        # Windows in pieces of ≤ _MASKED_CHUNK_FLOATS floats: P·s of every training window
        # at once would be n·K floats (400 MB at K = 10⁵); below that size it is cached.
        per = max(1, _MASKED_CHUNK_FLOATS // K)
        pieces = [(a, min(a + per, n)) for a in range(0, n, per)]

        def flat(a, b):
            rows = np.arange(a, b)
            return windows[rows // windows.shape[1], rows % windows.shape[1]]  # (b−a, K)

        # (n, p) full-window states; products in a fixed order (``fixed_matmul``)
        Z = np.concatenate([fixed_matmul(flat(a, b), D.T) for a, b in pieces])
        cache = {}

        def residual_precision(a, b):
            """P·s = R⁻¹s − R⁻¹H·(D s) of training windows a..b: (b−a, K)."""
            if (a, b) in cache:
                return cache[a, b]
            S = flat(a, b)
            Ps = solve(np.ascontiguousarray(S.T)).T - fixed_matmul(Z[a:b], RiH.T)
            if len(pieces) == 1:
                cache[a, b] = Ps
            return Ps

        self.scale = refined.scale
        u, v = Z[:, 1] / self.scale, Z[:, 2] / self.scale
        for order in (1, 2, 3, 4):
            basis = OddPolynomial.features(u, v, order)  # (k, n)
            # k ≤ 30 terms, K right-hand sides: the pseudo-inverse of the small design once
            # (LAPACK's lstsq would work on the whole (n, K) right-hand side)
            pinv = np.linalg.pinv(basis.T)  # (k, n)
            coef = sum(fixed_matmul(pinv[:, a:b], residual_precision(a, b)) for a, b in pieces)
            peak = misfit = 0.0
            for a, b in pieces:
                Ps = residual_precision(a, b)
                peak = max(peak, float(np.max(np.abs(Ps))))
                misfit = max(misfit, float(np.max(np.abs(Ps - basis[:, a:b].T @ coef))))
            if misfit <= MASKED_RELATIVE_TOLERANCE * peak:
                break
        self.order = order
        #: W (K, k): row i holds the coefficients of (P·s)_i, so W[M] is one gather
        self.columns = np.ascontiguousarray(coef.T)
        self.columns.setflags(write=False)
        #: worst misfit of P·s over the training windows relative to max |P·s|
        self.fit_error = misfit / peak if peak > 0 else 0.0
        self.full = refined
        self._index = [(a, b) for a in range(order + 1) for b in range(order + 1 - a)]

    def features(self, c: float, s: float) -> list[float]:
        """φ(u/scale) for one window, as Python floats (k ≤ 30 terms: no numpy calls)."""
        u, v = c / self.scale, s / self.scale
        u2, v2 = u * u, v * v
        mono = [u2**a * v2**b for a, b in self._index]
        return [u * m for m in mono] + [v * m for m in mono]
