"""Calibration fits: ω and ξ from a ring-down record, the noise model R from a static one.

Pure math, no I/O (the command ``accel-rt calibrate`` reads the files). Three fits:

* :func:`fit_ringdown` — a free swing decaying after a kick. Robust start (FFT peak, then
  the phase and log-envelope of the band-passed analytic signal: frequency and
  log-decrement), then ``scipy.optimize.least_squares`` on :func:`ringdown_model`, an
  accurate closed form of the nonlinear damped pendulum, eq. (1). Fitted: α_H, the
  initial amplitude and phase, ω (small-swing frequency) and ξ, each with a standard
  uncertainty, and the residual RMS. Coloured sensor noise is accounted for by
  generalised least squares: a white + AR(1) model fitted to the least-squares residuals
  gives R, the fit is repeated whitened by R (exactly, O(n), gaps included) and the
  covariance is that fit's Cramér–Rao bound (J_wᵀJ_w)⁻¹. The amplitude
  dependence of the frequency is checked separately: local sine fits over sub-windows of
  the decay give (A_j, ω_j), and a weighted fit of ω_j = Ω·(1 − c·A_j²) gives c, to compare
  with METHOD.md's 1/16 (:class:`FrequencyCheck`).
* :func:`fit_noise` — a static record (constant acceleration, no swing). Sample
  autocovariance; white + AR(1) model R = σ_AS²·I + σ_d²·ρ^|i−j| (eq. 5, −1 < ρ < 1)
  fitted by Gaussian maximum likelihood in the frequency domain (Whittle), uncertainties
  from the Fisher information, a term the record does not hold left out (likelihood
  ratio) and a record that cannot separate the two refused; the measured autocovariance
  (the model corrected by the data) as an ``AutocovarianceNoise`` on request; the
  overlapping Allan deviation.
* :func:`allan_deviation` — overlapping Allan deviation of a rate-like series (the angle,
  which is proportional to the acceleration) with the IEEE-952-style reading of its
  terms: white noise N (σ = N/√τ), bias instability B (flat floor, σ_min = 0.664·B) and
  random walk K (σ = K·√(τ/3)).

The ring-down model
-------------------
Let m = sin²(A/2) be the elliptic parameter of the swing of peak angle A. The undamped
swing of phase θ is exactly ``P(θ; m) = 2·arcsin(√m·sn(2K(m)θ/π | m))`` (period 2π in θ;
``sim.swing`` convention: A·sin θ for small A). Damping is slow next to the swing, so by
averaging the energy over a cycle (action J = 16ω[E(m) − (1−m)K(m)], period 4K(m)/ω)::

    dm/dt = −4ξω·g(m),    g(m) = [E(m) − (1−m)K(m)] / K(m)     (≈ m/2: A ∝ e^(−ξωt))
    dθ/dt = ω_d·π/(2K(m)),  ω_d = ω√(1−ξ²)                     (≈ ω_d·(1 − A²/16))

Both integrate in closed form through power series in m (:func:`ringdown_model`); the
result is exact for ξ = 0 (the elliptic solution) and for small swings (the damped linear
oscillator), with errors of order ξ·A³ in between, far below sensor noise for
instrument-sized swings (checked against DOP853 integration of eq. (1) in the tests).
``amplitude`` and ``phase`` are the envelope amplitude and the phase θ at t = 0 of the
time axis.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.optimize as sopt
from scipy import ndimage
from scipy.special import ellipj, ellipk

from .noise import AR1Noise, AutocovarianceNoise, NoiseModel, WhiteNoise

__all__ = [
    "RingdownResult",
    "FrequencyCheck",
    "NoiseResult",
    "AllanResult",
    "fit_ringdown",
    "fit_noise",
    "allan_deviation",
    "allan_variance_theory",
    "ringdown_model",
    "check_saturation",
    "NOISE_TERMS",
]

# Largest swing the series of the ring-down model are used for (rad, ≈ 34°).
MAX_AMPLITUDE = 0.6
_ORDER = 24  # power-series order in m; m ≤ sin²(0.3) ≈ 0.087 → truncation ≪ 1e-20

# --------------------------------------------------------------------------------------
# power series of the complete elliptic integrals and of the slow flow


def _series_div(a, b):
    """Power series a/b (b[0] ≠ 0), truncated to _ORDER terms."""
    q = np.zeros(_ORDER)
    r = np.zeros(_ORDER)
    r[: min(len(a), _ORDER)] = a[:_ORDER]
    for k in range(_ORDER):
        q[k] = r[k] / b[0]
        n = min(len(b), _ORDER - k)
        r[k : k + n] -= q[k] * b[:n]
    return q


def _slow_flow_series():
    n = np.arange(_ORDER + 1)
    # K(m) = π/2·Σ a_n mⁿ,  E(m) = π/2·Σ a_n mⁿ/(1 − 2n),  a_n = (C(2n, n)/4ⁿ)²
    c = np.ones(_ORDER + 1)
    for k in range(1, _ORDER + 1):
        c[k] = c[k - 1] * (2 * k - 1) / (2 * k)
    a = c * c
    kt = a[:_ORDER]
    et = a / (1 - 2 * n)
    # E − (1 − m)K = π/2·m·Ñ(m)
    num = et - a + np.r_[0.0, a[:-1]]
    nt = num[1 : _ORDER + 1]
    # F(m) = ∫ dm/(4g) = ½ ln m + h(m),  h' = (K̃ − 2Ñ)/(4mÑ)
    hp = _series_div((kt - 2 * nt)[1:], 4 * nt)[: _ORDER - 1]
    h = np.r_[0.0, hp / np.arange(1, _ORDER)]
    # ψ(m) = ∫ (1 − 1/K̃)/(4g) dm = ∫ (K̃ − 1)/(4mÑ) dm
    km1 = kt.copy()
    km1[0] -= 1.0
    pp = _series_div(km1[1:], 4 * nt)[: _ORDER - 1]
    psi = np.r_[0.0, pp / np.arange(1, _ORDER)]
    return h, psi


_H, _PSI = _slow_flow_series()


def _divided(coef, m0, r, shift):
    """Σ_{k>shift} coef[k]·m0^(k−shift−1)·(1 + r + … + r^(k−shift−1)).

    The divided difference [f(m0) − f(m0·r)] / (m0 − m0·r) of f(m) = Σ coef[k]·m^(k−shift),
    without the division (regular at r = 1).
    """
    acc = np.zeros_like(r)
    geo = np.zeros_like(r)
    pw = np.ones_like(r)
    for k in range(shift + 1, _ORDER):
        geo = geo + pw
        pw = pw * r
        acc = acc + coef[k] * m0 ** (k - shift - 1) * geo
    return acc


def _phi_over_m(m):
    """p(m) = ψ(m)/m."""
    return np.polynomial.polynomial.polyval(m, _PSI[1:])


def _slow_flow(t, m0, lam):
    """m(t)/m0 and ∫0^t π/(2K(m(s))) ds for dm/dt = −4λg(m), m(0) = m0.

    Closed form through F(m) = ½ln m + h(m) (F(m0) − F(m) = λt) and ψ; every division by λ
    is done analytically, so λ = 0 (and λ < 0) is regular.
    """
    t = np.asarray(t, dtype=float)
    r = np.exp(-2.0 * lam * t)
    for _ in range(12):
        h1 = _divided(_H, m0, r, 0)
        x = -2.0 * lam * t + 2.0 * m0 * (1.0 - r) * h1
        r = np.exp(x)
    h1 = _divided(_H, m0, r, 0)
    x = -2.0 * lam * t + 2.0 * m0 * (1.0 - r) * h1
    small = np.abs(x) < 1e-8
    xs = np.where(small, 1.0, x)
    e = np.where(small, 1.0 + 0.5 * x, np.expm1(xs) / xs)
    d = 2.0 * t * e / (1.0 + 2.0 * m0 * h1 * e)  # (1 − r)/λ
    p1 = _divided(_PSI, m0, r, 1)
    phase_time = t - m0 * d * (_phi_over_m(m0) + r * m0 * p1)
    return r, phase_time


def ringdown_model(
    t, alpha_h: float, amplitude: float, phase: float, omega: float, xi: float
) -> np.ndarray:
    """α(t) = α_H + α_v(t) of a swing of eq. (1): envelope amplitude A and phase θ at t = 0.

    The closed-form averaged solution described in the module docstring (exact for ξ = 0;
    relative error of order ξ·A² otherwise). ``amplitude`` must be below
    ``MAX_AMPLITUDE`` (0.6 rad).
    """
    t = np.asarray(t, dtype=float)
    amplitude = abs(float(amplitude))
    if amplitude >= MAX_AMPLITUDE:
        raise ValueError(
            f"amplitude = {amplitude:.3g} rad: the ring-down model is built for "
            f"swings below {MAX_AMPLITUDE} rad"
        )
    m0 = math.sin(amplitude / 2.0) ** 2
    lam = xi * omega
    r, tau = _slow_flow(t, m0, lam)
    m = np.clip(m0 * r, 0.0, 0.99)
    wd = omega * math.sqrt(max(1.0 - xi * xi, 0.0))
    theta = phase + wd * tau
    km = ellipk(m)
    sn = ellipj(2.0 * km * theta / np.pi, m)[0]
    return alpha_h + 2.0 * np.arcsin(np.sqrt(m) * sn)


def _model_fast(t, p):
    """ringdown_model for the optimiser: parameters (α_H, A, θ0, ω, ξ), no validation."""
    alpha_h, amplitude, phase, omega, xi = p
    m0 = min(math.sin(min(abs(amplitude), 3.0) / 2.0) ** 2, 0.95)
    r, tau = _slow_flow(t, m0, xi * omega)
    m = np.clip(m0 * r, 0.0, 0.99)
    wd = omega * math.sqrt(max(1.0 - xi * xi, 0.0))
    sn = ellipj(2.0 * ellipk(m) * (phase + wd * tau) / np.pi, m)[0]
    return alpha_h + 2.0 * np.arcsin(np.sqrt(m) * sn)


def _phase_envelope(t, amplitude, phase, omega, xi):
    """Phase θ(t) and peak amplitude A(t) of the model's swing."""
    m0 = math.sin(abs(amplitude) / 2.0) ** 2
    r, tau = _slow_flow(np.asarray(t, dtype=float), m0, xi * omega)
    wd = omega * math.sqrt(max(1.0 - xi * xi, 0.0))
    return phase + wd * tau, 2.0 * np.arcsin(np.sqrt(np.clip(m0 * r, 0.0, 0.99)))


