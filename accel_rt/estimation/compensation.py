"""Linearization-error compensation Δα_H (METHOD.md §4–5 and past it, §7).

Both modes reduce to a closed form in the linear fit's (α̂_C, α̂_S), evaluated for every
window with a few array operations; everything that depends only on the settings is
precomputed here.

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

__all__ = ["PaperCompensation", "RefinedCompensation", "odd_features"]


class PaperCompensation:
    """Eq. (17): h_i = (A³/192) sin 3θ_i − (A³/16) ω t_i cos θ_i − A ξ ω t_i sin θ_i
    + A Δω t_i cos θ_i, θ_i = ω t_i + φ̂; Δα_H = Σ d_H,i h_i.

    With the damped basis the ξ term is left out (the basis already models the decay).
    """

    def __init__(self, d_h, t, omega, xi, delta_omega, include_xi=True):
        wt = omega * t
        self.s3 = d_h @ np.sin(3 * wt)
        self.c3 = d_h @ np.cos(3 * wt)
        self.tc = d_h @ (t * np.cos(wt))
        self.ts = d_h @ (t * np.sin(wt))
        self.omega = omega
        self.xi_omega = xi * omega if include_xi else 0.0
        self.delta_omega = delta_omega

    def __call__(self, alpha_c, alpha_s):
        c, s = alpha_c, alpha_s
        a2 = c * c + s * s
        # A³cos3φ = Re z³, A³sin3φ = Im z³ with z = α̂_C + iα̂_S = A e^{iφ}.
        re3 = c * (c * c - 3 * s * s)
        im3 = s * (3 * c * c - s * s)
        out = (re3 * self.s3 + im3 * self.c3) / 192.0
        out += (self.delta_omega - a2 * (self.omega / 16.0)) * (c * self.tc - s * self.ts)
        if self.xi_omega:
            out -= self.xi_omega * (c * self.ts + s * self.tc)
        return out


def _odd_terms(degree):
    """(m, q) pairs of the terms z^m·|z|^(2q) with m odd and m + 2q ≤ degree."""
    return [(m, q) for m in range(1, degree + 1, 2) for q in range((degree - m) // 2 + 1)]


def _harmonics(u, v, degree):
    """Re and Im of z^m for odd m ≤ degree, z = u + iv, by real recurrences."""
    x2 = u * u - v * v
    y2 = 2.0 * u * v
    re, im = {1: u}, {1: v}
    for m in range(3, degree + 1, 2):
        re[m] = re[m - 2] * x2 - im[m - 2] * y2
        im[m] = re[m - 2] * y2 + im[m - 2] * x2
    return re, im


def odd_features(u, v, degree):
    """Real basis of the odd polynomials in (u, v) of degree ≤ degree: rows Re/Im(z^m)|z|^2q."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    r2 = u * u + v * v
    re, im = _harmonics(u, v, degree)
    rows = []
    for m, q in _odd_terms(degree):
        rows.append(re[m] * r2**q)
        rows.append(im[m] * r2**q)
    return np.stack(rows)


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


class RefinedCompensation:
    """Δα_H as an odd polynomial in (α̂_C, α̂_S)/A_max, fitted to exact pendulum swings."""

    def __init__(self, weights, delta0, omega_true, xi, max_amplitude, degree=7, levels=10):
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
        self.scale = float(max_amplitude)
        self.degree = degree
        basis = odd_features(z[..., 1].ravel() / self.scale, z[..., 2].ravel() / self.scale,
                             degree)
        coef, *_ = np.linalg.lstsq(basis.T, bias, rcond=None)
        self.coef = coef
        resid = bias - coef @ basis
        #: worst misfit of the bias map over the training swings (rad): the mode's own floor
        self.fit_error = float(np.max(np.abs(resid)))

    def __call__(self, alpha_c, alpha_s):
        u = np.asarray(alpha_c, dtype=float) / self.scale
        v = np.asarray(alpha_s, dtype=float) / self.scale
        r2 = u * u + v * v
        re, im = _harmonics(u, v, self.degree)
        # Σ_m Re(z^m)·Pr_m(|z|²) + Im(z^m)·Pi_m(|z|²), each P_m by Horner in |z|².
        out = 0.0
        k = 0
        for m in range(1, self.degree + 1, 2):
            nq = (self.degree - m) // 2 + 1
            cr = self.coef[k:k + 2 * nq:2]
            ci = self.coef[k + 1:k + 2 * nq:2]
            k += 2 * nq
            pr, pi = cr[-1], ci[-1]
            for q in range(nq - 2, -1, -1):
                pr = pr * r2 + cr[q]
                pi = pi * r2 + ci[q]
            out = out + re[m] * pr + im[m] * pi
        return out
