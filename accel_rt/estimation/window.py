"""The precomputed-weight window estimator: eqs. (8)–(10) and the compensation of §5."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .chi2 import (
    MISMATCH_P,
    Chi2Form,
    check_sliding_precision,
    mismatch_threshold,
    sliding_relative_error,
)
from .compensation import RefinedCompensation, paper_compensation
from .design import BASES, Design
from .diagnostics import check_compensation, check_design
from .evaluate import ArrayStore, Evaluator, Finisher, chi2_finish, submit, two_threads
from .noise import NoiseModel, WhiteNoise
from .plan import WeightPlan

__all__ = ["WindowEstimator", "WindowEstimate", "COMPENSATIONS"]

COMPENSATIONS = ("none", "paper", "refined")

# Windows evaluated per piece in process(): bounds the evaluator's per-sample state
# (its edge filters keep 8 floats a sample of capacity) and keeps each piece's states
# in cache until they are finished; large enough for the two-thread split.
# process(): windows per step of a sliding plan (each half's rows, χ² and finishing stay
# in cache), and per piece of direct sums (split over two cores by the evaluator)
_PROCESS_STEP = 1 << 14
_DIRECT_PIECE = 1 << 17
_NO_BETA = np.zeros((2, 2))


@dataclass(frozen=True)
class WindowEstimate:
    """Estimates for one window (floats) or for every window of a stream (arrays).

    alpha_h, alpha_c, alpha_s — Ẑ = D·α* (eq. 9); amplitude, phase — Â, φ̂ (§5 step 4);
    delta_alpha_h — Δα_H; alpha_0h = α̂_H − Δα_H; acceleration = K_α·α̂_0H;
    sigma_alpha_h — √cov(ΔZ)₀₀ (eq. 10); sigma_acceleration = |K_α|·sigma_alpha_h;
    chi2 — the GLS residual form rᵀR⁻¹r of the window (``WindowEstimator.dof`` degrees
    of freedom), mismatch — chi2 beyond ``WindowEstimator.mismatch_threshold`` (None
    where not computed, e.g. by ``finish``).
    """

    alpha_h: float | np.ndarray
    alpha_c: float | np.ndarray
    alpha_s: float | np.ndarray
    amplitude: float | np.ndarray
    phase: float | np.ndarray
    delta_alpha_h: float | np.ndarray
    alpha_0h: float | np.ndarray
    acceleration: float | np.ndarray
    sigma_alpha_h: float | np.ndarray
    sigma_acceleration: float | np.ndarray
    chi2: float | np.ndarray | None = None
    mismatch: bool | np.ndarray | None = None


def _check_positive(name, value):
    if not (
        isinstance(value, int | float | np.floating | np.integer)
        and np.isfinite(value)
        and value > 0
    ):
        raise ValueError(f"{name} = {value!r}: must be a finite number > 0")


class WindowEstimator:
    """Maximum-likelihood (GLS) estimator of Z = (α_H, α_C, α_S) over a K-sample window.

    Parameters follow METHOD.md: ``omega`` ω (rad/s), ``delta0`` δ0 (s), ``window`` K,
    ``noise`` the error model R (eq. 5), ``xi`` damping ξ, ``basis`` "linear" (model 2)
    or "damped", ``compensation`` "none" | "paper" (eq. 17) | "refined", ``delta_omega``
    Δω (true small-swing frequency minus ``omega``), ``k_alpha`` K_α. ``nuisance_hz``,
    ``drift`` and ``robust`` add nuisance columns that the state rows annihilate (see
    :class:`~accel_rt.estimation.design.Design`; ``robust`` makes α_H insensitive to
    first-order errors in ω and ξ at a small cost in variance); ``max_amplitude`` is the
    swing range (rad) the refined compensation is built for.

    All weights are computed once here; ``estimate`` and ``process`` only apply them.
    ``plan`` (:class:`~accel_rt.estimation.plan.WeightPlan`) is how they are applied to
    every window, by the one evaluator (:mod:`accel_rt.estimation.evaluate`) that
    ``process`` and the streaming estimator share; ``finish`` (floats or arrays) and
    ``finish_states`` (the evaluator's states) are the one finishing.

    Parameters
    ----------
    omega, delta0 : float
        Swing frequency ω (rad/s) and sample interval δ0 (s); ω·δ0 < π.
    window : int
        K, samples per window (≥ 4).
    noise : NoiseModel, optional
        R of eq. (5); ``WhiteNoise(1.0)`` when omitted.
    xi, basis, compensation, delta_omega, k_alpha, nuisance_hz, drift, robust, max_amplitude
        As above.
    mismatch_p : float
        Tail probability of the χ²(K − p) law beyond which a window's ``mismatch`` is
        True (default ``chi2.MISMATCH_P`` = 1e-4: ≤ 0.01 % false alarms on clean data).
    inflate_sigma : bool
        σ of a mismatched window times √(χ²/dof) (``process`` and streaming alike);
        default False: σ stays the Cramér–Rao bound and the flag says it does not hold.

    Returns
    -------
    WindowEstimator
        ``estimate(x)`` for one window, ``process(x)`` for every window of a stream
        (a :class:`WindowEstimate` of floats or of arrays); ``weights`` D (3×K),
        ``covariance`` (eq. 10), ``sigma_alpha_h``.

    Raises
    ------
    ValueError
        A parameter out of range, or a window that cannot separate its columns.

    Examples
    --------
    A swing of 0.02 rad about a level of 0.01 rad, sampled at 1 kHz:

    >>> omega, delta0 = 2 * np.pi * 5.0, 1e-3
    >>> est = WindowEstimator(omega, delta0, 400, noise=WhiteNoise(1e-6),
    ...                       compensation="none")
    >>> x = 0.01 + 0.02 * np.sin(omega * delta0 * np.arange(1000) + 0.3)
    >>> r = est.process(x)  # every window x[j : j+K]: N − K + 1 of them
    >>> len(r.alpha_h), round(float(r.alpha_h[0]), 12), round(float(r.amplitude[0]), 12)
    (601, 0.01, 0.02)
    >>> f"{est.sigma_alpha_h:.3e}"  # √cov₀₀ of eq. (10), rad
    '5.000e-08'
    """

    def __init__(
        self,
        omega: float,
        delta0: float,
        window: int,
        noise: NoiseModel | None = None,
        xi: float = 0.0,
        basis: str = "linear",
        compensation: str = "paper",
        delta_omega: float = 0.0,
        k_alpha: float = 1.0,
        nuisance_hz: tuple[float, ...] = (),
        drift: bool = False,
        robust: bool = False,
        max_amplitude: float = float(np.deg2rad(2.5)),
        refined_tolerance: float = 1e-11,
        mismatch_p: float = MISMATCH_P,
        inflate_sigma: bool = False,
    ):
        _check_positive("omega", omega)
        _check_positive("delta0", delta0)
        if isinstance(window, bool) or not isinstance(window, int | np.integer):
            raise ValueError(f"window = {window!r}: must be an integer number of samples")
        if window < 4:
            raise ValueError(f"window = {window}: need at least 4 samples to identify 3 unknowns")
        if omega * delta0 >= np.pi:
            raise ValueError(
                f"omega·delta0 = {omega * delta0:.4g} ≥ π: the swing is above the Nyquist "
                "frequency of the sampling"
            )
        if noise is None:
            noise = WhiteNoise(1.0)
        if not isinstance(noise, NoiseModel):
            raise ValueError(f"noise = {noise!r}: must be a noise model such as WhiteNoise(σ)")
        if not (np.isfinite(xi) and 0.0 <= xi < 1.0):
            raise ValueError(f"xi = {xi!r}: damping must satisfy 0 ≤ ξ < 1")
        if basis not in BASES:
            raise ValueError(f"basis = {basis!r}: unknown basis, choose one of {BASES}")
        if compensation not in COMPENSATIONS:
            raise ValueError(
                f"compensation = {compensation!r}: unknown mode, choose one of {COMPENSATIONS}"
            )
        if not np.isfinite(delta_omega):
            raise ValueError(f"delta_omega = {delta_omega!r}: must be finite")
        if not (np.isfinite(k_alpha) and k_alpha != 0):
            raise ValueError(f"k_alpha = {k_alpha!r}: must be a finite, non-zero scale factor")
        nuisance_hz = tuple(float(f) for f in np.atleast_1d(nuisance_hz))
        for f in nuisance_hz:
            if not (np.isfinite(f) and 0 < f * delta0 < 0.5):
                raise ValueError(
                    f"nuisance_hz contains {f!r}: each frequency must lie in (0, 1/(2·δ0)) "
                    f"= (0, {0.5 / delta0:g}) Hz"
                )
        _check_positive("max_amplitude", max_amplitude)

        self.omega = float(omega)
        self.delta0 = float(delta0)
        self.window = int(window)
        self.noise = noise
        self.xi = float(xi)
        self.basis = basis
        self.compensation = compensation
        self.delta_omega = float(delta_omega)
        self.k_alpha = float(k_alpha)
        self.design = Design(
            self.omega,
            self.delta0,
            self.window,
            self.xi,
            basis,
            nuisance_hz,
            bool(drift),
            bool(robust),
        )

        H = self.design.matrix()
        RiH = noise.solve(H)  # R⁻¹H by a structured solve, never by inverting R
        B = H.T @ RiH  # eq. (8)
        B = 0.5 * (B + B.T)
        try:
            chol = sla.cho_factor(B)
        except np.linalg.LinAlgError:
            raise ValueError(
                f"window = {self.window} with omega = {self.omega:g}, nuisance_hz = "
                f"{nuisance_hz}, drift = {drift}: the model columns are not identifiable "
                "over this window (Hᵀ R⁻¹ H is singular); lengthen the window or drop a "
                "nuisance term that aliases the swing"
            ) from None
        D_full = sla.cho_solve(chol, RiH.T)  # (p, K): D = B⁻¹ Hᵀ R⁻¹
        cov_full = sla.cho_solve(chol, np.eye(B.shape[0]))
        self.design_report = check_design(H, RiH, B, D_full, self.design, noise)
        self._D = np.ascontiguousarray(D_full[:3])
        # χ² of a window: the full fit (all p columns), B, its degrees of freedom and the
        # χ²(K − p) quantile at mismatch_p, computed once here.
        self._D_full = np.ascontiguousarray(D_full)
        self._B_full = B
        self._H = H
        self._HT = np.ascontiguousarray(H.T)  # Hᵀ rows: H·ẑ as one contiguous product
        self.dof = self.window - H.shape[1]
        self.mismatch_p = float(mismatch_p)
        self.inflate_sigma = bool(inflate_sigma)
        self.mismatch_threshold = mismatch_threshold(self.dof, self.mismatch_p)
        self._chi2_form = None
        self._swing_residual = None
        self._thresholds: dict[int, float] = {}  # χ²(dof) quantiles of masked windows
        self._max_amplitude = float(max_amplitude)
        self._cov = cov_full[:3, :3].copy()
        if not np.all(np.diag(self._cov) > 0):
            raise ValueError(f"noise = {noise!r}: the estimate covariance is not positive")
        self._D.setflags(write=False)
        self._cov.setflags(write=False)
        self.sigma_alpha_h = float(np.sqrt(self._cov[0, 0]))

        t = self.design.time
        if compensation == "paper":
            self._compensate = paper_compensation(
                self._D[0],
                t,
                self.omega,
                self.xi,
                self.delta_omega,
                include_xi=(basis == "linear"),
            )
        elif compensation == "refined":
            self._compensate = RefinedCompensation(
                self._D,
                self.delta0,
                self.omega + self.delta_omega,
                self.xi,
                max_amplitude,
                tolerance=refined_tolerance,
            )
        else:
            self._compensate = None
        check_compensation(
            compensation, basis, self.xi, self.omega, self.window * self.delta0, bool(robust)
        )
        self._finisher = Finisher(self._compensate, self.k_alpha)
        #: How the weights are applied to every window (see ``WeightPlan``).
        self.plan = WeightPlan(self._D, self.design, H, noise.edge_roots())
        self._chi2_plan = None
        self._chi2_params = None  # chi2_states' kernel arguments, built on first use
        #: Predicted worst relative error of the sliding χ² for swings up to
        #: max_amplitude (0: no sliding sums, χ² densely); warned about when too large.
        self.chi2_relative_error = 0.0
        if self.plan.sliding and self.chi2_form.kind != "general":
            self.chi2_relative_error = sliding_relative_error(
                max_amplitude, noise, self.omega * self.delta0, self.window, self.plan.chunk
            )
            check_sliding_precision(self.chi2_relative_error, self.dof, max_amplitude)

    # -- eq. (9), (10) -------------------------------------------------------------------
    @property
    def weights(self) -> np.ndarray:
        """D (3×K): rows d_H, d_C, d_S of eq. (9)."""
        return self._D

    @property
    def covariance(self) -> np.ndarray:
        """cov(ΔZ) = (Hᵀ R⁻¹ H)⁻¹ of the state (3×3), eq. (10); the CRLB of the model."""
        return self._cov

    @property
    def bias_map(self):
        """The compensation's closed form Δα_H(α̂_C, α̂_S) (``paper_compensation``'s or a
        ``RefinedCompensation``), None for ``compensation="none"``."""
        return self._compensate

    @property
    def refined_fit_error(self) -> float | None:
        """Worst misfit (rad) of the refined bias map over its training swings."""
        return getattr(self._compensate, "fit_error", None)

    @property
    def chi2_form(self) -> Chi2Form:
        """yᵀR⁻¹y of a window under the configured noise (built on first use: general
        noise factors the dense R, O(K³))."""
        if self._chi2_form is None:
            self._chi2_form = Chi2Form(self.noise, self.window)
        return self._chi2_form

    @property
    def chi2_sliding(self) -> bool:
        """χ² by sliding sums in the one evaluator (white, AR(1), white + AR(1) noise);
        False for general noise (a measured autocovariance: O(K²) a window, dense)."""
        return bool(self.plan.sliding) and self.chi2_form.kind != "general"

    @property
    def full_weights(self) -> np.ndarray:
        """D (p, K) of the full fit, all p columns of H (``weights`` is its first 3 rows)."""
        return self._D_full

    @property
    def swing_residual(self):
        """The χ² an exact nonlinear swing leaves in the linear fit, λ(α̂_C, α̂_S), and the
        thresholds it implies (``chi2.SwingResidual``; built on first use from the refined
        compensation's training swings, else from swings integrated here)."""
        if self._swing_residual is None:
            from .chi2 import SwingResidual
            from .compensation import pendulum_swings

            swings = getattr(self._compensate, "training_swings", None)
            if swings is None:
                period = int(np.ceil(2 * np.pi / ((self.omega + self.delta_omega) * self.delta0)))
                t = np.arange(self.window + max(period, 64)) * self.delta0
                amps = self._max_amplitude * 1.1 * np.arange(1, 11) / 10
                swings = pendulum_swings(amps, self.omega + self.delta_omega, self.xi, t)
            self._swing_residual = SwingResidual(self, swings, self._max_amplitude)
        return self._swing_residual

    def mismatch_limits(self, alpha_c, alpha_s) -> np.ndarray:
        """The χ² threshold of each window (arrays of its linear-fit states): the
        noncentral χ²(K − p, λ) quantile at ``mismatch_p``, λ the χ² the exact nonlinear
        swing of that state leaves in the fit (``swing_residual``)."""
        return self.swing_residual.limit(alpha_c, alpha_s)

    def mismatch_limit_one(self, alpha_c: float, alpha_s: float) -> float:
        """``mismatch_limits`` of one window, in Python floats (the same float)."""
        return self.swing_residual.limit_one(alpha_c, alpha_s)

    def mismatch_threshold_for(self, dof: int) -> float:
        """The χ²(dof) threshold at ``mismatch_p`` (a masked window: K − p − missing),
        cached."""
        if dof == self.dof:
            return self.mismatch_threshold
        t = self._thresholds.get(dof)
        if t is None:
            t = self._thresholds[dof] = mismatch_threshold(dof, self.mismatch_p)
        return t

    @property
    def chi2_plan(self) -> WeightPlan:
        """The plan ``process`` evaluates when it computes χ²: the 3 state rows (their
        floats those of ``plan``), the other p − 3 rows of the full fit, and for white +
        AR(1) noise the edge sums of x (built on first use)."""
        if self._chi2_plan is None:
            extra = self._D_full[3:] if self._D_full.shape[0] > 3 else None
            self._chi2_plan = WeightPlan(
                self._D,
                self.design,
                self._H,
                self.noise.edge_roots(),
                extra=extra,
                edge_rows=self.chi2_form.kind == "white_ar1",
            )
        return self._chi2_plan

    def chi2_states(self, rows: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """χ² of every window from the rows of an evaluator over ``chi2_plan`` with
        ``quad=chi2_form`` (elementwise: the floats of a window whatever the batch):
        Q1 = yᵀR⁻¹y from the χ² sums less ẑ_yᵀBẑ_y (ẑ_y the full fit of y = x − x0)."""
        out = np.empty(rows.shape[1]) if out is None else out
        params = self._chi2_params
        if params is None:
            plan, form = self.chi2_plan, self.chi2_form
            kind = {"white": 0, "ar1": 1, "white_ar1": 2}[form.kind]
            g = lambda name: float(getattr(form, name, 0.0))  # noqa: E731
            params = self._chi2_params = (
                self._D_full.shape[0],
                plan.rows,
                plan.n_edge,
                self._B_full,
                kind,
                1.0 / form.s2 if form.s2 > 0 else 0.0,
                g("rho"),
                g("scale"),
                g("c"),
                g("sd2"),
                g("edge_sum"),
                getattr(form, "beta", _NO_BETA),
            )
        chi2_finish(rows, params, out)
        return out

    def _process_range(self, x, r, z, c2, plan, quad, dense, j0: int, j1: int, step: int):
        """``process`` for windows j0 … j1−1 in steps of ``step`` windows, one evaluator
        (its own, so that two ranges run on two threads)."""
        K = self.window
        store = ArrayStore(x, capacity=step + 2 * K)
        ev = Evaluator(plan, store, quad=quad)
        if j0 and plan.sliding:
            ev.start_at((j0 // plan.B) * plan.B)
        buf = np.empty((ev.rows, min(step, j1 - j0))) if quad is not None else None
        for lo in range(j0, j1, step):
            hi = min(lo + step, j1)
            store.count = hi + K - 1
            if quad is not None:
                b = buf[:, : hi - lo]
                ev.windows(lo, hi - 1, 1, out=b)
                z[:, lo:hi] = b[:3]
                self.chi2_states(b, out=c2[lo:hi])
            else:
                ev.windows(lo, hi - 1, 1, out=z[:, lo:hi])
                if dense:
                    self._chi2_dense(x, lo, hi, c2[lo:hi])
            self._fill(r, z, lo, hi)

    def _chi2_dense(self, x: np.ndarray, lo: int, hi: int, out: np.ndarray) -> None:
        """General noise: χ² of windows lo … hi−1 by the residual and a dense R⁻¹ —
        O(K² + K·p) a window (no sliding form)."""
        Ri = self._dense_precision()
        windows = np.lib.stride_tricks.sliding_window_view(x, self.window)
        step = 4096  # windows a block: K floats of residual each, a few MB
        for a in range(lo, hi, step):
            b = min(a + step, hi)
            Y = windows[a:b]
            resid = Y - (Y @ self._D_full.T) @ self._HT
            out[a - lo : b - lo] = np.einsum("wk,wk->w", resid @ Ri, resid)

    def _dense_precision(self):
        if getattr(self, "_Ri", None) is None:
            self._Ri = np.linalg.inv(self.noise.covariance(self.window))
            self._Ri = 0.5 * (self._Ri + self._Ri.T)
        return self._Ri

    def _result(self, z, phase: bool) -> WindowEstimate:
        """Output arrays for the states z (≥ 3, n), to be finished (no phase: None)."""
        n = z.shape[1]
        return WindowEstimate(
            alpha_h=z[0],
            alpha_c=z[1],
            alpha_s=z[2],
            amplitude=np.empty(n),
            phase=np.empty(n) if phase else None,
            delta_alpha_h=np.empty(n),
            alpha_0h=np.empty(n),
            acceleration=np.empty(n),
            # σ is the same for every window: read-only broadcast views, no copies.
            sigma_alpha_h=np.broadcast_to(self.sigma_alpha_h, (n,)),
            sigma_acceleration=np.broadcast_to(abs(self.k_alpha) * self.sigma_alpha_h, (n,)),
        )

    def _fill(self, r: WindowEstimate, z, lo: int, hi: int) -> None:
        self._finisher.fill(
            z[:, lo:hi],
            r.amplitude[lo:hi],
            r.delta_alpha_h[lo:hi],
            r.alpha_0h[lo:hi],
            r.acceleration[lo:hi],
            None if r.phase is None else r.phase[lo:hi],
        )

    def compensate(self, alpha_c, alpha_s):
        """Δα_H for linear-fit states (α̂_C, α̂_S): floats (fast, pure Python) or arrays."""
        if (type(alpha_c) is float and type(alpha_s) is float) or (
            np.ndim(alpha_c) == 0 and np.ndim(alpha_s) == 0
        ):
            if self._compensate is None:
                return 0.0
            return self._compensate.scalar(float(alpha_c), float(alpha_s))
        if self._compensate is None:
            return np.zeros(np.broadcast(alpha_c, alpha_s).shape)
        return self._compensate(alpha_c, alpha_s)

    def finish(self, alpha_h, alpha_c, alpha_s, phase: bool = True) -> WindowEstimate:
        """Amplitude, phase and compensation for given linear-fit states (arrays or
        floats), e.g. computed by a streaming runtime from the weights: the same
        closed form ``process`` applies; σ is the full-window value. Floats take a
        pure-Python path (a few µs) and give floats, bitwise those of the array path.
        ``phase=False`` (arrays) leaves ``phase`` None (saves an arctan2 per window)."""
        if (
            type(alpha_h) is float and type(alpha_c) is float and type(alpha_s) is float
        ) or np.ndim(alpha_h) == np.ndim(alpha_c) == np.ndim(alpha_s) == 0:
            return self._scalar_result(float(alpha_h), float(alpha_c), float(alpha_s))
        shape = np.broadcast(alpha_h, alpha_c, alpha_s).shape
        z = np.empty((3, int(np.prod(shape))))
        for k, v in enumerate((alpha_h, alpha_c, alpha_s)):
            z[k] = np.broadcast_to(np.asarray(v, dtype=float), shape).ravel()
        r = self.finish_states(z, phase=phase)
        return WindowEstimate(
            **{k: None if v is None else v.reshape(shape) for k, v in r.__dict__.items()}
        )

    def finish_states(self, z, phase: bool = False) -> WindowEstimate:
        """``finish`` for states z (≥ 3, n) (rows α̂_H, α̂_C, α̂_S, as the evaluator gives
        them): compiled for bulk batches, numpy for small ones, halves on two threads
        for large ones — elementwise, so the floats of a window are the same either way
        and those of the float path. ``alpha_h`` … ``alpha_s`` are views of z."""
        z = np.asarray(z, dtype=float)
        if z.ndim != 2 or z.shape[0] < 3:
            raise ValueError(f"z has shape {z.shape}: finish_states() needs states (3, n)")
        r = self._result(z, phase)
        self._fill(r, z, 0, z.shape[1])
        return r

    def _scalar_result(self, h, c, s, chi2=None, mismatch=None) -> WindowEstimate:
        """One window's result from its states in Python floats (``finish``'s float path)."""
        amp, delta, a0, acc = self._finisher.scalar(h, c, s)
        return WindowEstimate(
            alpha_h=h,
            alpha_c=c,
            alpha_s=s,
            amplitude=amp,
            phase=math.atan2(s, c),
            delta_alpha_h=delta,
            alpha_0h=a0,
            acceleration=acc,
            sigma_alpha_h=self.sigma_alpha_h,
            sigma_acceleration=abs(self.k_alpha) * self.sigma_alpha_h,
            chi2=chi2,
            mismatch=mismatch,
        )

    def estimate(self, x) -> WindowEstimate:
        """Estimate one window x of exactly K samples (§5 steps 3–5)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.window,):
            raise ValueError(
                f"x has shape {x.shape}: estimate() needs one window of shape ({self.window},)"
            )
        _check_finite(x)
        h, c, s = (self._D @ x).tolist()
        # χ² directly from the residual of the full fit (no cancellation): O(K·p).
        resid = x - self._HT.T @ (self._D_full @ x)
        chi2 = self.chi2_form.window(resid)
        return self._scalar_result(
            h,
            c,
            s,
            chi2,
            bool(
                chi2 > self.mismatch_threshold
                and chi2 > self.mismatch_limits(np.array([c]), np.array([s]))[0]
            ),
        )

    def process(self, x, chi2: bool | None = None) -> WindowEstimate:
        """Estimates of every complete window of the stream x (N ≥ K): N − K + 1 of them.

        Element j belongs to the window x[j : j+K]. The streaming evaluator over x in
        pieces (``accel_rt.estimation.evaluate``: sliding projections on the model's
        shift-invariant columns, or direct sums for general noise), then ``finish_states``:
        bit for bit what a streaming estimator fed x in any batching gives (hop 1), and
        equal to ``estimate`` window by window to rounding. Memory beyond the output:
        O(step), not O(N). Bulk runs go in two halves on two threads, each in steps that
        stay in cache (weights, χ², finishing of one step before the next).

        ``chi2``: each window's χ² and ``mismatch`` (None: for white, AR(1) and white +
        AR(1) noise, by sliding sums in the same evaluator, NaN and False for general
        noise, as streaming gives them; True: also for general noise, by a dense product,
        O(K²) a window; False: none, the fields stay None).
        """
        x = np.asarray(x, dtype=float)
        if x.ndim != 1:
            raise ValueError(f"x has shape {x.shape}: process() needs a 1-D stream of samples")
        if x.size < self.window:
            raise ValueError(
                f"x has {x.size} samples: process() needs at least window = {self.window}"
            )
        _check_finite(x)
        x = np.ascontiguousarray(x)
        n_out = x.size - self.window + 1
        z = np.empty((3, n_out))
        r = self._result(z, phase=True)
        general = self.plan.sliding is False or self.chi2_form.kind == "general"
        sliding_chi2 = chi2 is not False and not general
        dense_chi2 = bool(chi2) and general
        c2 = np.empty(n_out) if sliding_chi2 or dense_chi2 else None
        if c2 is None and chi2 is None:
            c2 = np.full(n_out, np.nan)  # general noise: not computed (as streaming gives)
        quad = self.chi2_form if sliding_chi2 else None
        plan = self.chi2_plan if sliding_chi2 else self.plan
        work = (x, r, z, c2 if (sliding_chi2 or dense_chi2) else None, plan, quad, dense_chi2)
        if dense_chi2:
            self._dense_precision()  # built once, before any thread needs it
        if plan.sliding:
            # Two halves on two cores, each with its own evaluator (the second one's edge
            # blocks begin at a block boundary: the same floats), each in cache-sized
            # steps: weights, χ², finishing of a step while its rows are in cache.
            mid = (n_out // 2 // plan.chunk) * plan.chunk
            if two_threads(n_out) and mid > 0:
                fut = submit(self._process_range, *work, mid, n_out, _PROCESS_STEP)
                self._process_range(*work, 0, mid, _PROCESS_STEP)
                fut.result()
            else:
                self._process_range(*work, 0, n_out, _PROCESS_STEP)
        else:  # direct sums: the evaluator splits each bulk piece over two cores itself
            self._process_range(*work, 0, n_out, _DIRECT_PIECE)
        if c2 is None:
            return r
        mismatch = c2 > self.mismatch_threshold  # the central bound first: most windows
        if mismatch.any():
            k = np.flatnonzero(mismatch)
            mismatch[k] = c2[k] > self.mismatch_limits(r.alpha_c[k], r.alpha_s[k])
        if self.inflate_sigma and mismatch.any():
            sa = np.broadcast_to(r.sigma_alpha_h, c2.shape).copy()
            sc = np.broadcast_to(r.sigma_acceleration, c2.shape).copy()
            f = np.sqrt(c2[mismatch] / self.dof)
            sa[mismatch] *= f
            sc[mismatch] *= f
            r = dataclasses.replace(r, sigma_alpha_h=sa, sigma_acceleration=sc)
        return dataclasses.replace(r, chi2=c2, mismatch=mismatch)


def _check_finite(x):
    if not np.all(np.isfinite(x)):
        bad = int(np.argmin(np.isfinite(x)))
        raise ValueError(
            f"x[{bad}] = {float(x[bad])}: samples must be finite (mask or drop missing samples "
            "before estimating)"
        )
