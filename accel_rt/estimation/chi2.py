"""The GLS residual quadratic form of a window: χ² = rᵀR⁻¹r, r = x − H·ẑ (issue 14).

With ẑ = D_full·x the full p-vector of the fit and B = HᵀR⁻¹H,

    χ² = yᵀR⁻¹y − ẑ_yᵀ·B·ẑ_y,   y = x − x0,  ẑ_y = ẑ − x0·e_const

(the constant column is in H, so the residual of y is that of x; a level x0 near the
window's keeps both terms small). Degrees of freedom K − p. ``Q1 = yᵀR⁻¹y`` has a
closed form per window for the structured models (``Chi2Form``):

* white σ²:   Q1 = Σ y² / σ²;
* AR(1) σ², ρ (stationary):
  Q1 = [Σ_{i=1}^{K−1} (y_i − ρ·y_{i−1})² + (1 − ρ²)·y_0²] / (σ²(1 − ρ²));
* white s² + AR(1) σ_d², ρ: R⁻¹ = (I − σ_d²·M⁻¹)/s², M = s²P + σ_d²I tridiagonal
  (P the precision of the unit correlation ρ^|i−k|), and M⁻¹ = c·r^|i−k| + V·β·Vᵀ
  exactly, V = [r^i, r^(K−1−i)]
  (r the edge root of ``NoiseModel.edge_roots``, c = 1/(a + 2br), β 2×2 from two
  banded solves), so yᵀM⁻¹y = c·(Σy² + 2·Σ_k y_k·F_k) + [h, t]·β·[h, t]ᵀ with F_k the
  causal one-pole Σ_{i<k} r^(k−i)·y_i inside the window and h, t the edge sums
  Σ r^i·y_i, Σ r^(K−1−i)·y_i.

Precision: Q1 and Q2 each carry the swing's energy A²K/(2S), S the noise spectrum at
the swing frequency (σ² for white noise); χ² ≈ K is their difference, so the sliding
sums' rounding (prefix sums over a chunk of C + K samples, the states' ~1e-14 rad) is
amplified by A²/S. Measured (tools/bench_consistency.py): the worst relative error of
χ² is ≲ 1e-17·(C + K)·A²/S — 1e-5 … 6e-5 at the default instrument (σ = 1e-6 rad, 2°),
1e-3 at σ = 1e-7, 20 % at σ = 1e-8 (:func:`sliding_relative_error`;
``WindowEstimator`` warns when it exceeds a tenth of χ²'s own spread √(2/dof)). The
direct residual (``WindowEstimator.estimate``) has no such floor.

General noise (a measured autocovariance): no sliding form; ``window`` solves with a
Cholesky factor of R computed once (O(K²) a window).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
from scipy.signal import lfilter

from .noise import AR1Noise, NoiseModel, WhiteNoise

__all__ = [
    "Chi2Form",
    "mismatch_threshold",
    "MISMATCH_P",
    "noise_spectrum",
    "sliding_relative_error",
    "check_sliding_precision",
]

#: Default tail probability of the χ²(K − p) law beyond which a window is flagged as a
#: model mismatch: 1e-4, so clean windows with the right R raise 0.01 % false alarms,
#: 10× under the 0.1 % budget of issue 14 — and verified: 6–11 alarms in 1e5 disjoint
#: windows (10 expected) for white, AR(1) and white + AR(1) noise at K = 2000
#: (tools/bench_consistency.py). The test is sharp at large K: at K = 2000 an R whose σ
#: is 1 % too small gives 0.11 % alarms, 2 % too small 0.76 % (docs/ACCURACY.md §5).
MISMATCH_P = 1e-4
_ONE = np.ones(1)


def mismatch_threshold(dof: int, p: float = MISMATCH_P) -> float:
    """The χ²(dof) quantile with upper-tail probability p (computed once, at build)."""
    if not (0.0 < p < 1.0):
        raise ValueError(f"mismatch_p = {p!r}: must be a probability in (0, 1)")
    if dof < 1:
        raise ValueError(f"dof = {dof}: the window has no residual degrees of freedom")
    from scipy.stats import chi2

    return float(chi2.isf(p, dof))


def noise_spectrum(noise: NoiseModel, theta: float, lags: int = 1 << 16) -> float:
    """S(θ) = Σ_k r_|k|·e^(−ikθ) of the noise at θ rad a sample (white σ², AR(1)
    σ²(1 − ρ²)/|1 − ρe^(−iθ)|², other terms from their first ``lags`` lags)."""
    total = 0.0
    for c in noise.components():
        if isinstance(c, WhiteNoise):
            total += c.sigma**2
        elif isinstance(c, AR1Noise):
            total += c.sigma**2 * (1.0 - c.rho**2) / abs(1.0 - c.rho * np.exp(-1j * theta)) ** 2
        else:
            r = c.autocovariance(lags)
            total += float(r[0] + 2.0 * np.sum(r[1:] * np.cos(theta * np.arange(1, r.size))))
    return total


#: Worst relative error of the sliding χ² per sample of the prefix sums' span and per
#: unit of A²/S, measured by tools/bench_consistency.py: 0.1–0.4e-17 over 16 windows at
#: σ = 1e-8 … 1e-5 (section 6), 0.3–0.8e-17 over 8192 windows (section 1), K = 2000,
#: C = 8192 (damped, robust) and 32768 (linear); rounded up.
SLIDING_ERROR_PER_SAMPLE = 1e-17


def sliding_relative_error(
    amplitude: float, noise: NoiseModel, theta: float, K: int, chunk: int
) -> float:
    """Predicted worst relative error of χ² computed by sliding sums (``process``, the
    streaming evaluator) for a swing of ``amplitude`` rad at θ = ω·δ0 rad a sample, in
    windows of K samples grouped in chunks of ``chunk`` (``WeightPlan.chunk``): Q1 − Q2
    cancels the swing's energy, so the sums' rounding grows as (C + K)·A²/S(θ)."""
    s = noise_spectrum(noise, theta)
    return SLIDING_ERROR_PER_SAMPLE * (chunk + K) * amplitude**2 / s


def check_sliding_precision(relative_error: float, dof: int, amplitude: float) -> bool:
    """Warn (``AccuracyWarning``) when the sliding χ² may be off by more than a tenth of
    its own spread √(2/dof): its ``mismatch`` is then unreliable. Returns True when it
    warned."""
    limit = 0.1 * math.sqrt(2.0 / dof)
    if not relative_error > limit:
        return False
    import warnings

    from .diagnostics import AccuracyWarning

    warnings.warn(
        f"χ² by sliding sums (process, streaming) may be off by {relative_error:.1e} "
        f"(relative) for swings up to max_amplitude = {amplitude:.3g} rad at this noise "
        f"level, more than {limit:.1e} (a tenth of χ²'s spread): Q1 − Q2 cancels the "
        "swing's energy A²/S. mismatch flags are unreliable; lower max_amplitude to the "
        "largest swing expected, shorten the window, or take χ² from estimate() (the "
        "direct residual)",
        AccuracyWarning,
        stacklevel=3,
    )
    return True


class Chi2Form:
    """Q1 = yᵀR⁻¹y for windows of K samples under ``noise``: ``kind`` "white", "ar1",
    "white_ar1" (closed forms above) or "general" (a dense factor of R)."""

    def __init__(self, noise: NoiseModel, K: int) -> None:
        self.K = K = int(K)
        parts = noise.components()
        white = [c for c in parts if isinstance(c, WhiteNoise)]
        ar1 = [c for c in parts if isinstance(c, AR1Noise)]
        other = [c for c in parts if not isinstance(c, WhiteNoise | AR1Noise)]
        s2 = float(sum(c.sigma**2 for c in white))
        if not other and len(ar1) == 1 and ar1[0].rho == 0.0:
            s2 += ar1[0].sigma ** 2  # ρ = 0: white after all
            ar1 = []
        self.s2 = s2
        if other or len(ar1) > 1:
            self.kind = "general"
            self._noise, self._factor = noise, None  # factored on first use, O(K³)
            return
        if not ar1:
            if s2 <= 0:
                raise ValueError(f"noise = {noise!r}: total variance is zero, R is singular")
            self.kind = "white"
            return
        a = ar1[0]
        self.sd2, self.rho = float(a.sigma**2), float(a.rho)
        rho = self.rho
        if s2 == 0:
            self.kind = "ar1"
            self.scale = 1.0 / (self.sd2 * (1.0 - rho * rho))
            return
        self.kind = "white_ar1"
        (r,) = noise.edge_roots()
        self.r = r
        # M = s²P + σ_d²I (P the precision of the unit AR(1) correlation ρ^|i−k|):
        # tridiagonal, interior a, off-diagonal b.
        q = 1.0 / (1.0 - rho * rho)
        av = s2 * (1.0 + rho * rho) * q + self.sd2
        bv = -s2 * rho * q
        self.c = 1.0 / (av + 2.0 * bv * r)
        ab = np.empty((2, K))
        ab[0, :] = bv
        ab[1, :] = av
        ab[1, 0] = ab[1, -1] = s2 * q + self.sd2
        i = np.arange(K, dtype=float)
        E = np.zeros((K, 2))
        E[0, 0] = E[-1, 1] = 1.0
        cols = sla.solveh_banded(ab, E, check_finite=False)  # M⁻¹[e_0, e_(K−1)]
        V = np.stack([r**i, r ** (K - 1 - i)], 1)
        delta = cols - self.c * V  # the Toeplitz part's columns 0 and K−1 are c·V
        W = np.array([[1.0, r ** (K - 1)], [r ** (K - 1), 1.0]])  # Vᵀ[e_0, e_(K−1)]
        beta = np.linalg.lstsq(V, delta, rcond=None)[0] @ np.linalg.inv(W)
        self.beta = 0.5 * (beta + beta.T)
        self._V = np.ascontiguousarray(V)  # the edge sums of one window: y @ V
        self.edge_sum = float(np.sum(r**i))  # Σ r^i = Σ r^(K−1−i): a level's edge sums

    @property
    def n_rows(self) -> int:
        """Rows of per-window sums the evaluator adds for this form: the chunk level x0,
        then white: Σy²; AR(1): Σ_(i≥1) (y_i − ρy_(i−1))², y_0²; white + AR(1): Σy²,
        Σ y_k·F_k (F the one-pole from the chunk start), F at the window's start — Q1 from
        them (with the plan's edge rows) in ``_kernels.chi2_rows``."""
        return {"white": 2, "ar1": 3, "white_ar1": 4}.get(self.kind, 0)

    # -- one window -----------------------------------------------------------------------
    def window(self, y: np.ndarray) -> float:
        """Q1 = yᵀR⁻¹y of one window y (K,), directly (O(K); general noise O(K²))."""
        if self.kind == "general":
            if self._factor is None:
                self._factor = sla.cho_factor(self._noise.covariance(self.K), check_finite=False)
            return float(y @ sla.cho_solve(self._factor, y, check_finite=False))
        if self.kind == "white":
            return float(y @ y) / self.s2
        if self.kind == "ar1":
            e = y[1:] - self.rho * y[:-1]
            return (float(e @ e) + (1.0 - self.rho**2) * float(y[0]) ** 2) * self.scale
        r = self.r
        G = lfilter(_ONE, (1.0, -r), y)  # G_k = Σ_{i≤k} r^(k−i) y_i
        cross = r * float(y[1:] @ G[:-1])  # Σ_k y_k·F_k, F_k = r·G_(k−1)
        ht = y @ self._V
        yy = float(y @ y)
        yMy = self.c * (yy + 2.0 * cross) + float(ht @ self.beta @ ht)
        return (yy - self.sd2 * yMy) / self.s2


#: Window phases per amplitude level sampled for the swing residual map (enough to
#: resolve its dependence on where in the period the window starts).
_SWING_PHASES = 48


class SwingResidual:
    """λ(u): the χ² that a noiseless exact swing of eq. (1) leaves in the linear fit, and
    the threshold of a window's χ² that follows from it.

    The basis is linear in the swing; the pendulum is not (its frequency falls with the
    amplitude as ω(1 − A²/16), and sin θ adds a third harmonic). The residual of an exact
    swing s is deterministic, so with noise n the window's χ² = (s + n)ᵀP(s + n) follows
    the noncentral χ²(K − p, λ), λ = sᵀPs — at 2° and K = 2000, λ ≈ 90·(K − p): every
    window would be a "mismatch" against the central law. λ depends only on the swing's
    state, i.e. on (α̂_C, α̂_S); it is fitted once, on exact swings (the refined
    compensation's own, else integrated here), as an even polynomial in u = α̂/scale,

        λ(u) ≈ Σ c_ab·u_C^a·u_S^b,   a + b even, 2 ≤ a + b ≤ 2·order

    and ``limit(c, s)`` is the χ²(K − p, λ̂ + margin) quantile at ``mismatch_p`` (a table
    over λ, interpolated), ``margin`` the fit's worst misfit, so that the false-alarm rate
    holds at any amplitude (detection loses power as λ grows: the cross term 2sᵀPn
    widens the law, var = 2(K − p) + 4λ). Elementwise numpy: a window's decision is the
    same in any batch.
    """

    def __init__(self, est, swings: np.ndarray, scale: float) -> None:
        from numpy.lib.stride_tricks import sliding_window_view
        from scipy.stats import chi2, ncx2

        K = est.window
        shifts = swings.shape[1] - K + 1
        step = max(1, shifts // _SWING_PHASES)
        W = sliding_window_view(swings, K, axis=1)[:, ::step].reshape(-1, K)
        Z = W @ est.full_weights.T
        resid = W - Z @ est.design.matrix().T
        form = est.chi2_form
        lam = np.array([form.window(r) for r in resid])
        self.scale = float(scale)
        u, v = Z[:, 1] / scale, Z[:, 2] / scale
        self.dof = dof = est.dof
        self.p = p = est.mismatch_p
        noise = np.sqrt(2.0 * dof + 4.0 * lam)  # the law's std at each λ
        for order in (3, 4, 5):
            terms = [(a, d - a) for d in range(2, 2 * order + 1, 2) for a in range(d + 1)]
            F = np.stack([u**a * v**b for a, b in terms])
            # weighted: the misfit matters against the law's spread at that λ
            coef, *_ = np.linalg.lstsq((F / noise).T, lam / noise, rcond=None)
            fit = self._eval(coef, terms, u, v)
            err = float(np.max(np.abs(fit - lam) / noise))
            if err <= 0.05:
                break
        self.terms, self.coef = terms, coef
        self._coef_list = coef.tolist()
        self._top = max(max(a, b) for a, b in terms)
        #: worst misfit of λ̂ over the training swings, in units of the law's std there
        self.fit_error = err
        self.lambda_max = float(lam.max())
        # the threshold over λ: the central quantile at 0, noncentral beyond
        grid = np.concatenate(([0.0], np.geomspace(1e-3, max(10.0, 4.0 * self.lambda_max), 256)))
        T = ncx2.isf(p, dof, grid[1:])
        self._grid = grid
        self._T = np.concatenate(([chi2.isf(p, dof)], T))
        self.central = float(self._T[0])

    @staticmethod
    def _eval(coef, terms, u, v):
        """Σ c·u^a·v^b, the powers by repeated products (elementwise: a window's value
        whatever the batch)."""
        top = max(max(a, b) for a, b in terms)
        up, vp = [np.ones_like(u), u], [np.ones_like(v), v]
        for _ in range(2, top + 1):
            up.append(up[-1] * u)
            vp.append(vp[-1] * v)
        acc = np.zeros_like(u)
        for c, (a, b) in zip(coef, terms, strict=True):
            acc += c * (up[a] * vp[b])
        return acc

    def expected(self, c, s) -> np.ndarray:
        """λ̂ at the linear-fit states (α̂_C, α̂_S), ≥ 0 (arrays)."""
        u = np.asarray(c, dtype=float) / self.scale
        v = np.asarray(s, dtype=float) / self.scale
        return np.maximum(self._eval(self.coef, self.terms, u, v), 0.0)

    def limit(self, c, s) -> np.ndarray:
        """The χ² threshold of windows with states (α̂_C, α̂_S): the noncentral quantile at
        λ̂ plus the fit's margin (≥ the central one; np.interp, elementwise)."""
        lam = self.expected(c, s)
        lam = lam + self.fit_error * np.sqrt(2.0 * self.dof + 4.0 * lam)
        return np.interp(lam, self._grid, self._T)

    def limit_one(self, c: float, s: float) -> float:
        """``limit`` of one window in Python floats — the same operations in the same
        order (so the same float as in a batch), at a few µs instead of ~300 (a stream
        whose every window is above the central bound, e.g. a wrong R, stays cheap)."""
        u = float(c) / self.scale
        v = float(s) / self.scale
        up, vp = self._powers(u), self._powers(v)
        acc = 0.0
        for k, (a, b) in zip(self._coef_list, self.terms, strict=True):
            acc += k * (up[a] * vp[b])
        lam = max(acc, 0.0)
        lam = lam + self.fit_error * math.sqrt(2.0 * self.dof + 4.0 * lam)
        return float(np.interp(lam, self._grid, self._T))

    def _powers(self, u: float) -> list:
        top = self._top
        out = [1.0, u]
        for _ in range(2, top + 1):
            out.append(out[-1] * u)
        return out
