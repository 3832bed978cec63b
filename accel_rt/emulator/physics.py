"""Ground-truth physics in blocks: the nonlinear damped pendulum with a moving equilibrium.

The sensing element's total angle θ = α_H(t) + α_v(t) obeys eq. (1) for the swing about
the equilibrium α_H(t) = a(t)/K_α::

    α_v'' + 2ξω·α_v' + ω²·sin(α_v) = −α_H''(t)
    ⇔  θ'' + 2ξω·(θ' − α_H'(t)) + ω²·sin(θ − α_H(t)) = 0

so θ (and θ') stay continuous when the acceleration steps: a step Δa moves the equilibrium
by Δa/K_α and starts a swing of that amplitude about it; a ramp drags the equilibrium and
excites the swing at its corners. A kick adds Δθ' = ±ω·A_kick (a swing of about A_kick
from rest). Between discontinuities (steps, ramp corners, kicks) the state is integrated
with DOP853 (rtol 1e-11) and its dense output is evaluated at the sample times, so a whole
block of samples costs a few solver calls, not one Python step per sample.

Noise is generated per block with its state carried over (AR(1) continues seamlessly);
everything is seeded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.signal import lfilter

from .. import sim
from .scenario import Scenario

__all__ = ["PhysicsBlock", "Physics"]


@dataclass
class PhysicsBlock:
    """Truth and measured angle for consecutive sample slots ``slot0 … slot0+n−1``."""

    slot0: int
    t: np.ndarray  # true time of each sample, s (device clock error included)
    alpha_h: np.ndarray  # equilibrium a/K_α, rad
    acceleration: np.ndarray  # true a, m/s²
    swing: np.ndarray  # α_v = θ − α_H, rad
    angle: np.ndarray  # θ + sensor noise + disturbances, rad (before quantization)


class _Profile:
    """a(t) from the scenario: base value, steps, ramps and an optional recorded table."""

    def __init__(self, scenario: Scenario) -> None:
        p = scenario.profile
        self.value = p.value
        self.steps = tuple(sorted(p.steps))
        self.ramps = tuple(p.ramps)
        self.table = None
        if p.table is not None:
            t, a = p.table
            self.table = (np.asarray(t, float), np.asarray(a, float))
            self._slope_table = np.diff(self.table[1]) / np.diff(self.table[0])

    def breakpoints(self) -> list[float]:
        """Times where a(t) or a'(t) is discontinuous (recorded tables excepted)."""
        out = [t for t, _ in self.steps]
        for ta, tb, _ in self.ramps:
            out += [ta, tb]
        return sorted(set(out))

    def value_at(self, t):
        t = np.asarray(t, dtype=float)
        a = sim.acceleration_profile(t, "mixed", self.value, self.steps, self.ramps)
        if self.table is not None:
            a = a + np.interp(t, *self.table)
        return a

    def slope_at(self, t: float) -> float:
        s = 0.0
        for ta, tb, da in self.ramps:
            if ta <= t < tb:
                s += da / (tb - ta)
        if self.table is not None:
            tt = self.table[0]
            k = int(np.searchsorted(tt, t, side="right")) - 1
            if 0 <= k < len(tt) - 1:
                s += self._slope_table[k]
        return s


