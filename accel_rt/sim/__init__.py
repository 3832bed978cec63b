"""Ground-truth physics for tests, benchmarks and the device emulator (METHOD.md §6).

Independent of ``accel_rt.estimation`` on purpose: the truth must not share code with what
it checks.

* :func:`swing` — the variable part α_v(t) of eq. (1): the exact Jacobi-elliptic solution
  for ξ = 0, DOP853 (rtol 1e-12) for ξ > 0.
* :func:`acceleration_profile` — a(t) from constant / steps / ramps.
* :func:`white_noise`, :func:`ar1_noise`, :func:`harmonics`, :func:`quantize`.
* :func:`simulate` — the measured angle α*_i = α_H(t_i) + α_v(t_i) + δ_i with its truth.

A swing "of amplitude A and phase φ" at t = 0 is the undamped nonlinear trajectory with
peak angle A that passes through the phase φ of A·sin(ω0 t + φ) at t = 0 (ω0 its own,
amplitude-dependent frequency); with damping, the same initial state is integrated with
eq. (1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.signal import lfilter
from scipy.special import ellipj, ellipk

__all__ = [
    "nonlinear_frequency",
    "swing_state",
    "swing",
    "acceleration_profile",
    "white_noise",
    "ar1_noise",
    "harmonics",
    "quantize",
    "Record",
    "simulate",
]


def nonlinear_frequency(amplitude: float, omega: float) -> float:
    """Exact frequency of the undamped pendulum of peak angle A: ω·π / (2·K(sin²(A/2)))."""
    m = np.sin(amplitude / 2.0) ** 2
    return omega * np.pi / (2.0 * ellipk(m))


def _exact_undamped(t, amplitude, omega):
    """θ(t) released from rest at θ(0) = A: 2·arcsin(k·sn(K(m) − ωt | m)), and θ'(t)."""
    k = np.sin(amplitude / 2.0)
    m = k * k
    Km = ellipk(m)
    sn, cn, dn, _ = ellipj(Km - omega * np.asarray(t, dtype=float), m)
    theta = 2.0 * np.arcsin(k * sn)
    # dθ/dt = −2kω·cn (from d/du arcsin(k sn u) = k cn dn / √(1 − k² sn²) = k cn).
    dtheta = -2.0 * k * omega * cn
    return theta, dtheta


def swing_state(amplitude: float, phase: float, omega: float) -> tuple[float, float]:
    """(α_v, α_v') at t = 0 of the undamped swing of peak A at phase φ (see :func:`swing`)."""
    if amplitude == 0:
        return 0.0, 0.0
    w0 = nonlinear_frequency(abs(amplitude), omega)
    th, v = _exact_undamped(np.array([(phase - np.pi / 2.0) / w0]), amplitude, omega)
    return float(th[0]), float(v[0])


def swing(
    t, amplitude: float, phase: float, omega: float, xi: float = 0.0, rtol: float = 1e-12
) -> np.ndarray:
    """α_v(t) of eq. (1) for amplitude A (rad), phase φ (rad) at t = 0, ω (rad/s), ξ."""
    t = np.asarray(t, dtype=float)
    if amplitude == 0:
        return np.zeros_like(t)
    w0 = nonlinear_frequency(abs(amplitude), omega)
    # θ_rest(τ) starts at its peak, i.e. at phase π/2 of A sin(ω0 τ + π/2); shift it.
    shift = (phase - np.pi / 2.0) / w0
    if xi == 0:
        return _exact_undamped(t + shift, amplitude, omega)[0]
    th0, v0 = swing_state(amplitude, phase, omega)
    t0 = min(0.0, float(t.min()))
    if t0 < 0:
        raise ValueError("swing with damping needs t ≥ 0 (initial state is set at t = 0)")

    def rhs(_, y):
        return [y[1], -2.0 * xi * omega * y[1] - omega * omega * np.sin(y[0])]

    order = np.argsort(t)
    sol = solve_ivp(
        rhs,
        (0.0, float(t.max())),
        [th0, v0],
        method="DOP853",
        t_eval=t[order],
        rtol=rtol,
        atol=1e-16,
    )
    if not sol.success:  # pragma: no cover
        raise RuntimeError(f"pendulum integration failed: {sol.message}")
    out = np.empty_like(t)
    out[order] = sol.y[0]
    return out


