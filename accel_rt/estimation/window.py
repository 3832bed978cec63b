"""The precomputed-weight window estimator: eqs. (8)–(10) and the compensation of §5."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.fft as sfft
import scipy.linalg as sla
from scipy.signal import lfilter

from .compensation import RefinedCompensation, paper_compensation
from .design import BASES, Design
from .diagnostics import check_compensation, check_design
from .noise import NoiseModel, WhiteNoise

__all__ = ["WindowEstimator", "WindowEstimate", "COMPENSATIONS"]

COMPENSATIONS = ("none", "paper", "refined")

# Residual weight mass below this fraction of a row's ℓ1 norm is rounding, not structure.
_TAP_MASS = 1e-12
# The sliding-sum path handles up to this many leftover taps; beyond, FFT overlap-save.
_MAX_TAPS = 16
# Outputs finished per step in process(): keeps the compensation's temporaries in cache.
_FINISH_CHUNK = 16384


@dataclass(frozen=True)
class WindowEstimate:
    """Estimates for one window (floats) or for every window of a stream (arrays).

    alpha_h, alpha_c, alpha_s — Ẑ = D·α* (eq. 9); amplitude, phase — Â, φ̂ (§5 step 4);
    delta_alpha_h — Δα_H; alpha_0h = α̂_H − Δα_H; acceleration = K_α·α̂_0H;
    sigma_alpha_h — √cov(ΔZ)₀₀ (eq. 10); sigma_acceleration = |K_α|·sigma_alpha_h.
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