class Physics:
    """Generates the sensor's samples in blocks, slot by slot, from a scenario.

    Slot ``k`` is taken at true time ``k·δ0_true`` with ``δ0_true = δ0 / (1 + ppm·1e-6)``
    (a device clock that runs fast by ``clock_ppm`` samples faster than nominal). The
    physical world does not care about reboots or lost frames: slots are contiguous.
    """

    def __init__(self, scenario: Scenario, rng: np.random.Generator | None = None) -> None:
        cfg = scenario.config
        inst = cfg.instrument
        self.scenario = scenario
        self.omega = inst.omega
        self.xi = inst.xi
        self.k_alpha = inst.k_alpha
        self.delta0_true = inst.delta0 / (1.0 + scenario.device.clock_ppm * 1e-6)
        self.rng = rng if rng is not None else np.random.default_rng(scenario.seed)
        self.profile = _Profile(scenario)
        nz = scenario.noise
        self.sigma_white, self.sigma_ar1, self.rho = nz.sigma_white, nz.sigma_ar1, nz.rho
        self.harmonics = nz.harmonics
        self._ar1_last: float | None = None
        # one stream per noise term: the samples do not depend on the block sizes
        self._rng_white = np.random.default_rng([scenario.seed, 10])
        self._rng_ar1 = np.random.default_rng([scenario.seed, 11])
        # Static events (breakpoints, scheduled kicks) and lazily drawn random kicks;
        # kicks carry Δθ'.
        events: list[tuple[float, str, float]] = [
            (t, "break", 0.0) for t in self.profile.breakpoints()
        ]
        sw = scenario.swing
        for t_k, amp_deg in sw.kicks:
            events.append((t_k, "kick", self.omega * math.radians(amp_deg)))
        events.sort()
        self.events = events
        self._kick_rate = sw.kick_rate
        self._kick_max = math.radians(sw.kick_max_deg)
        self._kick_rng = np.random.default_rng([scenario.seed, 2])
        self._random_kick = self._draw_kick(0.0)
        self.kicks: list[tuple[float, float]] = []  # (t, ±amplitude rad) as applied
        self._next_event = 0
        # Initial state: the swing of amplitude A and phase φ about α_H(0).
        v0, dv0 = sim.swing_state(math.radians(sw.amplitude_deg), sw.phase, self.omega)
        ah0 = float(self.profile.value_at(0.0)) / self.k_alpha
        self._t = 0.0
        self._y = np.array([ah0 + v0, self.profile.slope_at(0.0) / self.k_alpha + dv0])
        self._slot = 0
        self.solver_calls = 0

    def _draw_kick(self, after: float):
        if self._kick_rate <= 0:
            return None
        t = after + self._kick_rng.exponential(1.0 / self._kick_rate)
        amp = self._kick_rng.uniform(0.0, self._kick_max)
        sign = 1.0 if self._kick_rng.random() < 0.5 else -1.0
        return (t, "kick", sign * self.omega * amp)

    def _peek_event(self):
        ev = self.events[self._next_event] if self._next_event < len(self.events) else None
        rk = self._random_kick
        if rk is not None and (ev is None or rk[0] < ev[0]):
            return rk, True
        return ev, False

    # -- dynamics ----------------------------------------------------------------------
    def _segment_rhs(self, t0: float):
        """RHS valid from t0 up to the next breakpoint (α_H linear there unless a table)."""
        w, two_xw, k = self.omega, 2.0 * self.xi * self.omega, self.k_alpha
        w2 = w * w
        sin = math.sin
        if self.profile.table is None:
            ah0 = float(self.profile.value_at(t0)) / k
            dah = self.profile.slope_at(t0) / k

            def rhs(t, y):
                return (y[1], -two_xw * (y[1] - dah) - w2 * sin(y[0] - ah0 - dah * (t - t0)))
        else:
            prof = self.profile

            def rhs(t, y):
                ah = float(prof.value_at(t)) / k
                return (y[1], -two_xw * (y[1] - prof.slope_at(t) / k) - w2 * sin(y[0] - ah))

        return rhs

    def _integrate(self, t_end: float, t_eval: np.ndarray) -> np.ndarray:
        """Advance the state from self._t to t_end, returning θ at t_eval (within range)."""
        if t_end <= self._t:
            return np.full(t_eval.shape, self._y[0]) if t_eval.size else t_eval
        self.solver_calls += 1
        sol = solve_ivp(
            self._segment_rhs(self._t),
            (self._t, t_end),
            self._y,
            method="DOP853",
            rtol=1e-11,
            atol=1e-14,
            dense_output=True,
        )
        if not sol.success:  # pragma: no cover
            raise RuntimeError(f"pendulum integration failed: {sol.message}")
        self._t = t_end
        self._y = sol.y[:, -1].copy()
        return sol.sol(t_eval)[0] if t_eval.size else t_eval

    def _theta(self, t: np.ndarray) -> np.ndarray:
        """θ at increasing times t (all ≥ the current state time), crossing events."""
        out = np.empty_like(t)
        lo = 0
        n = t.size
        while lo < n:
            ev, is_random = self._peek_event()
            ev_t = ev[0] if ev is not None else math.inf
            # samples strictly before the next event belong to this segment
            hi = lo + int(np.searchsorted(t[lo:], ev_t, side="left"))
            if hi > lo:
                out[lo:hi] = self._integrate(float(t[hi - 1]), t[lo:hi])
            if hi >= n:
                break
            # reach the event, apply it, continue
            self._integrate(ev_t, t[:0])
            _, kind, value = ev
            if is_random:
                self._random_kick = self._draw_kick(ev_t)
            else:
                self._next_event += 1
            if kind == "kick":
                self._y[1] += value
                self.kicks.append((ev_t, value / self.omega))
            lo = hi
        return out

    # -- noise -------------------------------------------------------------------------
    def _noise(self, t: np.ndarray) -> np.ndarray:
        n = t.size
        out = np.zeros(n)
        if self.sigma_white:
            out += self.sigma_white * self._rng_white.standard_normal(n)
        if self.sigma_ar1:
            rho, s = self.rho, self.sigma_ar1
            if self._ar1_last is None:  # x[-1] drawn from the stationary law
                self._ar1_last = s * self._rng_ar1.standard_normal()
            e = self._rng_ar1.standard_normal(n) * s * math.sqrt(1.0 - rho * rho)
            ar, _ = lfilter([1.0], [1.0, -rho], e, zi=[rho * self._ar1_last])
            self._ar1_last = float(ar[-1])
            out += ar
        if self.harmonics:
            out += sim.harmonics(t, self.harmonics)
        return out

    # -- blocks ------------------------------------------------------------------------
    def block(self, n: int) -> PhysicsBlock:
        """The next ``n`` sample slots."""
        slot0 = self._slot
        t = (slot0 + np.arange(n)) * self.delta0_true
        theta = self._theta(t)
        accel = self.profile.value_at(t)
        alpha_h = accel / self.k_alpha
        self._slot += n
        return PhysicsBlock(slot0, t, alpha_h, accel, theta - alpha_h, theta + self._noise(t))
