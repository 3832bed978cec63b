"""Design matrix H of the linear motion model (eq. 2), with optional nuisance columns.

Sample i of a window (i = 1..K) sits at local time t_i = i·δ0. Columns, in order:

* the state Z = (α_H, α_C, α_S): ``1``, ``sin(ω t)``, ``cos(ω t)``  (basis="linear"), or
  ``1``, ``e^(−ξωt) sin(ω_d t)``, ``e^(−ξωt) cos(ω_d t)``, ω_d = ω√(1−ξ²)  (basis="damped");
* for each known disturbance frequency f in ``nuisance_hz``: ``sin(2πf t)``, ``cos(2πf t)``;
* with ``drift=True``: ``t − t_mid`` (centred, so α_H is the level at the window centre);
* with ``robust=True``: ``τ·s(t)``, ``τ·c(t)`` with τ = (t − t_mid)/T0 and s, c the state's
  sinusoid columns. They are the derivatives of the swing with respect to ω and ξ, so
  first-order errors in the a-priori ω and ξ (and the slow frequency drift of a
  nonlinear swing) are absorbed instead of leaking into α_H.

Every column family is closed under a time shift (a shifted sinusoid is a combination of
sin and cos, a shifted damped sinusoid a scaled one, a shifted line a line plus a
constant), which is what makes one weight vector serve every sliding window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Design", "BASES"]

BASES = ("linear", "damped")


@dataclass(frozen=True)
class Family:
    """One shift-invariant column family: a constant, a (damped) sinusoid pair, or a line.

    ``kind`` is "const", "exp" (complex exponent ``lam`` per sample: columns are
    Im(z^i), Re(z^i) with z = e^lam), "texp" (Im, Re of τ_i·z^i, τ_i = (i − c0)/K,
    c0 = (K+1)/2: closed under shifts together with the "exp" family of the same lam)
    or "line". ``columns`` are indices into H.
    """

    kind: str
    columns: tuple[int, ...]
    lam: complex = 0j


@dataclass(frozen=True)
class Design:
    omega: float
    delta0: float
    window: int
    xi: float = 0.0
    basis: str = "linear"
    nuisance_hz: tuple[float, ...] = ()
    drift: bool = False
    robust: bool = False

    @property
    def omega_d(self) -> float:
        """Frequency of the state's sinusoid columns: ω, or ω√(1−ξ²) for the damped basis."""
        if self.basis == "damped":
            return self.omega * np.sqrt(1.0 - self.xi**2)
        return self.omega

    @property
    def decay(self) -> float:
        """Decay rate of the state's sinusoid columns (1/s): ξω for the damped basis, else 0."""
        return self.xi * self.omega if self.basis == "damped" else 0.0

    @property
    def time(self) -> np.ndarray:
        """Local times t_i = i·δ0, i = 1..K."""
        return np.arange(1, self.window + 1) * self.delta0

    def families(self) -> tuple[Family, ...]:
        fams = [
            Family("const", (0,)),
            Family("exp", (1, 2), complex(-self.decay * self.delta0, self.omega_d * self.delta0)),
        ]
        col = 3
        for f in self.nuisance_hz:
            fams.append(Family("exp", (col, col + 1), complex(0.0, 2 * np.pi * f * self.delta0)))
            col += 2
        if self.drift:
            fams.append(Family("line", (col,)))
            col += 1
        if self.robust:
            fams.append(Family("texp", (col, col + 1), fams[1].lam))
        return tuple(fams)

    @property
    def n_columns(self) -> int:
        return 3 + 2 * len(self.nuisance_hz) + int(self.drift) + 2 * int(self.robust)

    def matrix(self) -> np.ndarray:
        """H, shape (K, p)."""
        i = np.arange(1, self.window + 1, dtype=float)
        H = np.empty((self.window, self.n_columns))
        for fam in self.families():
            if fam.kind == "const":
                H[:, fam.columns[0]] = 1.0
            elif fam.kind in ("exp", "texp"):
                z = np.exp(fam.lam * i)
                if fam.kind == "texp":
                    z = z * (i - (self.window + 1) / 2.0) / self.window
                H[:, fam.columns[0]] = z.imag
                H[:, fam.columns[1]] = z.real
            else:  # line, centred on the window
                H[:, fam.columns[0]] = (i - (self.window + 1) / 2.0) * self.delta0
        return H
