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
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.integrate import solve_ivp

__all__ = ["OddPolynomial", "paper_compensation", "RefinedCompensation"]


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
        return (c * self._horner(fl[0], c2, s2, self.order)
                + s * self._horner(fl[1], c2, s2, self.order))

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
    f = np.array([[tc * delta_omega - xw * ts, -3 * s3 / 192 - omega * tc / 16],
                  [s3 / 192 - omega * tc / 16, 0.0]])
    g = np.array([[-ts * delta_omega - xw * tc, -c3 / 192 + omega * ts / 16],
                  [3 * c3 / 192 + omega * ts / 16, 0.0]])
    return OddPolynomial(f, g)


def _pendulum_swings(amplitudes, omega, xi, t):
    """Exact swings of eq. (1) released from rest at each amplitude: array (L, len(t))."""
    amplitudes = np.asarray(amplitudes, dtype=float)
    n = amplitudes.size

    def rhs(_, y):
        th, v = y[:n], y[n:]
        return np.concatenate([v, -2.0 * xi * omega * v - omega * omega * np.sin(th)])

    y0 = np.concatenate([amplitudes, np.zeros(n)])
    sol = solve_ivp(rhs, (0.0, t[-1]), y0, method="DOP853", t_eval=t,
                    rtol=1e-12, atol=1e-15)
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

    def __init__(self, weights, delta0, omega_true, xi, max_amplitude, levels=10,
                 tolerance=1e-11):
        K = weights.shape[1]
        period = int(np.ceil(2 * np.pi / (omega_true * delta0)))
        shifts = max(period, 64)
        t = np.arange(K + shifts) * delta0
        # Amplitude levels spread to 10 % past the stated range, so the fit interpolates.
        amps = max_amplitude * 1.1 * np.arange(1, levels + 1) / levels
        swings = _pendulum_swings(amps, omega_true, xi, t)
        windows = sliding_window_view(swings, K, axis=1)  # (L, shifts+1, K)
        z = windows @ weights.T  # (L, shifts+1, 3): true α_H = 0, so α̂_H is the bias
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