def acceleration_profile(
    t,
    kind: str = "constant",
    value: float = 0.0,
    steps: tuple[tuple[float, float], ...] = (),
    ramps: tuple[tuple[float, float, float], ...] = (),
) -> np.ndarray:
    """Acceleration a(t): ``value`` plus steps (t_k, Δa) and ramps (t_start, t_end, Δa)."""
    t = np.asarray(t, dtype=float)
    a = np.full_like(t, float(value))
    if kind not in ("constant", "steps", "ramps", "mixed"):
        raise ValueError(f"kind = {kind!r}: choose constant, steps, ramps or mixed")
    for t_k, da in steps:
        a += np.where(t >= t_k, da, 0.0)
    for t_a, t_b, da in ramps:
        a += da * np.clip((t - t_a) / (t_b - t_a), 0.0, 1.0)
    return a


def white_noise(n: int, sigma: float, rng: np.random.Generator) -> np.ndarray:
    return sigma * rng.standard_normal(n)


def ar1_noise(n: int, sigma: float, rho: float, rng: np.random.Generator) -> np.ndarray:
    """Stationary Gauss–Markov sequence with covariance σ²ρ^|i−j| (started in steady state)."""
    e = rng.standard_normal(n) * sigma * np.sqrt(1.0 - rho * rho)
    e[0] = sigma * rng.standard_normal()
    return lfilter([1.0], [1.0, -rho], e)


def harmonics(t, components=()) -> np.ndarray:
    """Σ a_k·sin(2π f_k t + φ_k) for components (f_k, a_k, φ_k)."""
    t = np.asarray(t, dtype=float)
    out = np.zeros_like(t)
    for f, a, p in components:
        out += a * np.sin(2 * np.pi * f * t + p)
    return out


def quantize(x, lsb: float) -> np.ndarray:
    """Round to the angle sensor's least significant bit."""
    return np.round(np.asarray(x) / lsb) * lsb


@dataclass
class Record:
    """A simulated angle record and its truth (all arrays of length n)."""

    t: np.ndarray
    angle: np.ndarray  # α*_i, what the angle sensor reports
    alpha_h: np.ndarray  # true α_H(t_i) = a(t_i)/K_α
    alpha_v: np.ndarray  # true swing
    acceleration: np.ndarray  # true a(t_i)
    noise: np.ndarray  # δ_i (sensor noise + disturbances)
    params: dict = field(default_factory=dict)


def simulate(
    n: int,
    delta0: float,
    omega: float,
    *,
    amplitude: float = 0.0,
    phase: float = 0.0,
    xi: float = 0.0,
    acceleration: float | np.ndarray = 0.0,
    k_alpha: float = 1.0,
    sigma_white: float = 0.0,
    sigma_ar1: float = 0.0,
    rho: float = 0.0,
    harmonic=(),
    lsb: float | None = None,
    seed: int = 0,
    t0: float | None = None,
) -> Record:
    """Samples i = 1..n at t_i = i·δ0 (t0 overrides the first time); seeded."""
    rng = np.random.default_rng(seed)
    t = (np.arange(n) + 1.0) * delta0 if t0 is None else t0 + np.arange(n) * delta0
    a = np.broadcast_to(np.asarray(acceleration, dtype=float), t.shape).copy()
    alpha_h = a / k_alpha
    alpha_v = swing(t, amplitude, phase, omega, xi)
    noise = np.zeros(n)
    if sigma_white:
        noise += white_noise(n, sigma_white, rng)
    if sigma_ar1:
        noise += ar1_noise(n, sigma_ar1, rho, rng)
    noise += harmonics(t, harmonic)
    angle = alpha_h + alpha_v + noise
    if lsb:
        angle = quantize(angle, lsb)
    return Record(
        t,
        angle,
        alpha_h,
        alpha_v,
        a,
        noise,
        dict(
            delta0=delta0,
            omega=omega,
            amplitude=amplitude,
            phase=phase,
            xi=xi,
            k_alpha=k_alpha,
            seed=seed,
        ),
    )