def _envelope(t, amplitude, omega, xi):
    """Peak amplitude A(t) of the model's swing."""
    m0 = math.sin(abs(amplitude) / 2.0) ** 2
    r, _ = _slow_flow(np.atleast_1d(np.asarray(t, dtype=float)), m0, xi * omega)
    return 2.0 * np.arcsin(np.sqrt(np.clip(m0 * r, 0.0, 0.99)))


# --------------------------------------------------------------------------------------
# input checks shared by the fits


def _as_record(angle, name="angle"):
    x = np.asarray(angle, dtype=float)
    if x.ndim != 1:
        raise ValueError(
            f"{name}: need a one-dimensional sequence of angle samples, got shape {x.shape}"
        )
    if not np.all(np.isfinite(x)):
        bad = int(np.count_nonzero(~np.isfinite(x)))
        raise ValueError(
            f"{name}: {bad} samples are not finite numbers (NaN or inf); drop "
            "them or pass the sample times/indices of the valid ones"
        )
    return x


def check_saturation(angle, *, min_run: int = 5, min_samples: int = 10) -> None:
    """Raise ValueError if the record is clipped at the sensor's range.

    A clipped record has runs of identical samples at its largest (or smallest) value;
    noise makes such runs practically impossible in an unclipped one. Runs of at least
    ``min_run`` samples summing to ``min_samples`` or more at either extreme count as
    saturation.
    """
    x = np.asarray(angle, dtype=float)
    if x.size < min_run:
        return
    for label, extreme in (("upper", np.max(x)), ("lower", np.min(x))):
        at = x == extreme
        if np.count_nonzero(at) < min_samples:
            continue
        edges = np.diff(np.r_[0, at.astype(np.int8), 0])
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        runs = ends - starts
        long_runs = runs[runs >= min_run]
        if long_runs.sum() >= min_samples:
            first = int(starts[runs >= min_run][0])
            raise ValueError(
                f"the record saturates: {int(long_runs.sum())} samples in {long_runs.size} "
                f"runs sit at the sensor's {label} limit {extreme:+.6g} rad (first at sample "
                f"{first}); cut the saturated part off (e.g. start after it) or record with "
                "a smaller excitation"
            )


def _time_axis(n, delta0, t, t0):
    if t is None:
        if delta0 is None:
            raise ValueError("give the sample interval delta0 (s) or the sample times t")
        if not (np.isfinite(delta0) and delta0 > 0):
            raise ValueError(f"delta0 = {delta0!r}: the sample interval must be a number > 0 (s)")
        return t0 + np.arange(n) * float(delta0), float(delta0)
    t = np.asarray(t, dtype=float)
    if t.shape != (n,):
        raise ValueError(f"t has shape {t.shape}, but there are {n} angle samples")
    dt = np.diff(t)
    if not np.all(np.isfinite(t)) or np.any(dt <= 0):
        raise ValueError("t: sample times must be finite and strictly increasing")
    d0 = float(np.median(dt)) if delta0 is None else float(delta0)
    return t, d0


# --------------------------------------------------------------------------------------
# ring-down


@dataclass(frozen=True)
class FrequencyCheck:
    """Amplitude dependence of the swing frequency over the decay: ω_j = Ω·(1 − c·A_j²).

    ``coefficient`` c ± ``coefficient_stderr`` from local sine fits over sub-windows (times
    ``times``, peak amplitudes ``amplitudes``, frequencies ``frequencies`` ±
    ``frequencies_stderr``, rad/s); ``nominal`` is METHOD.md's 1/16 (ω0 = ω(1 − A²/16)) and
    ``exact`` the coefficient the exact elliptic frequency gives over the same amplitudes
    (1/16 − 11A²/3072 + …). ``omega`` is the intercept Ω/√(1−ξ²), an independent estimate
    of the small-swing ω. ``birge_ratio`` √(χ²/dof) of the line fit (uncertainties are
    scaled by it when it exceeds 1).
    """

    coefficient: float
    coefficient_stderr: float
    nominal: float
    exact: float
    omega: float
    omega_stderr: float
    times: np.ndarray
    amplitudes: np.ndarray
    frequencies: np.ndarray
    frequencies_stderr: np.ndarray
    birge_ratio: float

    @property
    def deviation_sigma(self) -> float:
        """(c − exact)/σ_c: how many standard uncertainties c is from the pendulum law."""
        return (self.coefficient - self.exact) / self.coefficient_stderr


@dataclass(frozen=True)
class RingdownResult:
    """Ring-down fit of a free swing (:func:`fit_ringdown`).

    Fitted parameters with standard uncertainties (``*_stderr``): ``alpha_h`` (rad, the
    constant part), ``amplitude`` (rad, envelope peak angle at t = 0 of the time axis),
    ``phase`` (rad, θ at t = 0: the swing is ≈ A·sin θ), ``omega`` (rad/s, small-swing
    natural frequency of eq. (1)), ``xi`` (damping). ``covariance`` is their 5×5
    covariance in that order (``PARAMETERS``). ``residual_rms`` is the RMS of data − model
    (rad), ``n_samples``, ``duration`` (s), ``delta0`` (s) describe the record, ``initial``
    the robust start (``omega``, ``xi``, ``amplitude`` from the FFT peak, the analytic
    signal's phase and the log-decrement of its envelope). ``frequency_check`` is a
    :class:`FrequencyCheck` or None (too few periods); ``nfev``, ``message`` come from the
    optimiser. ``t`` and ``residuals`` (model − data) are kept for plots.
    ``residual_noise`` is the noise model R fitted to the least-squares residuals (white,
    AR(1) or both, as :func:`fit_noise` with ``terms="auto"`` finds) with which the final
    fit is generalised least squares and ``covariance`` its (JᵀR⁻¹J)⁻¹; None for a record
    too short for a noise fit (< 2000 samples in gap-free runs of ≥ 256), whose
    uncertainties are a Bartlett HAC sandwich of the least-squares fit.
    """

    PARAMETERS = ("alpha_h", "amplitude", "phase", "omega", "xi")

    alpha_h: float
    alpha_h_stderr: float
    amplitude: float
    amplitude_stderr: float
    phase: float
    phase_stderr: float
    omega: float
    omega_stderr: float
    xi: float
    xi_stderr: float
    covariance: np.ndarray
    residual_rms: float
    n_samples: int
    duration: float
    delta0: float
    initial: dict
    frequency_check: FrequencyCheck | None
    nfev: int
    message: str
    t: np.ndarray = field(repr=False)
    residuals: np.ndarray = field(repr=False)
    residual_noise: NoiseModel | None = None

    @property
    def frequency_hz(self) -> float:
        return self.omega / (2 * np.pi)

    @property
    def frequency_hz_stderr(self) -> float:
        return self.omega_stderr / (2 * np.pi)

    @property
    def final_amplitude(self) -> float:
        """Envelope amplitude at the last sample (rad)."""
        return float(_envelope(self.t[-1], self.amplitude, self.omega, self.xi)[0])

    def model(self, t=None) -> np.ndarray:
        """The fitted swing α_H + α_v(t) (at the record's times by default)."""
        t = self.t if t is None else np.asarray(t, dtype=float)
        return ringdown_model(t, self.alpha_h, self.amplitude, self.phase, self.omega, self.xi)


def _fill_gaps(t, x, d0):
    """Samples on a uniform grid (gaps linearly interpolated): for the initial guess only."""
    idx = np.rint((t - t[0]) / d0).astype(np.int64)
    if idx[-1] == x.size - 1 and np.all(np.diff(idx) == 1):
        return x
    grid = np.arange(idx[-1] + 1)
    return np.interp(grid, idx, x)