def _check_positive(name, value):
    if not (isinstance(value, int | float | np.floating | np.integer) and np.isfinite(value)
            and value > 0):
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
    ):
        _check_positive("omega", omega)
        _check_positive("delta0", delta0)
        if isinstance(window, bool) or not isinstance(window, int | np.integer):
            raise ValueError(f"window = {window!r}: must be an integer number of samples")
        if window < 4:
            raise ValueError(
                f"window = {window}: need at least 4 samples to identify 3 unknowns"
            )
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
        self.design = Design(self.omega, self.delta0, self.window, self.xi, basis,
                             nuisance_hz, bool(drift), bool(robust))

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
        self._cov = cov_full[:3, :3].copy()
        if not np.all(np.diag(self._cov) > 0):
            raise ValueError(f"noise = {noise!r}: the estimate covariance is not positive")
        self._D.setflags(write=False)
        self._cov.setflags(write=False)
        self.sigma_alpha_h = float(np.sqrt(self._cov[0, 0]))

        t = self.design.time
        if compensation == "paper":
            self._compensate = paper_compensation(
                self._D[0], t, self.omega, self.xi, self.delta_omega,
                include_xi=(basis == "linear"),
            )
        elif compensation == "refined":
            self._compensate = RefinedCompensation(
                self._D, self.delta0, self.omega + self.delta_omega, self.xi, max_amplitude,
                tolerance=refined_tolerance,
            )
        else:
            self._compensate = None
        check_compensation(compensation, basis, self.xi, self.omega, self.window * self.delta0,
                           bool(robust))
        self._plan = _ProcessPlan(self._D, self.design, H, noise.edge_roots())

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
    def refined_fit_error(self) -> float | None:
        """Worst misfit (rad) of the refined bias map over its training swings."""
        return getattr(self._compensate, "fit_error", None)

    def _empty_result(self, z) -> WindowEstimate:
        """Output arrays for the states z (3, n); filled by ``_finish_range``."""
        n = z.shape[1]
        return WindowEstimate(
            alpha_h=z[0], alpha_c=z[1], alpha_s=z[2], amplitude=np.empty(n),
            phase=np.empty(n), delta_alpha_h=np.zeros(n), alpha_0h=np.empty(n),
            acceleration=np.empty(n),
            # σ is the same for every window: read-only broadcast views, no copies.
            sigma_alpha_h=np.broadcast_to(self.sigma_alpha_h, (n,)),
            sigma_acceleration=np.broadcast_to(abs(self.k_alpha) * self.sigma_alpha_h, (n,)),
        )

    def _finish_range(self, r: WindowEstimate, lo: int, hi: int) -> None:
        """§5 steps 4–5 for windows lo..hi of r, in cache-sized pieces (no phase when
        r.phase is None)."""
        for a in range(lo, hi, _FINISH_CHUNK):
            b = min(a + _FINISH_CHUNK, hi)
            c, s = r.alpha_c[a:b], r.alpha_s[a:b]
            c2, s2 = c * c, s * s
            np.sqrt(c2 + s2, out=r.amplitude[a:b])
            if r.phase is not None:
                np.arctan2(s, c, out=r.phase[a:b])
            if self._compensate is not None:
                self._compensate(c, s, c2, s2, out=r.delta_alpha_h[a:b])
            np.subtract(r.alpha_h[a:b], r.delta_alpha_h[a:b], out=r.alpha_0h[a:b])
            np.multiply(r.alpha_0h[a:b], self.k_alpha, out=r.acceleration[a:b])

    def compensate(self, alpha_c, alpha_s):
        """Δα_H for linear-fit states (α̂_C, α̂_S): floats (fast, pure Python) or arrays."""
        if (type(alpha_c) is float and type(alpha_s) is float) or \
                (np.ndim(alpha_c) == 0 and np.ndim(alpha_s) == 0):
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
        if (type(alpha_h) is float and type(alpha_c) is float and type(alpha_s) is float) \
                or np.ndim(alpha_h) == np.ndim(alpha_c) == np.ndim(alpha_s) == 0:
            h, c, s = float(alpha_h), float(alpha_c), float(alpha_s)
            delta = self.compensate(c, s)
            a0 = h - delta
            return WindowEstimate(
                alpha_h=h, alpha_c=c, alpha_s=s, amplitude=math.sqrt(c * c + s * s),
                phase=math.atan2(s, c), delta_alpha_h=delta, alpha_0h=a0,
                acceleration=self.k_alpha * a0, sigma_alpha_h=self.sigma_alpha_h,
                sigma_acceleration=abs(self.k_alpha) * self.sigma_alpha_h,
            )
        shape = np.broadcast(alpha_h, alpha_c, alpha_s).shape
        z = np.empty((3, int(np.prod(shape))))
        for k, v in enumerate((alpha_h, alpha_c, alpha_s)):
            z[k] = np.broadcast_to(np.asarray(v, dtype=float), shape).ravel()
        r = self._empty_result(z)
        if not phase:
            object.__setattr__(r, "phase", None)
        self._finish_range(r, 0, z.shape[1])
        return WindowEstimate(**{k: None if v is None else v.reshape(shape)
                                 for k, v in r.__dict__.items()})

    def estimate(self, x) -> WindowEstimate:
        """Estimate one window x of exactly K samples (§5 steps 3–5)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.window,):
            raise ValueError(f"x has shape {x.shape}: estimate() needs one window of shape "
                             f"({self.window},)")
        _check_finite(x)
        h, c, s = (self._D @ x).tolist()
        return self.finish(h, c, s)

    def process(self, x) -> WindowEstimate:
        """Estimates of every complete window of the stream x (N ≥ K): N − K + 1 of them.

        Element j belongs to the window x[j : j+K]. Vectorized: sliding projections on
        the model's shift-invariant columns (or FFT overlap-save), compensation in closed
        form; equal to ``estimate`` window by window to rounding.
        """
        x = np.asarray(x, dtype=float)
        if x.ndim != 1:
            raise ValueError(f"x has shape {x.shape}: process() needs a 1-D stream of samples")
        if x.size < self.window:
            raise ValueError(
                f"x has {x.size} samples: process() needs at least window = {self.window}"
            )
        _check_finite(x)
        z = np.empty((3, x.size - self.window + 1))
        r = self._empty_result(z)
        # Weights and compensation are applied piece by piece so that each piece's
        # temporaries stay in cache between the two steps.
        for lo, hi in self._plan.pieces(x, z):
            self._finish_range(r, lo, hi)
        return r


def _check_finite(x):
    if not np.all(np.isfinite(x)):
        bad = int(np.argmin(np.isfinite(x)))
        raise ValueError(
            f"x[{bad}] = {float(x[bad])}: samples must be finite (mask or drop missing samples "
            "before estimating)"
        )


class _ProcessPlan:
    """How to apply the 3×K weights to every window of a long stream, precomputed.

    Each row is split as d_r = H·c_r + e_r: a combination of the model's own columns plus
    a residual. Sliding projections of the stream on a shift-invariant column family cost
    O(1) per window (prefix sums); for white or AR(1) noise the residual is a few edge
    taps, for white + AR(1) two geometric edge transients r^i, r^(K−1−i) (one-pole filters,
    see ``NoiseModel.edge_roots``). When the residual is not sparse (general noise), rows go
    through FFT overlap-save with their spectra precomputed and one forward transform.
    """

    def __init__(self, D, design: Design, H, edge_roots=()):
        K = D.shape[1]
        self.K = K
        self.dsum = D.sum(axis=1)
        i = np.arange(K)
        self.edge_roots = tuple(edge_roots)
        edges = [c for r in self.edge_roots for c in (r**i, r ** (K - 1 - i))]
        if edges:
            # The structure is exact over the whole window: fit everything at once.
            G = np.column_stack([H, *edges])
            coef, *_ = np.linalg.lstsq(G, D.T, rcond=None)
            self.edge_w = np.ascontiguousarray(coef[H.shape[1]:].T)  # (3, 2·n_roots)
            coef = coef[:H.shape[1]]
            resid = D - (G @ np.vstack([coef, self.edge_w.T])).T
        else:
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
        taps = np.nonzero(np.any(keep, axis=0))[0]
        self.sliding = taps.size <= _MAX_TAPS and K >= 8
        if self.sliding:
            self.coef = np.ascontiguousarray(coef.T)  # (3, p)
            self.taps = taps
            self.tap_w = resid[:, taps].copy()  # (3, ntaps)
            families = design.families()
            self.exp_families = [f for f in families if f.kind == "exp"]
            self.texp_families = [f for f in families if f.kind == "texp"]
            lines = [f.columns[0] for f in families if f.kind == "line"]
            self.line_column = lines[0] if lines else None
            self.delta0 = design.delta0
            self._one = np.ones(1)
            decay = max([-f.lam.real for f in self.exp_families] + [0.0])
            # Prefix sums of a decaying exponential lose e^(decay·n) digits over n samples.
            limit = int(3.0 / decay) if decay > 0 else 1 << 30
            # Ramp-weighted prefix sums (drift, robust) lose digits as chunk²: keep them short.
            longest = 8192 if (self.texp_families or self.line_column is not None) else 32768
            self.chunk = max(64, min(max(2 * K, longest), limit))
            self._ramp = np.arange(self.chunk + K, dtype=float)
            self._line_offset = np.arange(self.chunk) - 1 + (K + 1) / 2.0
            self._tables = {}
        else:
            self.nfft = int(2 ** np.ceil(np.log2(8 * K)))
            self.spectra = sfft.rfft(D[:, ::-1], self.nfft, axis=1)

    def pieces(self, x, out):
        """Fill out (3, N−K+1) piece by piece, yielding each finished (lo, hi) range."""
        n_out = out.shape[1]
        if not self.sliding:
            self._fft(x, out)
            yield 0, n_out
            return
        for start in range(0, n_out, self.chunk):
            stop = min(start + self.chunk, n_out)
            self._chunk(x[start:stop + self.K - 1], out[:, start:stop])
            yield start, stop

    def _table(self, fam):
        """z^m (m < chunk + K) and z^(1−j) (j < chunk) for an exponential family."""
        tab = self._tables.get(fam.columns)
        if tab is None:
            zpow = np.exp(fam.lam * np.arange(self.chunk + self.K))
            zback = np.exp(fam.lam) * np.exp(-fam.lam * np.arange(self.chunk))
            tab = self._tables[fam.columns] = (zpow, zback)
        return tab

    def _chunk(self, xc, out):
        K = self.K
        n_out = out.shape[1]
        n_in = xc.size
        x0 = xc[0]
        y = xc - x0  # take out the level so prefix sums see only the variation
        proj = np.empty((self.coef.shape[1], n_out))
        # Prefix sums are sequential in numpy (≈4 ns a step here), and a complex cumsum
        # costs what a real one does: so real sequences travel in pairs as one complex.
        P = np.empty(n_in + 1, dtype=complex)
        P[0] = 0.0
        line = self.line_column
        if line is None:
            np.cumsum(y, out=P.real[1:])
            proj[0] = P.real[K:K + n_out] - P.real[:n_out]
        else:
            u = np.empty(n_in, dtype=complex)
            u.real = y
            np.multiply(y, self._ramp[:n_in], out=u.imag)
            np.cumsum(u, out=P[1:])
            sums = P[K:K + n_out] - P[:n_out]
            proj[0] = sums.real
            # Σ_i y[j+i−1]·(i − c0)·δ0 = δ0·(Σ m·y_m − (j − 1 + c0)·Σ y_m)
            proj[line] = self.delta0 * (sums.imag - self._line_offset[:n_out] * proj[0])
        diffs = {}
        for fam in self.exp_families:
            # E(j) = z^(1−j)·Σ_{m=j}^{j+K−1} y_m z^m: Im → sin column, Re → cos column.
            zpow, zback = self._table(fam)
            np.cumsum(np.multiply(y, zpow[:n_in]), out=P[1:])
            d = diffs[fam.lam] = P[K:K + n_out] - P[:n_out]
            e = d * zback[:n_out]
            proj[fam.columns[0]] = e.imag
            proj[fam.columns[1]] = e.real
        for fam in self.texp_families:
            # Σ_i y_(j+i−1)·(i − c0)/K·z^i = z^(1−j)/K·(Σ m·y_m z^m − (j − 1 + c0)·Σ y_m z^m)
            zpow, zback = self._table(fam)
            np.cumsum(np.multiply(y * self._ramp[:n_in], zpow[:n_in]), out=P[1:])
            e = (P[K:K + n_out] - P[:n_out]) - self._line_offset[:n_out] * diffs[fam.lam]
            e *= zback[:n_out]
            e /= K
            proj[fam.columns[0]] = e.imag
            proj[fam.columns[1]] = e.real
        np.matmul(self.coef, proj, out=out)
        for k, tap in enumerate(self.taps):
            out += self.tap_w[:, k:k + 1] * y[tap:tap + n_out]
        for k, r in enumerate(self.edge_roots):
            # head(j) = Σ_{i<K} r^i y_(j+i), tail(j) = Σ_{i<K} r^(K−1−i) y_(j+i), from the
            # anti-causal and causal one-pole filters of y minus their terms past K.
            rK = r**K
            g = np.empty(n_in + 1)
            g[0] = 0.0
            g[1:] = lfilter(self._one, (1.0, -r), y)
            h = np.empty(n_in + 1)
            h[-1] = 0.0
            h[:-1] = lfilter(self._one, (1.0, -r), y[::-1])[::-1]
            head = h[:n_out] - rK * h[K:K + n_out]
            tail = g[K:K + n_out] - rK * g[:n_out]
            out += self.edge_w[:, 2 * k:2 * k + 1] * head
            out += self.edge_w[:, 2 * k + 1:2 * k + 2] * tail
        out += x0 * self.dsum[:, None]

    def _fft(self, x, out):
        K, nfft = self.K, self.nfft
        step = nfft - K + 1
        n_out = out.shape[1]
        n_blocks = -(-n_out // step)
        padded = np.zeros(n_blocks * step + K - 1)
        padded[:x.size] = x
        blocks = np.lib.stride_tricks.as_strided(
            padded, (n_blocks, nfft), (step * padded.itemsize, padded.itemsize),
            writeable=False,
        )
        # Blocks in groups so the spectra stay in cache-sized pieces.
        group = max(1, (1 << 21) // nfft)
        for g in range(0, n_blocks, group):
            spec = sfft.rfft(blocks[g:g + group], axis=1)
            for r in range(3):
                y = sfft.irfft(spec * self.spectra[r], nfft, axis=1)[:, K - 1:]
                lo = g * step
                seg = y.reshape(-1)[: max(0, min(n_out - lo, y.size))]
                out[r, lo:lo + seg.size] = seg
