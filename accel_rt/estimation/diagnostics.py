"""Can this window's design be trusted? Checks run once, when an estimator is built.

``check_design`` — does the window separate its model columns in double precision?

* κ = cond(S·B·S), B = HᵀR⁻¹H, S = diag(B)^(−1/2): the condition number after Jacobi
  column scaling, which is within a factor √p of the best any column scaling can reach
  (van der Sluis), so it measures the design, not the units of its columns.
* η = max |D̂Ĥ − I|, the columns of H scaled to a peak of 1 (Ĥ = H·diag(1/peak),
  D̂ = diag(peak)·D): entry (j, k) is the fraction of a component's peak that the
  weights hand to state j instead of k. DH = I holds exactly in exact arithmetic (it is
  what makes d_H annihilate the swing); what is left is rounding, ≈ ε·κ (ε = 2.2e-16).

Thresholds, from that arithmetic and the accuracy the project promises (≤ 1e-8 rad on α̂_H
with the refined compensation, docs/ACCURACY.md):

* **refuse** when η > ``IDENTITY_ERROR_LIMIT`` = 1e-6. A 2.5° (0.044 rad) swing then leaks
  up to 4.4e-8 rad into α̂_H, four times the whole accuracy budget, and the level column
  itself is off by a relative 1e-6 (1 µg of acceleration) — before any noise. Healthy
  designs sit at η ≈ 1e-15 to 1e-13; the degenerate design of issue 14 (K = 7,
  f·δ0 = 0.005, robust) at 1.7e-3.
* **warn** (``AccuracyWarning``) when κ > ``CONDITION_LIMIT`` = 1e10 but η passes: ε·κ
  ≈ 2e-6, so rounding alone may carry η past the refusal level on other data, another
  BLAS or after a change of R, and every float of the weights has lost ten of its sixteen
  digits. Healthy designs have κ ≤ 1e4 (K = 2000, default instrument: κ ≈ 1.2).

The reason names the columns that are nearly dependent (the eigenvector of the smallest
eigenvalue of S·B·S) and what would change it: a longer window (the smallest K that passes
is searched for), dropping ``robust``/``drift``/a nuisance frequency, or a faster sampling
rate when the swing is near the Nyquist frequency.

``check_compensation`` — warns where ``compensation="paper"`` is measured to be worse than
no compensation at all (``tools/bench_paper_boundary.py``): with the damped basis, eq. (17)'s
frequency-drift term −(A³/16)·ωt·cos θ is projected through weights that no longer
annihilate t·cos ωt, and with ``robust=True`` the true drift is already absorbed, so the
term is pure error. The bench (2° swing, f ∈ {2, 5, 10} Hz, K ∈ {500 … 3210}) finds
paper ≥ none from ξωT0 = 0.0775 (robust off) and ξωT0 = 0.00233 (robust on): the limits
``PAPER_DAMPED_LIMIT`` sit just below them (beyond, paper is 1.2× none from ξωT0 = 0.155 /
0.00377 and up to 33× / 82× at ξ = 0.05). With the linear basis paper is never more than
14 % worse than none (largest ratio 1.14, 1.01 without robust: both are dominated by the
decay neither models), so it is not warned about.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .design import Design
from .noise import AR1Noise, WhiteNoise

__all__ = [
    "AccuracyWarning",
    "DesignReport",
    "check_design",
    "check_compensation",
    "IDENTITY_ERROR_LIMIT",
    "CONDITION_LIMIT",
    "PAPER_DAMPED_LIMIT",
]

#: refuse a design whose max |D̂Ĥ − I| (columns scaled to peak 1) exceeds this
IDENTITY_ERROR_LIMIT = 1e-6
#: warn when the Jacobi-scaled condition number of HᵀR⁻¹H exceeds this
CONDITION_LIMIT = 1e10
#: ξωT0 from which compensation="paper" with the damped basis is warned about, keyed by
#: ``robust`` (just below the smallest crossing tools/bench_paper_boundary.py measures)
PAPER_DAMPED_LIMIT = {False: 0.07, True: 0.002}
# The smallest window that passes is searched for up to this multiple of the one given,
# and never past _LONGEST_WINDOW samples (each try is one O(K·p) structured solve).
_LONGEST_SUGGESTION = 1 << 12
_LONGEST_WINDOW = 1 << 19
# A column belongs to the near-null direction when its share is at least this.
_PARTICIPATION = 0.2


class AccuracyWarning(UserWarning):
    """The estimator runs, but its numbers are known to be less accurate than they look."""


@dataclass(frozen=True)
class DesignReport:
    """``condition``: κ = cond(S·B·S); ``identity_error``: η = max |D̂Ĥ − I|; ``weakest``:
    the columns of the near-null direction (names); ``reason``: a sentence when the
    design is refused or warned about, else ""; ``advice``: what would make it pass."""

    condition: float
    identity_error: float
    columns: tuple[str, ...]
    weakest: tuple[str, ...]
    reason: str = ""
    advice: str = ""

    @property
    def refused(self) -> bool:
        return not (self.identity_error <= IDENTITY_ERROR_LIMIT)

    @property
    def ill_conditioned(self) -> bool:
        return not (self.condition <= CONDITION_LIMIT)


def column_names(design: Design) -> tuple[str, ...]:
    """Names of H's columns in the words of the model (design.py's column order)."""
    names = ["level α_H", "swing sin", "swing cos"]
    names += [
        f"{w} at {f:g} Hz" for f in design.nuisance_hz for w in ("nuisance sin", "nuisance cos")
    ]
    if design.drift:
        names.append("drift t")
    if design.robust:
        names += ["robust τ·sin", "robust τ·cos"]
    return tuple(names)


def _measures(H, RiH, B, D_full):
    """(κ, η, weakest column indices) of one design."""
    d = np.sqrt(np.diag(B))
    if not np.all(d > 0):
        return math.inf, math.inf, np.flatnonzero(~(d > 0))
    Bs = B / np.outer(d, d)
    lam, vec = np.linalg.eigh(0.5 * (Bs + Bs.T))
    kappa = float(lam[-1] / lam[0]) if lam[0] > 0 else math.inf
    v = np.abs(vec[:, 0])
    weakest = np.flatnonzero(v >= _PARTICIPATION * v.max())
    if D_full is None:
        return kappa, math.inf, weakest
    peak = np.max(np.abs(H), axis=0)
    peak[peak == 0] = 1.0
    E = (D_full @ H) * peak[:, None] / peak[None, :] - np.eye(H.shape[1])
    eta = float(np.max(np.abs(E)))
    return kappa, (eta if np.isfinite(eta) else math.inf), weakest


def _try(design: Design, noise):
    """(κ, η) of another design with the same noise, or None when it does not factor."""
    H = design.matrix()
    try:
        RiH = noise.solve(H)
        B = H.T @ RiH
        B = 0.5 * (B + B.T)
        D = sla.cho_solve(sla.cho_factor(B), RiH.T)
    except (np.linalg.LinAlgError, ValueError):
        return None
    kappa, eta, _ = _measures(H, RiH, B, D)
    return kappa, eta


def _passes(m) -> bool:
    return m is not None and m[1] <= IDENTITY_ERROR_LIMIT and m[0] <= CONDITION_LIMIT


def _advice(design: Design, noise) -> str:
    """What would make the design pass, each alternative checked, not guessed."""
    out = []
    K = design.window
    comps = noise.components()
    if not (
        all(isinstance(c, WhiteNoise | AR1Noise) for c in comps)
        and sum(isinstance(c, AR1Noise) for c in comps) <= 1
    ):
        # a general autocovariance solves in O(K²): judge the alternatives on white noise
        # (the conditioning is a property of the columns far more than of R)
        noise = WhiteNoise(1.0)
    longer = None
    k = K
    while k < min(K * _LONGEST_SUGGESTION, _LONGEST_WINDOW):
        k *= 2
        if _passes(_try(_replace(design, window=k), noise)):
            longer = k
            break
    if longer is not None:
        # refine between longer/2 and longer by bisection (a handful of builds)
        lo, hi = longer // 2, longer
        while hi - lo > max(1, lo // 16):
            mid = (lo + hi) // 2
            if _passes(_try(_replace(design, window=mid), noise)):
                hi = mid
            else:
                lo = mid
        out.append(
            f"lengthen the window to K ≥ {hi} samples ({hi * design.delta0:.3g} s, "
            f"{hi * design.delta0 * design.omega / (2 * math.pi):.3g} swing periods)"
        )
    for flag, label in (
        ("robust", "robust=False (drop the robust τ·sin, τ·cos columns)"),
        ("drift", "drift=False (drop the drift column)"),
    ):
        if getattr(design, flag) and _passes(_try(_replace(design, **{flag: False}), noise)):
            out.append(f"or set {label}")
    if design.nuisance_hz and _passes(_try(_replace(design, nuisance_hz=()), noise)):
        out.append(f"or drop nuisance_hz {design.nuisance_hz}")
    if design.omega * design.delta0 > 2.5:
        out.append(
            "or raise the sampling rate (ω·δ0 = "
            f"{design.omega * design.delta0:.3g} is close to the Nyquist limit π)"
        )
    if not out:
        out.append(
            "change the window or the model: no single change tried (K up to "
            f"{min(K * _LONGEST_SUGGESTION, _LONGEST_WINDOW)}, dropping robust, drift "
            "or the nuisance terms) makes it pass"
        )
    return "; ".join(out)


def _replace(design: Design, **kw) -> Design:
    fields = dict(
        omega=design.omega,
        delta0=design.delta0,
        window=design.window,
        xi=design.xi,
        basis=design.basis,
        nuisance_hz=design.nuisance_hz,
        drift=design.drift,
        robust=design.robust,
    )
    fields.update(kw)
    return Design(**fields)


def check_design(
    H, RiH, B, D_full, design: Design | None = None, noise=None, refuse: bool = True
) -> DesignReport:
    """κ and η of a built design (H (K, p), R⁻¹H, B = HᵀR⁻¹H, D = B⁻¹HᵀR⁻¹ (p, K)).

    η > IDENTITY_ERROR_LIMIT: ValueError naming the cause and what to change (or, with
    ``refuse=False``, the report with its reason); κ > CONDITION_LIMIT alone: an
    ``AccuracyWarning``. With ``design`` and ``noise`` the advice is checked by building
    the alternatives; silent and cheap (O(K·p²)) for a healthy design.
    """
    kappa, eta, weak = _measures(np.asarray(H, float), RiH, B, D_full)
    names = (
        column_names(design)
        if design is not None
        else tuple(f"column {j}" for j in range(H.shape[1]))
    )
    weakest = tuple(names[j] for j in weak)
    report = DesignReport(kappa, eta, names, weakest)
    if not (report.refused or report.ill_conditioned):
        return report
    what = ", ".join(weakest) if weakest else "its columns"
    span = ""
    if design is not None:
        periods = design.window * design.delta0 * design.omega / (2 * math.pi)
        span = (
            f" over K = {design.window} samples ({periods:.3g} swing periods, "
            f"f·δ0 = {design.omega * design.delta0 / (2 * math.pi):.3g})"
        )
    reason = (
        f"the window cannot separate {what}{span}: cond(HᵀR⁻¹H) = {kappa:.2g} after "
        f"column scaling and max |D·H − I| = {eta:.2g} (limits {CONDITION_LIMIT:g}, "
        f"{IDENTITY_ERROR_LIMIT:g})"
    )
    advice = (
        _advice(design, noise)
        if design is not None and noise is not None
        else "lengthen the window or drop model columns"
    )
    report = DesignReport(kappa, eta, names, weakest, reason, advice)
    if report.refused and refuse:
        raise ValueError(
            f"{reason}: rounding alone would hand part of one column to "
            f"another estimate. To fix: {advice}"
        )
    if report.ill_conditioned and not report.refused:
        warnings.warn(
            f"{reason}: rounding has eaten ten of sixteen digits of the weights "
            f"and may exceed the refusal limit on other data. To fix: {advice}",
            AccuracyWarning,
            stacklevel=3,
        )
    return report


def check_compensation(
    compensation: str, basis: str, xi: float, omega: float, T0: float, robust: bool
) -> bool:
    """Warn (``AccuracyWarning``) where ``compensation="paper"`` is known to leave more
    bias than no compensation: the damped basis with ξωT0 ≥ PAPER_DAMPED_LIMIT[robust]
    (T0 = K·δ0). Returns True when it warned."""
    if compensation != "paper" or basis != "damped":
        return False
    x = xi * omega * T0
    limit = PAPER_DAMPED_LIMIT[bool(robust)]
    if not x >= limit:
        return False
    warnings.warn(
        f"compensation='paper' with basis='damped'{' and robust=True' if robust else ''} "
        f"at ξωT0 = {x:.3g} (≥ {limit:g}): eq. (17)'s first-order terms leave more bias "
        "than no compensation here (tools/bench_paper_boundary.py: from 1× at the limit to "
        "2× and more, growing with ξωT0); use compensation='refined' (or 'none')",
        AccuracyWarning,
        stacklevel=3,
    )
    return True