def _initial_guess(t, x, d0):
    """FFT peak, then phase slope and log-envelope of the band-passed analytic signal."""
    y = _fill_gaps(t, x, d0)
    n = y.size
    T = n * d0
    y = y - np.mean(y)
    nfft = 1 << int(math.ceil(math.log2(4 * n)))
    spec = np.abs(np.fft.rfft(y * np.hanning(n), nfft))
    f = np.fft.rfftfreq(nfft, d0)
    lo = np.searchsorted(f, 1.5 / T)
    if lo >= spec.size - 2:
        raise ValueError(f"the record is too short ({n} samples, {T:.3g} s) for a ring-down fit")
    k = lo + int(np.argmax(spec[lo:-1]))
    floor = float(np.median(spec[lo:]))
    snr = spec[k] / floor if floor > 0 else np.inf
    if snr < 30:
        raise ValueError(
            f"no swing found in the record: its largest spectral peak ({f[k]:.4g} Hz) stands "
            f"only {snr:.1f}× above the median noise level; a ring-down record needs a free "
            "swing decaying after a kick"
        )
    a, b, c = np.log(spec[k - 1 : k + 2] + 1e-300)
    den = a - 2 * b + c
    shift = 0.5 * (a - c) / den if den < 0 else 0.0
    f_peak = f[k] + shift * (f[1] - f[0])
    periods = f_peak * T
    if periods < 10:
        raise ValueError(
            f"the record is too short: it holds {periods:.1f} periods of the {f_peak:.4g} Hz "
            f"swing ({n} samples); the ring-down fit needs at least 10"
        )
    # analytic signal of the band around the peak (one-sided spectrum → complex envelope)
    Y = np.fft.fft(y)
    fr = np.fft.fftfreq(n, d0)
    bw = min(max(0.25 * f_peak, 20.0 / T), 0.8 * f_peak)
    Y[(fr < f_peak - bw) | (fr > f_peak + bw)] = 0.0
    z = 2.0 * np.fft.ifft(Y)
    env = np.abs(z)
    i0, i1 = int(0.05 * n), int(0.95 * n)
    sel = np.arange(i0, i1)
    # stop where the swing has decayed into the noise of the band
    noise_band = math.sqrt(2.0 * bw * d0) * float(np.std(y[-max(n // 10, 16) :]))
    strong = env[sel] > max(0.05 * env[sel].max(), 10 * noise_band)
    if not strong[0]:
        strong[0] = True
    stop = np.argmin(strong) if not np.all(strong) else strong.size
    sel = sel[: max(stop, 16)]
    tt = np.arange(n)[sel] * d0
    w = env[sel] ** 2
    ph = np.unwrap(np.angle(z[sel]))
    Aw = np.vstack([np.ones_like(tt), tt]).T * np.sqrt(w)[:, None]
    c_ph = np.linalg.lstsq(Aw, ph * np.sqrt(w), rcond=None)[0]
    c_env = np.linalg.lstsq(Aw, np.log(env[sel]) * np.sqrt(w), rcond=None)[0]
    lam = max(-c_env[1], 0.0)
    w_mean = c_ph[1]
    a0 = math.exp(c_env[0])
    mean_a2 = float(np.sum(w * env[sel] ** 2) / np.sum(w))
    omega = w_mean / (1.0 - mean_a2 / 16.0)
    xi = min(lam / omega, 0.5)
    phase = c_ph[0] + np.pi / 2 - w_mean * t[0]  # phase at t = 0 of the caller's axis
    # amplitude at t = 0 of the caller's axis (the envelope fit is relative to t[0])
    a0 = a0 * math.exp(lam * t[0])
    return dict(
        omega=float(omega),
        xi=float(xi),
        amplitude=float(a0),
        phase=float(np.angle(np.exp(1j * phase))),
        frequency_fft_hz=float(f_peak),
        snr=float(snr),
    )


def _andrews_lags(r, n):
    """Andrews (1991) AR(1) plug-in bandwidth for a Bartlett HAC estimate."""
    r = r - r.mean()
    rho = float(np.dot(r[1:], r[:-1]) / np.dot(r, r)) if np.dot(r, r) > 0 else 0.0
    rho = min(max(rho, -0.99), 0.99)
    alpha = 4 * rho * rho / ((1 - rho) ** 2 * (1 + rho) ** 2)
    return int(min(max(math.ceil(1.1447 * (alpha * n) ** (1 / 3)), 1), n // 4))


def _acov(x, nlags):
    """Biased sample autocovariance r_0 … r_{nlags−1} (x already centred), by FFT."""
    n = x.size
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    X = np.fft.rfft(x, nfft)
    return np.fft.irfft(X * np.conj(X), nfft)[:nlags] / n


def _hac_covariance(J, r):
    """Sandwich (JᵀJ)⁻¹·JᵀΣJ·(JᵀJ)⁻¹ with a Bartlett-tapered residual autocovariance Σ."""
    n = r.size
    L = _andrews_lags(r, n)
    g = _acov(r - r.mean(), L + 1) * (1.0 - np.arange(L + 1) / (L + 1))
    col = np.zeros(n)
    col[: L + 1] = g
    SJ = sla.matmul_toeplitz(col, J, check_finite=False)
    meat = J.T @ SJ
    bread = np.linalg.pinv(J.T @ J)
    cov = bread @ meat @ bread
    return 0.5 * (cov + cov.T)


def _residual_noise(r, idx):
    """(σ_AS², σ_d², ρ) of the noise model fitted to residuals ``r`` at integer sample
    indices ``idx``; None when they are too short for a noise fit.

    :func:`fit_noise` with ``terms="auto"``: a term the residuals do not need is left out
    (a free AR(1) term fitted to white residuals would bend the spectrum near the swing
    frequency by a few % at random, and σ with it); where it refuses (the two terms
    inseparable, or a line left in the residuals), white + AR(1) fitted as it comes."""
    segs = [s for s in _segments(r.size, idx) if s.stop - s.start >= _MIN_SEGMENT]
    if sum(s.stop - s.start for s in segs) < _MIN_NOISE_SAMPLES:
        return None
    try:
        fit = fit_noise(r, 1.0, index=idx, max_lag=1, allan=False)
        return fit.sigma_white**2, fit.sigma_ar1**2, fit.rho
    except ValueError:
        pass
    pieces = [r[s] - np.mean(r[s]) for s in segs]
    w, per, Is = _periodograms(pieces, taper=False)
    level = np.concatenate(
        [ndimage.median_filter(i, size=min(101, i.size), mode="mirror") for i in Is]
    ) / math.log(2.0)
    theta = _whittle_fit(w, per, level, "white+ar1")[0]
    return math.exp(theta[0]), math.exp(theta[1]), math.tanh(theta[2])


def _white_ar1_acov(s2, d2, rho, lags):
    """Autocovariance r_0 … r_{lags−1} of σ_AS²·I + σ_d²·ρ^|i−j|."""
    acov = d2 * rho ** np.arange(lags, dtype=float)
    acov[0] += s2
    return acov


def _white_ar1_whitener(idx, s2, d2, rho):
    """W with WᵀW = R⁻¹ exactly, R = σ_AS²·I + σ_d²·ρ^|i−j| at sample indices ``idx``
    (gaps allowed): returns X ↦ W·X for X of shape (n,) or (n, p).

    The AR(1) difference A (row k: u_k − ρ^Δk·u_(k−1), Δk the index step; row 0: u_0)
    turns the AR(1) part into independent innovations, A·R_d·Aᵀ = diag(σ_d², σ_d²(1 −
    ρ^(2Δk))), so T = A·R·Aᵀ = σ_AS²·A·Aᵀ + that diagonal is tridiagonal; with T = L·Lᵀ
    (banded Cholesky) W = L⁻¹·A: two O(n) banded operations, no dense R (this is the
    innovations form of the Kalman filter of the state-space model, written as matrices).
    """
    steps = np.diff(np.asarray(idx, dtype=np.int64)).astype(float)
    a = rho**steps  # ρ^Δk: the AR(1) correlation across each step (gaps included)
    n = steps.size + 1
    diag = np.empty(n)
    diag[0] = s2 + d2
    diag[1:] = s2 * (1.0 + a * a) + d2 * (1.0 - a * a)
    band = np.zeros((2, n))  # lower form for cholesky_banded: diagonal, sub-diagonal
    band[0] = diag
    band[1, :-1] = -s2 * a
    chol = sla.cholesky_banded(band, lower=True, check_finite=False)

    def whiten(X):
        X = np.asarray(X, dtype=float)
        AX = X.copy()
        AX[1:] -= a.reshape((-1,) + (1,) * (X.ndim - 1)) * X[:-1]
        return sla.solve_banded((1, 0), chol, AX, check_finite=False)

    return whiten


def _central_jacobian(t, p):
    """∂ model/∂p at p by central differences (relative steps 1e-6; truncation ≈ 1e-12)."""
    J = np.empty((t.size, p.size))
    for k in range(p.size):
        h = 1e-6 * max(abs(p[k]), 1e-3)
        up, down = p.copy(), p.copy()
        up[k] += h
        down[k] -= h
        J[:, k] = (_model_fast(t, up) - _model_fast(t, down)) / (2.0 * h)
    return J


def _model_sandwich(J, idx, acov):
    """(JᵀJ)⁻¹·Jᵀ R J·(JᵀJ)⁻¹, R_ij = acov[|idx_i − idx_j|] (a Toeplitz product by FFT on
    the full sample grid, the missing samples zero)."""
    pos = np.asarray(idx - idx[0], dtype=np.int64)
    grid = np.zeros((int(pos[-1]) + 1, J.shape[1]))
    grid[pos] = J
    RJ = sla.matmul_toeplitz(acov[: grid.shape[0]], grid, check_finite=False)
    RJ = RJ.reshape(grid.shape)[pos]
    meat = J.T @ RJ
    bread = np.linalg.pinv(J.T @ J)
    cov = bread @ meat @ bread
    return 0.5 * (cov + cov.T)


def _local_frequency(t, x, theta, env, idx=None, acov=None):
    """Local fit c + (env/env_c)·(a sin ψ + b cos ψ), ψ = ωτ + (θ − θ_c − θ'_c·τ).

    ``theta`` and ``env`` are the global fit's phase and envelope on the window: only
    their curvature is used (a decay-dependent chirp), the frequency ω at the window
    centre t_c and the amplitude √(a² + b²) there are fitted freely.
    Returns t_c, ω, σ_ω (sandwich with the noise model ``acov`` fitted to the global
    residuals at sample indices ``idx``, or a HAC sandwich without it), amplitude.
    """
    ic = t.size // 2
    tc = t[ic]
    tau = t - tc
    slope = float(np.polyfit(tau[ic - 2 : ic + 3], theta[ic - 2 : ic + 3], 2)[1])
    q = theta - theta[ic] - slope * tau
    dec = env / env[ic]

    def resid(p):
        c, a, b, w = p
        psi = w * tau + q
        return c + dec * (a * np.sin(psi) + b * np.cos(psi)) - x

    psi0 = slope * tau + q
    H = np.column_stack([np.ones_like(tau), dec * np.sin(psi0), dec * np.cos(psi0)])
    coef = np.linalg.lstsq(H, x, rcond=None)[0]
    sol = sopt.least_squares(
        resid, np.r_[coef, slope], method="lm", x_scale="jac", xtol=1e-14, ftol=1e-14
    )
    if acov is None:
        cov = _hac_covariance(sol.jac, sol.fun)
    else:
        cov = _model_sandwich(sol.jac, idx, acov)
    return tc, float(sol.x[3]), math.sqrt(max(cov[3, 3], 0.0)), float(np.hypot(*sol.x[1:3]))


def _weighted_line(x, y, s):
    """y = p0 + p1·x with σ = s: (p, cov, birge ratio); cov scaled by the ratio if > 1."""
    w = 1.0 / s**2
    A = np.column_stack([np.ones_like(x), x])
    F = A.T @ (A * w[:, None])
    cov = np.linalg.inv(F)
    p = cov @ (A.T @ (w * y))
    chi2 = float(np.sum(w * (y - A @ p) ** 2))
    dof = max(x.size - 2, 1)
    birge = math.sqrt(chi2 / dof)
    if birge > 1:
        cov = cov * birge**2
    return p, cov, birge


def _frequency_check(t, x, sol, sub_windows, idx=None, acov=None):
    alpha_h, amplitude, phase, omega, xi = sol
    T = t[-1] - t[0]
    periods = omega * T / (2 * np.pi)
    if sub_windows is None:
        sub_windows = int(min(max(periods // 8, 4), 40))
    if sub_windows < 3 or periods / sub_windows < 4:
        return None
    edges = np.linspace(t[0], t[-1], sub_windows + 1)
    theta, env = _phase_envelope(t, amplitude, phase, omega, xi)
    rows = []
    for j in range(sub_windows):
        sel = (
            (t >= edges[j]) & (t <= edges[j + 1])
            if j == sub_windows - 1
            else (t >= edges[j]) & (t < edges[j + 1])
        )
        if np.count_nonzero(sel) < 32:
            continue
        rows.append(
            _local_frequency(
                t[sel], x[sel], theta[sel], env[sel], None if idx is None else idx[sel], acov
            )
        )
    if len(rows) < 3:
        return None
    tc, wj, sj, aj = (np.array(v) for v in zip(*rows, strict=True))
    aj = aj - aj**3 / 192.0  # fundamental → peak amplitude (A sin θ + A³/192 sin 3θ)
    sj = np.maximum(sj, 1e-300)
    p, cov, birge = _weighted_line(aj**2, wj, sj)
    big_omega, slope = p
    c = -slope / big_omega
    # δc = c·(δslope/slope − δΩ/Ω) → gradient (∂c/∂p0, ∂c/∂p1) = (slope/Ω², −1/Ω)
    grad = np.array([slope / big_omega**2, -1.0 / big_omega])
    c_err = math.sqrt(max(float(grad @ cov @ grad), 0.0))
    wd = omega * math.sqrt(1.0 - xi * xi)
    exact_w = wd * np.pi / (2.0 * ellipk(np.sin(aj / 2.0) ** 2))
    pe, _, _ = _weighted_line(aj**2, exact_w, sj)
    scale = 1.0 / math.sqrt(1.0 - xi * xi)
    return FrequencyCheck(
        coefficient=float(c),
        coefficient_stderr=c_err,
        nominal=1.0 / 16.0,
        exact=float(-pe[1] / pe[0]),
        omega=float(big_omega * scale),
        omega_stderr=float(math.sqrt(cov[0, 0]) * scale),
        times=tc,
        amplitudes=aj,
        frequencies=wj,
        frequencies_stderr=sj,
        birge_ratio=birge,
    )


def _canonical(p):
    """Parameters with A ≥ 0 and θ0 in (−π, π] (the model depends on |A| only)."""
    p = np.array(p, dtype=float)
    p[1] = abs(p[1])
    p[2] = float(np.angle(np.exp(1j * p[2])))
    return p


def fit_ringdown(
    angle,
    delta0: float | None = None,
    *,
    t=None,
    t0: float = 0.0,
    frequency_check: bool = True,
    sub_windows: int | None = None,
    progress=None,
) -> RingdownResult:
    """Fit the nonlinear damped swing of eq. (1) to a ring-down record.

    ``angle``: samples (rad). Times: ``t0 + i·delta0`` or explicit ``t`` (gaps allowed;
    ``delta0`` then defaults to the median spacing). ``progress``, if given, is called
    with a short description of each stage. Raises ValueError, in words, when the record
    is too short (< 10 periods), holds no swing, or saturates.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> omega, delta0 = 2 * np.pi * 5.0, 1e-3
    >>> t = np.arange(20000) * delta0
    >>> angle = 0.01 + 0.02 * np.exp(-0.002 * omega * t) * np.cos(omega * t + 0.3)
    >>> res = fit_ringdown(angle + 1e-6 * rng.standard_normal(t.size), delta0)
    >>> round(res.omega / (2 * np.pi), 3), round(res.xi, 4)  # f (Hz), ξ
    (5.0, 0.002)
    """
    x = _as_record(angle)
    if x.size < 64:
        raise ValueError(
            f"the record is too short: {x.size} samples; the ring-down fit needs "
            "at least 64 (and 10 periods of the swing)"
        )
    t, d0 = _time_axis(x.size, delta0, t, t0)
    check_saturation(x)
    if progress:
        progress("ring-down: initial guess (FFT peak, log-decrement)")
    g = _initial_guess(t, x, d0)
    if g["amplitude"] >= MAX_AMPLITUDE:
        raise ValueError(
            f"the swing amplitude ≈ {g['amplitude']:.3g} rad is beyond the "
            f"ring-down model's range (< {MAX_AMPLITUDE} rad)"
        )
    p0 = np.array([float(np.mean(x)), g["amplitude"], g["phase"], g["omega"], g["xi"]])

    def resid(p):
        return _model_fast(t, p) - x

    if progress:
        progress("ring-down: nonlinear least squares")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sol = sopt.least_squares(
            resid, p0, method="lm", x_scale="jac", xtol=1e-12, ftol=1e-14, gtol=1e-14, max_nfev=2000
        )
    p = _canonical(sol.x)
    r = _model_fast(t, p) - x
    rms = float(np.sqrt(np.mean(r * r)))
    if not np.isfinite(rms) or rms > 0.2 * abs(p[1]) or not (0 < p[3] < np.pi / d0):
        raise ValueError(
            f"the ring-down fit did not converge (residual RMS {rms:.3g} rad against a swing "
            f"of {abs(p[1]):.3g} rad): is this a free swing of a single frequency?"
        )
    if p[1] >= MAX_AMPLITUDE:
        raise ValueError(
            f"the fitted amplitude {p[1]:.3g} rad is beyond the ring-down "
            f"model's range (< {MAX_AMPLITUDE} rad)"
        )
    # Uncertainties (and the final estimate): generalised least squares with the white +
    # AR(1) noise model fitted to these residuals. Whitened by W (WᵀW = R⁻¹), the fit is
    # the maximum-likelihood one under that R and (J_wᵀJ_w)⁻¹ is its Cramér–Rao bound, so
    # σ holds whatever the colour of the noise the model can describe. (A Bartlett HAC
    # sandwich of the least-squares fit reads the lag-1 correlation, which white + AR(1)
    # noise keeps small, and missed the long AR(1) memory: σ_ω ≈ 1.5× too small at
    # ρ = 0.95.) Too short for a noise fit: least squares with the HAC sandwich.
    idx = np.rint((t - t[0]) / d0).astype(np.int64)
    if progress:
        progress("ring-down: noise model of the residuals")
    noise = _residual_noise(r, idx) if np.all(np.diff(idx) > 0) else None
    acov = residual_noise = None
    if noise is None:
        cov = _hac_covariance(sol.jac, r)
    else:
        s2, d2, rho = noise
        acov = _white_ar1_acov(s2, d2, rho, int(idx[-1]) + 1)
        terms = [WhiteNoise(math.sqrt(s2))] if s2 > 0 else []
        terms += [AR1Noise(math.sqrt(d2), rho)] if d2 > 0 else []
        residual_noise = terms[0] if len(terms) == 1 else terms[0] + terms[1]
        whiten = _white_ar1_whitener(idx, s2, d2, rho)
        if progress:
            progress("ring-down: generalised least squares with that noise model")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            gls = sopt.least_squares(
                lambda q: whiten(_model_fast(t, q) - x),
                p,
                method="lm",
                x_scale="jac",
                xtol=1e-12,
                ftol=1e-14,
                gtol=1e-14,
                max_nfev=2000,
            )
        p = _canonical(gls.x)
        r = _model_fast(t, p) - x
        rms = float(np.sqrt(np.mean(r * r)))
        Jw = whiten(_central_jacobian(t, p))
        cov = np.linalg.inv(Jw.T @ Jw)
        cov = 0.5 * (cov + cov.T)
    err = np.sqrt(np.maximum(np.diag(cov), 0.0))
    check = None
    if frequency_check:
        if progress:
            progress("ring-down: frequency against amplitude over sub-windows")
        check = _frequency_check(t, x, p, sub_windows, idx if acov is not None else None, acov)
    return RingdownResult(
        alpha_h=float(p[0]),
        alpha_h_stderr=float(err[0]),
        amplitude=float(p[1]),
        amplitude_stderr=float(err[1]),
        phase=float(p[2]),
        phase_stderr=float(err[2]),
        omega=float(p[3]),
        omega_stderr=float(err[3]),
        xi=float(p[4]),
        xi_stderr=float(err[4]),
        covariance=cov,
        residual_rms=rms,
        n_samples=int(x.size),
        duration=float(t[-1] - t[0] + d0),
        delta0=d0,
        initial=g,
        frequency_check=check,
        nfev=int(sol.nfev),
        message=str(sol.message),
        t=t,
        residuals=r,
        residual_noise=residual_noise,
    )


# --------------------------------------------------------------------------------------
# Allan deviation


@dataclass(frozen=True)
class AllanResult:
    """Overlapping Allan deviation of a rate-like series and its IEEE-952-style reading.

    ``tau`` (s), ``adev`` (same unit as the data), ``adev_err`` (1σ, ≈ adev/√(N/m)),
    ``n_terms`` (second differences summed at each τ).

    Reading (unit of the data = rad for the angle): ``white_noise`` N (rad·√s; the
    σ = N/√τ line, read at τ = 1 s), ``bias_instability`` B (rad; σ_min/0.664, the flat
    floor at ``bias_instability_tau``; ``bias_instability_bounded`` is True when the
    curve is still falling at the longest τ, so B is only an upper bound),
    ``random_walk`` K (rad/√s; the σ = K·√(τ/3) line, read at τ = 3 s). The coefficients
    come from a weighted non-negative least-squares fit of σ²(τ) = N²/τ + 0.441·B² + K²τ/3
    (+ a Gauss–Markov term of correlation time ``correlation_time`` when given):
    ``fit_white_noise``, ``fit_bias_instability``, ``fit_random_walk``, ``fit_markov``
    (its σ, rad).
    """

    tau: np.ndarray
    adev: np.ndarray
    adev_err: np.ndarray
    n_terms: np.ndarray
    white_noise: float
    bias_instability: float
    bias_instability_tau: float
    bias_instability_bounded: bool
    random_walk: float
    fit_white_noise: float
    fit_bias_instability: float
    fit_random_walk: float
    fit_markov: float
    correlation_time: float | None
    delta0: float

    def model(self, tau=None) -> np.ndarray:
        """Allan deviation of the fitted terms at ``tau`` (default: the measured τ)."""
        tau = self.tau if tau is None else np.asarray(tau, dtype=float)
        return np.sqrt(
            _allan_basis(tau, self.delta0, self.correlation_time)
            @ np.array(
                [
                    self.fit_white_noise**2,
                    self.fit_bias_instability**2,
                    self.fit_random_walk**2,
                    self.fit_markov**2,
                ]
            )
        )


_FLICKER = 2.0 * math.log(2.0) / math.pi  # Allan variance of bias instability B: 0.4413·B²


def _allan_basis(tau, delta0, correlation_time):
    m = np.maximum(np.rint(np.asarray(tau) / delta0), 1)
    cols = [1.0 / (m * delta0), np.full(m.shape, _FLICKER), m * delta0 / 3.0]
    if correlation_time:
        rho = math.exp(-delta0 / correlation_time)
        cols.append(_ar1_allan(m, rho))
    else:
        cols.append(np.zeros(m.shape))
    return np.column_stack(cols)


def _ar1_allan(m, rho):
    """Allan variance of a unit-variance AR(1) sequence at averaging factors m."""
    m = np.asarray(m, dtype=float)

    def V(n):  # Var(Σ_{i<n} y_i) for r_k = ρ^k
        return n * (1 + rho) / (1 - rho) - 2 * rho * (1 - rho**n) / (1 - rho) ** 2

    return (4 * V(m) - V(2 * m)) / (2 * m * m)


def allan_variance_theory(noise, m, delta0: float | None = None) -> np.ndarray:
    """Exact Allan variance of a stationary sequence at averaging factors ``m`` (τ = m·δ0).

    ``noise`` is a NoiseModel or an autocovariance sequence r_0, r_1, … (lags beyond it
    zero). σ²(m) = (4V(m) − V(2m))/(2m²), V(n) = Σ_{|k|<n} (n − |k|)·r_k. For white noise
    σ² this is σ²/m. (``delta0`` is accepted for symmetry and unused.)
    """
    m = np.atleast_1d(np.asarray(m, dtype=np.int64))
    if np.any(m < 1):
        raise ValueError("m: averaging factors must be ≥ 1")
    n_max = int(2 * m.max())
    if isinstance(noise, NoiseModel):
        r = noise.autocovariance(n_max)
    else:
        r = np.zeros(n_max)
        a = np.asarray(noise, dtype=float).ravel()[:n_max]
        r[: a.size] = a
    k = np.arange(n_max, dtype=float)
    s1 = np.r_[0.0, np.cumsum(r[1:])]  # Σ_{1≤k<n} r_k at index n−1
    s2 = np.r_[0.0, np.cumsum(k[1:] * r[1:])]

    def V(n):
        return n * r[0] + 2.0 * (n * s1[n - 1] - s2[n - 1])

    return (4.0 * V(m) - V(2 * m)) / (2.0 * m.astype(float) ** 2)


def _default_m(n):
    top = max((n - 1) // 4, 1)
    m = np.unique(
        np.rint(np.logspace(0, math.log10(top), max(int(8 * math.log10(top)) + 1, 2))).astype(
            np.int64
        )
    )
    return m[m >= 1]


def allan_deviation(
    y, delta0: float, *, m=None, correlation_time: float | None = None
) -> AllanResult:
    """Overlapping Allan deviation of rate-like data ``y`` sampled every ``delta0`` s.

    Phase x_k = δ0·Σ_{i<k} y_i (x_0 = 0); at τ = m·δ0,
    σ²(τ) = Σ_k (x_{k+2m} − 2x_{k+m} + x_k)² / (2·τ²·(N + 1 − 2m)) — the batch ``oadev``
    of allantools for frequency data. ``m`` defaults to ≈ 8 log-spaced factors per decade
    up to N/4. The reading of the terms is described in :class:`AllanResult`.
    """
    y = _as_record(y, "y")
    if not (np.isfinite(delta0) and delta0 > 0):
        raise ValueError(f"delta0 = {delta0!r}: the sample interval must be a number > 0 (s)")
    n = y.size
    if n < 16:
        raise ValueError(
            f"the record is too short for an Allan deviation: {n} samples (need at least 16)"
        )
    m = _default_m(n) if m is None else np.unique(np.asarray(m, dtype=np.int64))
    m = m[(m >= 1) & (2 * m <= n - 1)]
    if m.size == 0:
        raise ValueError("m: no averaging factor fits in the record (need 2m < N)")
    yc = y - np.mean(y)  # a constant offset cancels in the second differences anyway
    x = np.r_[0.0, np.cumsum(yc)] * delta0
    adev = np.empty(m.size)
    nt = np.empty(m.size, dtype=np.int64)
    for j, mj in enumerate(m):
        d = x[2 * mj :] - 2.0 * x[mj:-mj] + x[: -2 * mj]
        nt[j] = d.size
        adev[j] = math.sqrt(float(d @ d) / (2.0 * d.size)) / (mj * delta0)
    tau = m * delta0
    err = adev / np.sqrt(np.maximum(nt / m, 1.0))
    # IEEE-952 reading: weighted NNLS on σ², then the classical read-offs
    B = _allan_basis(tau, delta0, correlation_time)
    wrow = 1.0 / (2.0 * err * adev)
    coef, _ = sopt.nnls(B * wrow[:, None], adev**2 * wrow)
    i_min = int(np.argmin(adev))
    white = math.sqrt(coef[0])
    return AllanResult(
        tau=tau,
        adev=adev,
        adev_err=err,
        n_terms=nt,
        white_noise=white,
        bias_instability=float(adev[i_min] / 0.664),
        bias_instability_tau=float(tau[i_min]),
        bias_instability_bounded=bool(i_min == m.size - 1),
        random_walk=math.sqrt(coef[2]),
        fit_white_noise=white,
        fit_bias_instability=math.sqrt(coef[1]),
        fit_random_walk=math.sqrt(coef[2]),
        fit_markov=math.sqrt(coef[3]),
        correlation_time=correlation_time,
        delta0=delta0,
    )


# --------------------------------------------------------------------------------------
# noise model from a static record

#: Noise-model terms :func:`fit_noise` can fit: "auto" (white + AR(1), or one term alone
#: when the record cannot separate the two and one explains it), or one fixed choice.
NOISE_TERMS = ("auto", "white+ar1", "white", "ar1")
_FREE = {"white+ar1": [0, 1, 2], "white": [0], "ar1": [1, 2]}
_RHO_BOUND = 7.0  # |atanh ρ| of the search: |ρ| ≤ 0.9999983
# A variance term is separated when its σ stands at least this many standard uncertainties
# from zero (relative standard uncertainty ≤ 1/3).
_SEPARATION_Z = 3.0
# χ² quantiles at p = 0.001 (1 and 2 degrees of freedom): a reduced model (one term) is
# accepted when the likelihood ratio against white + AR(1) stays below them.
_LR_LIMIT = {1: 10.83, 2: 13.82}
# Separated, but loosely (a note): the two variances correlate beyond this, or either σ
# is known to worse than this relative standard uncertainty.
_LOOSE_CORRELATION = 0.95
_LOOSE_RELATIVE = 0.1
# The measured autocovariance carries the model's tail until it is this small.
_TAIL = 1e-12


@dataclass(frozen=True)
class NoiseResult:
    """Noise fit of a static record (:func:`fit_noise`): R = σ_AS²·I + σ_d²·ρ^|i−j|.

    ``sigma_white`` σ_AS, ``sigma_ar1`` σ_d (rad), ``rho`` ρ (−1 < ρ < 1), each with
    ``*_stderr`` (Fisher information of the Whittle likelihood; 0 for a term the fit
    fixed); ``correlation`` their 3×3 correlation matrix; ``terms`` the model fitted
    ("white+ar1", "white": σ_d = 0, or "ar1": σ_AS = 0) and ``notes`` sentences on why a
    term was left out; ``mean`` the record's mean angle (rad); ``autocovariance`` the
    sample autocovariance r_0 … (rad², biased estimator of the demeaned/detrended pieces,
    lag 0 first) and ``expected_autocovariance`` what the fitted model predicts that
    estimator to be (its demeaning bias included); ``n_samples``, ``n_segments`` (gap-free
    pieces used), ``delta0``; ``allan`` an :class:`AllanResult` or None; ``iterations``
    of the Fisher scoring; ``max_line_ratio`` the largest ratio of periodogram to fitted
    spectrum (≈ ln N for pure noise). ``frequencies`` (Hz), ``periodogram`` and
    ``spectrum`` (rad²/Hz, one-sided; band-averaged) are for plots.
    """

    sigma_white: float
    sigma_white_stderr: float
    sigma_ar1: float
    sigma_ar1_stderr: float
    rho: float
    rho_stderr: float
    correlation: np.ndarray
    mean: float
    autocovariance: np.ndarray
    n_samples: int
    n_segments: int
    delta0: float
    allan: AllanResult | None
    iterations: int
    max_line_ratio: float
    frequencies: np.ndarray = field(repr=False)
    periodogram: np.ndarray = field(repr=False)
    spectrum: np.ndarray = field(repr=False)
    expected_autocovariance: np.ndarray | None = field(default=None, repr=False)
    terms: str = "white+ar1"
    notes: tuple = ()

    @property
    def correlation_time(self) -> float:
        """τ_c = −δ0/ln|ρ| (s): the decay time of |r_k| of the AR(1) term (for ρ < 0 the
        autocovariance also alternates in sign); 0 without an AR(1) term."""
        a = abs(self.rho)
        return -self.delta0 / math.log(a) if self.sigma_ar1 > 0 and 0 < a < 1 else 0.0

    def model_autocovariance(self, lags: int) -> np.ndarray:
        r = self.sigma_ar1**2 * self.rho ** np.arange(lags, dtype=float)
        r[0] += self.sigma_white**2
        return r

    def measured_autocovariance(self, lags: int | None = None) -> np.ndarray:
        """The measured autocovariance: the fitted model corrected by the data over ``lags``.

        r_k = m_k + (1 − k/L)·(ĉ_k − E_m[ĉ_k]) for k < L, r_k = m_k beyond, until the
        model's AR(1) tail falls below 1e-12 of the variance: m is the fitted white + AR(1)
        autocovariance, ĉ the sample autocovariance and E_m[ĉ] what the model predicts it
        to be (demeaning bias included). A Bartlett taper applied to the whole sample
        autocovariance biases the long lags low (by Σ(k/L)·r_k, 5 % of the spectrum at zero
        frequency for L = 20 correlation times) and so σ(α_H) low; tapering only the
        deviation from the model leaves no bias when the model holds and a small one when
        it misses a little, while the deviation still corrects the short and medium lags
        the model gets wrong. The result is checked positive definite (its spectrum on a
        fine grid); if the correction would break that, it is scaled down until it holds.
        Default L: 20 correlation times of the fitted AR(1) (at least 16, at most the lags
        computed).
        """
        if lags is None:
            lags = int(
                min(
                    max(math.ceil(20 * self.correlation_time / self.delta0), 16),
                    self.autocovariance.size,
                )
            )
        if not 2 <= lags <= self.autocovariance.size:
            raise ValueError(
                f"lags = {lags}: choose 2 … {self.autocovariance.size} (the lags "
                "computed from this record)"
            )
        s2, d2, a = self.sigma_white**2, self.sigma_ar1**2, abs(self.rho)
        tail = 1
        if d2 > 0 and 0 < a < 1:
            tail = int(math.ceil(math.log(_TAIL * (s2 + d2) / d2) / math.log(a))) + 1
        n_out = int(min(max(lags, tail), 1_000_000))
        model = self.model_autocovariance(n_out)
        expected = self.expected_autocovariance
        if expected is None:
            expected = model[:lags] if n_out >= lags else self.model_autocovariance(lags)
        dev = (self.autocovariance[:lags] - expected[:lags]) * (1.0 - np.arange(lags) / lags)
        for scale in (1.0, 0.5, 0.25, 0.125, 0.0):
            r = model.copy()
            r[:lags] += scale * dev
            if r[0] > 0 and _min_spectrum(r) > 1e-9 * r[0]:
                return r
        return model  # pragma: no cover - the model alone is positive definite

    def noise_model(self, kind: str = "ar1", lags: int | None = None) -> NoiseModel:
        """The fitted R: "ar1" → WhiteNoise(σ_AS) + AR1Noise(σ_d, ρ) (the terms fitted);
        "measured" → AutocovarianceNoise of :meth:`measured_autocovariance`."""
        if kind == "measured":
            return AutocovarianceNoise(self.measured_autocovariance(lags))
        if kind != "ar1":
            raise ValueError(f"kind = {kind!r}: choose 'ar1' or 'measured'")
        white = WhiteNoise(self.sigma_white)
        if self.sigma_ar1 > 0 and -1 < self.rho < 1:
            ar1 = AR1Noise(self.sigma_ar1, self.rho)
            return ar1 if self.sigma_white == 0 else white + ar1
        return white


def _min_spectrum(r):
    """Smallest value of Σ_k r_|k|·e^(ikω) on a grid 8× finer than the lags (a finite
    sequence is positive definite for every window length iff this is > 0)."""
    nfft = 1 << int(math.ceil(math.log2(8 * max(r.size, 8))))
    return float(np.min(2.0 * np.fft.rfft(r, nfft).real - r[0]))


def _segments(n, index):
    """Slices of gap-free runs of sample indices."""
    if index is None:
        return [slice(0, n)]
    idx = np.asarray(index, dtype=np.int64)
    if idx.shape != (n,):
        raise ValueError(f"index has shape {idx.shape}, but there are {n} angle samples")
    d = np.diff(idx)
    if np.any(d <= 0):
        raise ValueError("index: sample indices must be strictly increasing")
    cuts = np.flatnonzero(d != 1) + 1
    bounds = np.r_[0, cuts, n]
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def _spectrum_terms(cw, s2, d2, rho):
    """S(ω) = s2 + d2·(1 − ρ²)/|1 − ρe^(−iω)|² and its derivatives in (ln s2, ln d2,
    atanh ρ), for any −1 < ρ < 1; ``cw`` is cos ω."""
    den = 1.0 - 2.0 * rho * cw + rho * rho
    q = (1.0 - rho * rho) / den
    S = s2 + d2 * q
    dq = (-2.0 * rho * den - (1.0 - rho * rho) * (2.0 * rho - 2.0 * cw)) / (den * den)
    G = np.vstack([np.full_like(cw, s2), d2 * q, d2 * dq * (1.0 - rho * rho)])
    return S, G


def _periodograms(pieces, taper):
    """Per-piece periodograms I_k (k = 1 … (n−1)/2, E[I_k] ≈ S(ω_k)): ω, I, list of I."""
    ws, Is = [], []
    for v in pieces:
        nk = (v.size - 1) // 2
        if taper:
            h = np.hanning(v.size)
            X = np.fft.rfft(v * h)[1 : nk + 1]
            norm = float(h @ h)
        else:
            X = np.fft.rfft(v)[1 : nk + 1]
            norm = float(v.size)
        ws.append(2 * np.pi * np.arange(1, nk + 1) / v.size)
        Is.append((X.real**2 + X.imag**2) / norm)
    return np.concatenate(ws), np.concatenate(Is), Is


def _theta(s2, d2, rho):
    """(ln σ², ln σ_d², atanh ρ); a zero variance is −inf (a term fixed at zero)."""
    return np.array(
        [
            math.log(s2) if s2 > 0 else -math.inf,
            math.log(d2) if d2 > 0 else -math.inf,
            math.atanh(min(max(rho, -0.9995), 0.9995)),
        ]
    )


_RHO_GRID = (
    0.0,
    0.3,
    0.6,
    0.8,
    0.9,
    0.95,
    0.98,
    0.99,
    0.995,
    0.999,
    -0.3,
    -0.6,
    -0.8,
    -0.9,
    -0.95,
    -0.98,
    -0.99,
    -0.995,
    -0.999,
)


def _noise_starts(w, level, terms):
    """Starting points (ln σ², ln σ_d², atanh ρ) for ``terms``: over a ρ grid of both signs,
    σ², σ_d² by weighted linear least squares on the running-median spectrum level (robust
    to lines); the best start with ρ ≥ 0 and the best with ρ < 0 (the Whittle likelihood of
    white + AR(1) can have a local minimum on each side)."""
    floor = 1e-6 * float(np.mean(level))
    if terms == "white":
        return [_theta(float(np.mean(level)), 0.0, 0.0)]
    # the level is a running median over 101 bins: ≈ 20 000 of its bins carry its shape
    step = max(1, w.size // 20000)
    w, level = w[::step], level[::step]
    best = {}
    cw = np.cos(w)
    for rho in _RHO_GRID:
        q = (1.0 - rho * rho) / (1.0 - 2.0 * rho * cw + rho * rho)
        if terms == "ar1":
            d2 = max(float(np.mean(level / q)), floor)
            s2 = 0.0
        else:
            A = np.column_stack([np.ones_like(w), q]) / level[:, None]
            s2, d2 = np.maximum(np.linalg.lstsq(A, np.ones_like(w), rcond=None)[0], floor)
        S = s2 + d2 * q
        f = float(np.sum(np.log(S) + level / S))
        side = rho >= 0
        if side not in best or f < best[side][0]:
            best[side] = (f, s2, d2, rho)
    return [_theta(s2, d2, rho) for _, s2, d2, rho in best.values()]


def _fisher_scoring(objective, theta, per, free, floor=-math.inf):
    """Minimise the Whittle objective over the ``free`` parameters by Fisher scoring with
    step halving."""
    f, S, G = objective(theta)
    it = 0
    for it in range(1, 201):  # noqa: B007 - reported
        Gf = G[free]
        grad = Gf @ ((1.0 - per / S) / S)
        F = (Gf / S) @ (Gf / S).T
        step = np.linalg.solve(F + 1e-12 * np.trace(F) * np.eye(len(free)), -grad)
        step = np.clip(step, -2.0, 2.0)
        lam = 1.0
        while lam > 1e-6:
            cand = theta.copy()
            cand[free] += lam * step
            cand[2] = min(max(cand[2], -_RHO_BOUND), _RHO_BOUND)
            for i in (0, 1):
                if i in free:
                    cand[i] = max(cand[i], floor)
            fc, Sc, Gc = objective(cand)
            if fc <= f:
                break
            lam *= 0.5
        else:
            break
        # converged: the parameters stand still, or a full step no longer changes the
        # likelihood (a flat direction, e.g. a term the data do not hold going to zero)
        done = np.max(np.abs(cand[free] - theta[free])) < 1e-10 or (lam == 1.0 and f - fc < 1e-7)
        theta, f, S, G = cand, fc, Sc, Gc
        if done:
            break
    return theta, f, S, G, it


def _whittle_fit(w, per, level, terms, extra=()):
    """Whittle ML of white + AR(1) (or one term) from every start (and from the ``extra``
    ones: one-term solutions, the missing term set small): θ, f, S, G, iterations."""
    free = _FREE[terms]
    cw = np.cos(w)
    # A term that is not in the data drives its log-variance to −∞; stop it at 1e-10 of
    # the total (it is then negligible, and the scoring converges there).
    floor = math.log(1e-10 * float(np.mean(per)))

    def objective(th):
        s2, d2, rho = math.exp(th[0]), math.exp(th[1]), math.tanh(th[2])
        S, G = _spectrum_terms(cw, s2, d2, rho)
        return float(np.sum(np.log(S) + per / S)), S, G

    if terms == "white":
        theta = _theta(float(np.mean(per)), 0.0, 0.0)  # the ML is the mean periodogram
        return (theta, *objective(theta), 0)
    starts = list(_noise_starts(w, level, terms))
    for th in extra:
        th = np.array(th, dtype=float)
        th[:2] = np.where(np.isfinite(th[:2]), th[:2], math.log(1e-3 * float(np.mean(per))))
        starts.append(th)
    best = None
    for theta in starts:
        res = _fisher_scoring(objective, theta, per, free, floor)
        if best is None or res[1] < best[1]:
            best = res
    return best


def _fisher_covariance(S, G, free, inflation):
    """Covariance of the free parameters (ln σ², ln σ_d², atanh ρ) from the Fisher
    information; inf where it is singular."""
    Gf = G[free]
    F = (Gf / S) @ (Gf / S).T
    cov = np.full((3, 3), 0.0)
    try:
        if not np.all(np.isfinite(F)) or np.linalg.cond(F) > 1e15:
            raise np.linalg.LinAlgError
        sub = np.linalg.inv(F) * inflation
    except np.linalg.LinAlgError:
        sub = np.full((len(free), len(free)), np.inf)
    cov[np.ix_(free, free)] = sub
    return cov


def _expected_sample_acov(n, nlags, r, detrend):
    """n·E[ĉ_k], k < nlags, of the biased sample autocovariance of n samples of noise with
    autocovariance r (≥ n lags) after removing their mean (or mean and linear trend).

    With y = (I − QQᵀ)x (Q an orthonormal basis of the removed columns), U = RQ and
    G = QᵀU: E[Σ_i y_i y_(i+k)] = (n−k)·r_k − Σ_j [xc(Q_j, U_j) + xc(U_j, Q_j)](k)
    + Σ_jl G_jl·xc(Q_j, Q_l)(k), xc(a, b)(k) = Σ_i a_i b_(i+k), all by FFT.
    """
    k = np.arange(nlags)
    out = (n - k) * r[:nlags]
    tt = np.arange(n, dtype=float)
    X = np.ones((n, 1)) if detrend == "constant" else np.column_stack([np.ones(n), tt])
    Q, _ = np.linalg.qr(X)
    U = sla.matmul_toeplitz(r[:n], Q, check_finite=False).reshape(n, -1)
    G = Q.T @ U
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    FQ = np.fft.rfft(Q, nfft, axis=0)
    FU = np.fft.rfft(U, nfft, axis=0)
    p = Q.shape[1]
    for j in range(p):
        cross = np.conj(FQ[:, j]) * FU[:, j]
        out -= np.fft.irfft(cross + np.conj(cross), nfft)[:nlags]
        for m in range(p):
            out += G[j, m] * np.fft.irfft(np.conj(FQ[:, j]) * FQ[:, m], nfft)[:nlags]
    return out


_MIN_NOISE_SAMPLES = 2000
_MIN_SEGMENT = 256


def _separation(cov_t, theta):
    """Relative standard uncertainties of σ_AS and σ_d, and whether both are separated
    (σ ≥ 3 standard uncertainties, ρ not at the search bound)."""
    rel_w = 0.5 * math.sqrt(cov_t[0, 0]) if np.isfinite(cov_t[0, 0]) else math.inf
    rel_d = 0.5 * math.sqrt(cov_t[1, 1]) if np.isfinite(cov_t[1, 1]) else math.inf
    boundary = abs(theta[2]) >= _RHO_BOUND - 1e-6 or not np.all(np.isfinite(theta))
    ok = max(rel_w, rel_d) * _SEPARATION_Z <= 1.0 and not boundary
    return rel_w, rel_d, ok


def _inseparable_sentence(fit, n_used, delta0, lr):
    s2, d2, rho = math.exp(fit["theta"][0]), math.exp(fit["theta"][1]), math.tanh(fit["theta"][2])
    cov = fit["cov"]
    e_w = math.sqrt(s2) * fit["rel_w"]
    e_d = math.sqrt(d2) * fit["rel_d"]
    e_r = math.sqrt(cov[2, 2]) * (1 - rho * rho) if np.isfinite(cov[2, 2]) else math.inf
    c = (
        cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1])
        if np.all(np.isfinite(cov[:2, :2])) and cov[0, 0] * cov[1, 1] > 0
        else float("nan")
    )
    worst = max(fit["rel_w"], fit["rel_d"])
    longer = "record longer"
    if np.isfinite(worst) and not fit["boundary"]:
        longer = (
            f"record longer (the uncertainties fall as 1/√N: about "
            f"{n_used * (worst / 0.1) ** 2 * delta0:.3g} s would give both σ to 10 %)"
        )
    where = (
        f"the fit gives σ_AS = {math.sqrt(s2):.3g} ± {e_w:.2g} rad and σ_d = "
        f"{math.sqrt(d2):.3g} ± {e_d:.2g} rad, ρ = {rho:.6g} ± {e_r:.2g}"
    )
    if fit["boundary"]:
        where += " at the bound of the search (|ρ| → 1)"
    elif np.isfinite(c):
        where += (
            f"; the two variances correlate {c:+.3f}: the likelihood is flat along their trade-off"
        )
    if fit["boundary"]:
        span = n_used * delta0
        return (
            f"the record cannot pin down the AR(1) disturbance: {where}, i.e. a "
            f"correlation time far beyond the record ({span:.3g} s), so its variance "
            "cannot be told from its correlation nor from the white noise; record much "
            "longer than the correlation time, or remove a slow drift (detrend linear)"
        )
    text = f"the record cannot separate the white noise from the AR(1) disturbance: {where}"
    if lr is None:
        return text + f"; {longer}, or fit one term alone (terms 'white' or 'ar1')"
    return (
        text + f", and neither term alone explains the spectrum (likelihood ratio "
        f"{lr[0]:.3g} for white noise alone, {lr[1]:.3g} for AR(1) alone, limits "
        f"{_LR_LIMIT[2]} and {_LR_LIMIT[1]}); {longer}"
    )


def fit_noise(
    angle,
    delta0: float,
    *,
    index=None,
    detrend: str = "constant",
    max_lag: int | None = None,
    allan: bool = True,
    allow_lines: bool = False,
    terms: str = "auto",
    progress=None,
) -> NoiseResult:
    """White + AR(1) noise model of a static record (no swing, constant acceleration).

    ``angle`` samples (rad) every ``delta0`` s; ``index`` (optional) their integer sample
    indices — the record is then cut at the gaps and the gap-free pieces of at least 256
    samples are used. ``detrend`` "constant" (remove each piece's mean) or "linear" (also
    a slow drift). Gaussian ML for the spectrum S(ω) = σ_AS² + σ_d²(1 − ρ²)/|1 − ρe^(−iω)|²
    with −1 < ρ < 1 (Whittle's frequency-domain likelihood, Fisher scoring from the best
    start of each sign of ρ), uncertainties from the Fisher information. ``max_lag``: lags
    of the sample autocovariance kept (default min(N/4, 4096)). A spectral line far above
    the noise (a swing, a vibration) makes the record unusable unless ``allow_lines`` is
    True: its periodogram bins (±3) are then left out of the fit.

    ``terms``: "auto" fits white + AR(1); when the record cannot separate the two terms
    (σ_AS or σ_d within 3 standard uncertainties of zero, or ρ at ±1) but one term alone
    explains the spectrum (likelihood ratio below the χ² limit at p = 0.001), that term
    alone is fitted and ``notes`` says so; when neither does, ValueError says what cannot
    be separated and how long a record would. "white+ar1" refuses an inseparable record;
    "white" or "ar1" fit that term alone. Raises ValueError for records that are too
    short, swing, or saturate.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> res = fit_noise(1e-6 * rng.standard_normal(50000), 1e-3, allan=False)
    >>> res.terms, f"{res.sigma_white:.2e}"  # white noise alone explains this record
    ('white', '1.00e-06')
    """
    x = _as_record(angle)
    if not (np.isfinite(delta0) and delta0 > 0):
        raise ValueError(f"delta0 = {delta0!r}: the sample interval must be a number > 0 (s)")
    if detrend not in ("constant", "linear"):
        raise ValueError(f"detrend = {detrend!r}: choose 'constant' or 'linear'")
    if terms not in NOISE_TERMS:
        raise ValueError(f"terms = {terms!r}: choose one of {', '.join(NOISE_TERMS)}")
    segs = [s for s in _segments(x.size, index) if s.stop - s.start >= _MIN_SEGMENT]
    n_used = sum(s.stop - s.start for s in segs)
    if n_used < _MIN_NOISE_SAMPLES:
        raise ValueError(
            f"the record is too short for a noise fit: {n_used} usable samples "
            f"({n_used * delta0:.3g} s) in gap-free pieces of ≥ {_MIN_SEGMENT}; need at least "
            f"{_MIN_NOISE_SAMPLES}"
        )
    check_saturation(x)
    if progress:
        progress("noise: periodogram and autocovariance")
    pieces = []
    for s in segs:
        v = x[s]
        tt = np.arange(v.size, dtype=float)
        if detrend == "linear":
            v = v - np.polyval(np.polyfit(tt, v, 1), tt)
        else:
            v = v - v.mean()
        pieces.append(v)
    w, per, Is = _periodograms(pieces, taper=False)
    max_lag = int(min(n_used // 4, 4096) if max_lag is None else max_lag)
    acov = np.zeros(max_lag)
    for v in pieces:
        k = min(max_lag, v.size)
        acov[:k] += _acov(v, k) * v.size
    acov /= n_used
    keep = np.ones(w.size, dtype=bool)

    if progress:
        progress("noise: maximum-likelihood fit (Whittle)")
    # A swing or vibration shows as a line far above the local level of the periodogram
    # (its running median / ln 2 estimates the spectrum: I_k/S_k is ≈ Exp(1) for noise).
    level = np.concatenate(
        [ndimage.median_filter(i, size=min(101, i.size), mode="mirror") for i in Is]
    ) / math.log(2.0)
    ratio = per / np.maximum(level, 1e-300)
    limit = math.log(per.size) + 40.0
    lines = np.flatnonzero(ratio > limit)
    if lines.size and not allow_lines:
        k_line = int(lines[np.argmax(ratio[lines])])
        f_line = w[k_line] / (2 * np.pi * delta0)
        seg_n = pieces[
            int(np.searchsorted(np.cumsum([i.size for i in Is]), k_line, side="right"))
        ].size
        amp = 2.0 * math.sqrt(per[k_line] / seg_n)
        raise ValueError(
            f"not a static record: a spectral line at {f_line:.4g} Hz stands "
            f"{ratio[k_line]:.3g}× above the noise around it (a swing or vibration of about "
            f"{amp:.3g} rad); calibrate the noise from a record without swing (let the "
            "swing decay first), or allow lines to leave them out of the fit"
        )
    inflation = 1.0
    if lines.size:
        # Hann-tapered periodogram: leakage falls to −31.5 dB at 2.5 bins and 18 dB per
        # octave beyond, so each line is left out down to 1 % of the noise within a few
        # bins. The taper costs efficiency: variances grow by Σh⁴·N/(Σh²)² ≈ 1.94.
        w, per, Is = _periodograms(pieces, taper=True)
        level = np.concatenate(
            [ndimage.median_filter(i, size=min(101, i.size), mode="mirror") for i in Is]
        )
        ratio = per / np.maximum(level / math.log(2.0), 1e-300)
        inflation = 35.0 / 18.0
        for k in np.flatnonzero(ratio > math.log(per.size) + 20.0):
            half = int(math.ceil(2.5 * (100.0 * ratio[k] / 1400.0) ** (1 / 6))) + 2
            keep[max(k - half, 0) : k + half + 1] = False
        level = level / math.log(2.0)
    if np.count_nonzero(keep) < 0.5 * keep.size:
        raise ValueError(
            "the record's spectrum is dominated by lines (swing, vibration): "
            "too little of it is noise to fit a noise model"
        )

    def fit(kind, extra=()):
        theta, f, S, G, it = _whittle_fit(w[keep], per[keep], level[keep], kind, extra)
        cov = _fisher_covariance(S, G, _FREE[kind], inflation)
        return dict(kind=kind, theta=theta, f=f, S=S, G=G, it=it, cov=cov)

    notes = []
    if terms == "auto":
        # Both one-term models are nested in white + AR(1): the likelihood ratio says
        # whether each term is needed at all; only when both are does the split matter.
        fits = {k: fit(k) for k in ("white", "ar1")}
        full = fit("white+ar1", [fits["white"]["theta"], fits["ar1"]["theta"]])
        lr = {k: max(2.0 * (r["f"] - full["f"]) / inflation, 0.0) for k, r in fits.items()}
        s2f, d2f = math.exp(full["theta"][0]), math.exp(full["theta"][1])
        rel_w, rel_d, _ = _separation(full["cov"], full["theta"])
        if lr["white"] < _LR_LIMIT[2]:
            chosen = fits["white"]
            notes.append(
                f"the record shows no AR(1) disturbance beside the white noise (white + "
                f"AR(1) fit: σ_d = {math.sqrt(d2f):.3g} ± {math.sqrt(d2f) * rel_d:.2g} rad, "
                f"ρ = {math.tanh(full['theta'][2]):.4g}): white noise alone explains the "
                f"spectrum (likelihood ratio {lr['white']:.3g} < {_LR_LIMIT[2]}), so σ_d = 0 "
                "is used"
            )
        elif lr["ar1"] < _LR_LIMIT[1]:
            chosen = fits["ar1"]
            notes.append(
                f"the record shows no white noise beside the AR(1) disturbance (white + "
                f"AR(1) fit: σ_AS = {math.sqrt(s2f):.3g} ± {math.sqrt(s2f) * rel_w:.2g} rad): "
                f"AR(1) alone explains the spectrum (likelihood ratio {lr['ar1']:.3g} < "
                f"{_LR_LIMIT[1]}), so σ_AS = 0 is used"
            )
        else:
            chosen = full
            lr_text = (lr["white"], lr["ar1"])
    else:
        chosen = fit(terms)
        lr_text = None
    if chosen["kind"] == "white+ar1":
        rel_w, rel_d, ok = _separation(chosen["cov"], chosen["theta"])
        chosen.update(
            rel_w=rel_w, rel_d=rel_d, boundary=abs(chosen["theta"][2]) >= _RHO_BOUND - 1e-6
        )
        if not ok:
            raise ValueError(_inseparable_sentence(chosen, n_used, delta0, lr_text))
        cov_t = chosen["cov"]
        c = cov_t[0, 1] / math.sqrt(cov_t[0, 0] * cov_t[1, 1])
        if abs(c) > _LOOSE_CORRELATION or max(rel_w, rel_d) > _LOOSE_RELATIVE:
            worst = max(rel_w, rel_d)
            notes.append(
                f"the record separates the white noise from the AR(1) disturbance only "
                f"loosely: σ_AS is known to {rel_w:.1%} and σ_d to {rel_d:.1%}, their "
                f"variances correlate {c:+.3f} (the likelihood is nearly flat along their "
                f"trade-off; the fitted spectrum, and so R, is still well determined); a "
                f"record about {n_used * (worst / 0.03) ** 2 * delta0:.3g} s long would give "
                "both σ to 3 %"
            )
    theta, it, cov_t = chosen["theta"], chosen["it"], chosen["cov"]
    s2, d2, rho = math.exp(theta[0]), math.exp(theta[1]), math.tanh(theta[2])
    if chosen["kind"] == "white":
        rho = 0.0
    S = _spectrum_terms(np.cos(w), s2, d2, rho)[0]
    max_ratio = float(np.max((per / S)[keep]))
    # standard uncertainties of (σ_AS, σ_d, ρ) from those of (ln σ², ln σ_d², atanh ρ);
    # a fixed term has 0, a singular direction inf
    scale = np.array([0.5 * math.sqrt(s2), 0.5 * math.sqrt(d2), 1.0 - rho * rho])
    sd_t = np.sqrt(np.maximum(np.diag(cov_t), 0.0))
    free = _FREE[chosen["kind"]]
    err = np.zeros(3)
    err[free] = scale[free] * sd_t[free]
    corr = np.eye(3)
    if np.all(np.isfinite(sd_t[free])) and np.all(sd_t[free] > 0):
        sub = cov_t[np.ix_(free, free)] / np.outer(sd_t[free], sd_t[free])
        corr[np.ix_(free, free)] = sub
    # what the fitted model predicts the sample autocovariance to be (demeaning included)
    r_model = np.zeros(max(v.size for v in pieces))
    r_model[:] = d2 * rho ** np.arange(r_model.size, dtype=float)
    r_model[0] += s2
    expected = np.zeros(max_lag)
    for v in pieces:
        k = min(max_lag, v.size)
        expected[:k] += _expected_sample_acov(v.size, k, r_model, detrend)
    expected /= n_used
    allan_res = None
    if allan:
        if progress:
            progress("noise: Allan deviation")
        longest = max(pieces, key=lambda v: v.size)
        tc = -delta0 / math.log(rho) if d2 > 0 and 0 < rho < 1 else None
        allan_res = allan_deviation(longest, delta0, correlation_time=tc)
    # band-averaged periodogram for plots (one-sided PSD, rad²/Hz)
    order = np.argsort(w)
    nb = min(200, w.size)
    edges = np.unique(np.rint(np.logspace(0, math.log10(w.size), nb + 1)).astype(int)) - 1
    fw, pw, sw = [], [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        sel = order[a : max(b, a + 1)]
        fw.append(np.mean(w[sel]))
        pw.append(np.mean(per[sel]))
        sw.append(np.mean(S[sel]))
    return NoiseResult(
        sigma_white=math.sqrt(s2),
        sigma_white_stderr=float(err[0]),
        sigma_ar1=math.sqrt(d2),
        sigma_ar1_stderr=float(err[1]),
        rho=rho,
        rho_stderr=float(err[2]),
        correlation=corr,
        mean=float(np.mean(x)),
        autocovariance=acov,
        n_samples=int(n_used),
        n_segments=len(pieces),
        delta0=float(delta0),
        allan=allan_res,
        iterations=it,
        max_line_ratio=max_ratio,
        frequencies=np.array(fw) / (2 * np.pi * delta0),
        periodogram=2.0 * delta0 * np.array(pw),
        spectrum=2.0 * delta0 * np.array(sw),
        expected_autocovariance=expected,
        terms=chosen["kind"],
        notes=tuple(notes),
    )
