"""Noise models for the angle-sensor error δ(t_i): the covariance R of eq. (5).

``R = σ_AS²·I + R_d`` is stationary, so every model here is a symmetric Toeplitz matrix
given by its autocovariance sequence (lag 0 first). Models add with ``+``.

The estimator needs ``R⁻¹·H`` for a K×p matrix H. It is always obtained by *solving*,
never by forming ``R⁻¹``, with the cheapest exact method for the structure at hand:

* white noise ``σ²I``                     → division;
* AR(1) ``σ²ρ^|i−j|``                      → its closed-form tridiagonal precision, O(K);
* white + AR(1)                            → ``R⁻¹ = (I + s²P)⁻¹ P`` with P the AR(1)
  precision: one tridiagonal product and one banded solve, O(K);
* anything else (measured autocovariance,  → dense Cholesky for small K; for large K
  several AR(1) terms)                       preconditioned conjugate gradients with an
                                             FFT Toeplitz product and a circulant
                                             preconditioner, checked to a tight residual.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse.linalg as spla

__all__ = [
    "NoiseModel",
    "WhiteNoise",
    "AR1Noise",
    "AutocovarianceNoise",
    "SumNoise",
]

# Above this K the general (unstructured) path switches from dense Cholesky to PCG.
_DENSE_MAX_K = 3000


class NoiseModel:
    """Base class: a stationary error model with a Toeplitz covariance."""

    def components(self) -> tuple[NoiseModel, ...]:
        return (self,)

    def autocovariance(self, window: int) -> np.ndarray:
        """Autocovariance r_0 … r_{K−1} of the error over a window of K samples."""
        raise NotImplementedError

    def covariance(self, window: int) -> np.ndarray:
        """Dense K×K covariance R (for tests and small K; the estimator never needs it)."""
        return sla.toeplitz(self.autocovariance(window))

    def __add__(self, other: NoiseModel) -> SumNoise:
        if not isinstance(other, NoiseModel):
            return NotImplemented
        return SumNoise(self.components() + other.components())

    def edge_roots(self) -> tuple[float, ...]:
        """Roots r of the boundary transients of R⁻¹ applied to the model columns.

        For white + AR(1) noise, R⁻¹ = (I + s²P)⁻¹P and (I + s²P) is tridiagonal Toeplitz
        but for its corners, so R⁻¹ maps a sinusoid to a sinusoid plus a·r^i + b·r^(K−1−i)
        exactly, r the root inside the unit circle of −ρc·z² + (1 + (1+ρ²)c)·z − ρc with
        c = s²/(σ²(1−ρ²)). The weights are then sliding sums plus two one-pole filters.
        Other models give () (none, or no such structure).
        """
        white, ar1, other = _split(self.components())
        s2 = sum(c.sigma**2 for c in white)
        if other or len(ar1) != 1 or s2 == 0 or ar1[0].rho == 0:
            return ()
        a = ar1[0]
        c = s2 / (a.sigma**2 * (1.0 - a.rho**2))
        d = 1.0 + (1.0 + a.rho**2) * c
        off = a.rho * c
        # Smaller root of off·z² − d·z + off = 0, written to avoid cancellation.
        r = 2.0 * off / (d + np.sqrt(d * d - 4.0 * off * off))
        return (float(r),)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """R⁻¹·rhs for rhs of shape (K,) or (K, p). Raises ValueError if R is not PD."""
        rhs = np.asarray(rhs, dtype=float)
        window = rhs.shape[0]
        white, ar1, other = _split(self.components())
        s2 = sum(c.sigma**2 for c in white)
        if not other and len(ar1) <= 1:
            if not ar1:
                if s2 <= 0:
                    raise ValueError(f"noise = {self!r}: total variance is zero, R is singular")
                return rhs / s2
            (a,) = ar1
            prhs = _ar1_precision_apply(rhs, a.sigma, a.rho)
            if s2 == 0:
                return prhs
            return _solve_identity_plus_ar1_precision(prhs, s2, a.sigma, a.rho)
        return _solve_toeplitz_general(self.autocovariance(window), rhs, repr(self))


@dataclass(frozen=True)
class WhiteNoise(NoiseModel):
    """Uncorrelated angle-sensor noise: R = σ_AS²·I."""

    sigma: float = 1.0

    def __post_init__(self):
        if not np.isfinite(self.sigma) or self.sigma < 0:
            raise ValueError(f"WhiteNoise sigma = {self.sigma!r}: must be a finite number ≥ 0")

    def autocovariance(self, window: int) -> np.ndarray:
        r = np.zeros(window)
        r[0] = self.sigma**2
        return r


@dataclass(frozen=True)
class AR1Noise(NoiseModel):
    """Gauss–Markov (first-order autoregressive) disturbance: R_ij = σ²·ρ^|i−j|."""

    sigma: float
    rho: float

    def __post_init__(self):
        if not np.isfinite(self.sigma) or self.sigma <= 0:
            raise ValueError(f"AR1Noise sigma = {self.sigma!r}: must be a finite number > 0")
        if not (-1.0 < self.rho < 1.0):
            raise ValueError(
                f"AR1Noise rho = {self.rho!r}: must lie strictly between −1 and 1 "
                "(|ρ| ≥ 1 is not a stationary process)"
            )

    def autocovariance(self, window: int) -> np.ndarray:
        return self.sigma**2 * self.rho ** np.arange(window, dtype=float)


@dataclass(frozen=True, eq=False)
class AutocovarianceNoise(NoiseModel):
    """Stationary error given by a measured autocovariance sequence (lag 0 first).

    Lags beyond the given sequence are taken as zero.
    """

    acov: np.ndarray

    def __post_init__(self):
        acov = np.array(self.acov, dtype=float).ravel()
        if acov.size == 0 or not np.all(np.isfinite(acov)):
            raise ValueError(
                "AutocovarianceNoise acov: need a non-empty sequence of finite numbers"
            )
        if acov[0] <= 0:
            raise ValueError(f"AutocovarianceNoise acov[0] = {acov[0]!r}: the variance must be > 0")
        if np.any(np.abs(acov[1:]) > acov[0]):
            k = int(np.argmax(np.abs(acov[1:]) > acov[0])) + 1
            raise ValueError(
                f"AutocovarianceNoise acov[{k}] = {acov[k]!r} exceeds acov[0] = {acov[0]!r}: "
                "not a valid autocovariance (the covariance would not be positive definite)"
            )
        acov.setflags(write=False)
        object.__setattr__(self, "acov", acov)

    def autocovariance(self, window: int) -> np.ndarray:
        r = np.zeros(window)
        n = min(window, self.acov.size)
        r[:n] = self.acov[:n]
        return r

    def __repr__(self) -> str:
        return f"AutocovarianceNoise(<{self.acov.size} lags, r0={self.acov[0]:.3g}>)"


@dataclass(frozen=True)
class SumNoise(NoiseModel):
    """Sum of independent error models: R = Σ R_k (eq. 5 with several terms)."""

    parts: tuple[NoiseModel, ...]

    def components(self) -> tuple[NoiseModel, ...]:
        return self.parts

    def autocovariance(self, window: int) -> np.ndarray:
        return np.sum([p.autocovariance(window) for p in self.parts], axis=0)


def _split(components):
    white = [c for c in components if isinstance(c, WhiteNoise)]
    ar1 = [c for c in components if isinstance(c, AR1Noise)]
    other = [c for c in components if not isinstance(c, WhiteNoise | AR1Noise)]
    return white, ar1, other


def _ar1_precision_apply(x: np.ndarray, sigma: float, rho: float) -> np.ndarray:
    """P·x with P = R_AR1⁻¹, the closed-form tridiagonal precision of σ²ρ^|i−j|.

    P = 1/(σ²(1−ρ²)) · tridiag(−ρ; 1, 1+ρ², …, 1+ρ², 1; −ρ).
    """
    y = (1.0 + rho * rho) * x
    y[0] = x[0]
    y[-1] = x[-1]
    y[1:] -= rho * x[:-1]
    y[:-1] -= rho * x[1:]
    return y / (sigma * sigma * (1.0 - rho * rho))


def _solve_identity_plus_ar1_precision(y: np.ndarray, s2: float, sigma: float, rho: float):
    """Solve (I + s²P)·z = y; with y = P·b this gives z = (s²I + R_AR1)⁻¹·b."""
    window = y.shape[0]
    c = s2 / (sigma * sigma * (1.0 - rho * rho))
    ab = np.empty((2, window))  # upper form for solveh_banded
    ab[0, :] = -rho * c
    ab[1, :] = 1.0 + (1.0 + rho * rho) * c
    ab[1, 0] = ab[1, -1] = 1.0 + c
    return sla.solveh_banded(ab, y, check_finite=False)


def _solve_toeplitz_general(acov: np.ndarray, rhs: np.ndarray, name: str) -> np.ndarray:
    window = acov.size
    if window <= _DENSE_MAX_K:
        try:
            factor = sla.cho_factor(sla.toeplitz(acov), check_finite=False)
        except np.linalg.LinAlgError:
            raise ValueError(
                f"noise = {name}: the covariance R over K = {window} samples is not positive "
                "definite (Cholesky failed); check the autocovariance sequence"
            ) from None
        return sla.cho_solve(factor, rhs, check_finite=False)
    return _pcg_toeplitz(acov, rhs, name)


def _pcg_toeplitz(acov: np.ndarray, rhs: np.ndarray, name: str) -> np.ndarray:
    """Toeplitz solve by preconditioned CG: FFT product, T. Chan circulant preconditioner."""
    window = acov.size
    lags = np.arange(window)
    # Optimal (T. Chan) circulant approximation of the Toeplitz matrix: its eigenvalues.
    circ = ((window - lags) * acov + lags * np.r_[0.0, acov[:0:-1]]) / window
    eig = np.fft.rfft(circ)
    eig_real = eig.real
    if np.min(eig_real) <= 0:
        raise ValueError(
            f"noise = {name}: the spectrum of the autocovariance is not positive over "
            f"K = {window} samples, so R is not positive definite"
        )

    def matvec(v):
        return sla.matmul_toeplitz(acov, v, check_finite=False)

    def precond(v):
        v2 = v.reshape(window, -1)
        return np.fft.irfft(np.fft.rfft(v2, axis=0) / eig_real[:, None], n=window, axis=0)

    A = spla.LinearOperator((window, window), matvec=matvec, dtype=float)
    M = spla.LinearOperator((window, window), matvec=precond, dtype=float)
    # For large K, positive definiteness is checked through the circulant spectrum above
    # and through CG itself, which cannot converge to a tight residual on an indefinite R.
    rhs2 = rhs.reshape(window, -1)
    out = np.empty_like(rhs2)
    for j in range(rhs2.shape[1]):
        b = rhs2[:, j]
        x, _ = spla.cg(A, b, M=M, rtol=1e-13, atol=0.0, maxiter=2000)
        resid = np.linalg.norm(b - matvec(x)) / np.linalg.norm(b)
        if resid > 1e-11:
            raise ValueError(
                f"noise = {name}: R over K = {window} samples is too ill-conditioned to solve "
                f"(relative residual {resid:.1e})"
            )
        out[:, j] = x
    return out.reshape(rhs.shape)
