"""The acceleration vector from N ≥ 3 single-axis sensors, with fault detection and
isolation by parity (issue 16, item 4). Pure math, no I/O.

Sensor i measures the projection of the instrument-frame vector ``a`` on its unit input
axis ``h_i`` (row i of the N×3 matrix H), with independent errors of standard deviation
σ_i: ``a_i = h_iᵀa + ε_i``. Per epoch, with W = diag(1/σ_i²) over the sensors present,

    â = (HᵀWH)⁻¹HᵀW·a,    cov(â) = (HᵀWH)⁻¹            (weighted least squares)

**Parity.** For N > 3 the rows of a parity matrix V ((N−3)×N, VH = 0, VVᵀ = I: the left
null space of H, from its SVD) give the parity vector p = V·a (m/s²), which is free of the
true acceleration: p = V·ε. Its normalized square, the χ² of the epoch,

    χ² = pᵀ(VΣVᵀ)⁻¹p = Σ_i (a_i − h_iᵀâ)²/σ_i²,   N − 3 degrees of freedom,

(Σ = diag σ², the identity is that of the GLS residual) is computed from the residual, so
it holds for the subset of sensors present at each epoch. **Detection**: χ² above the
χ²(N−3) quantile of tail probability ``parity_p`` (the false-alarm probability per epoch
under independent Gaussian errors).

**Isolation** is the generalized likelihood test of Daly, Gai & Harrison ("Generalized
likelihood test for FDI in redundant sensor configurations", J. Guidance and Control
2(1), 1979): under "sensor i carries a bias", the likelihood ratio is the normalized
projection of the (whitened) parity vector on sensor i's parity column,

    t_i² = e_i² / (1 − h_ii),   e_i = (a_i − h_iᵀâ)/σ_i,  h_ii = h_iᵀ(HᵀWH)⁻¹h_i/σ_i²,

and the sensor isolated is the one with the largest t_i². This is the same as the other
textbook rule, "the sensor whose removal minimises the residual": removing sensor i lowers
χ² by exactly t_i² (the leave-one-out identity of least squares), so both name the same
sensor. A sensor is *not* isolable when its parity column is parallel to another's (a bias
on either moves p the same way: ties, whatever σ) or zero (no redundancy for it: its fault
is invisible). With N = 4 the parity space is one-dimensional, every column is parallel to
every other, and a fault is detected but never isolated — the classic count: 4 single-axis
sensors detect one failure of a 3-vector, 5 in general position isolate it (every
leave-one-out triad of 4 fits exactly). ``isolated`` is then −1; :func:`isolability`
says so per geometry.

A sensor missing at an epoch (its acceleration or σ NaN, or ``valid`` False) is left out
of that epoch: the vector, its covariance and χ² (dof = present − 3) come from the rest;
with fewer than 3 present, or the present axes ill-conditioned (coplanar), the epoch's
vector is NaN and ``observable`` False. The parity vector p = V·a uses the full set's V,
so it is NaN at epochs with a sensor missing (χ², ``fault`` and ``isolated`` are not;
``parity_norm``, |p| of the sensors present, is given at every observable epoch).

The errors are assumed independent between sensors; a common disturbance seen by all (a
shared vibration, a frame misalignment) is not in this covariance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

__all__ = [
    "MAX_CONDITION",
    "MAX_SENSORS",
    "GeometryError",
    "VectorResult",
    "VectorCombiner",
    "check_geometry",
    "parity_matrix",
    "isolability",
    "combine",
]

#: the largest condition number cond(H) = s_max/s_min of the axes accepted: beyond it the
#: vector's component along the weakest direction is noise amplified ≥ 1e6 times
MAX_CONDITION = 1e6
#: the most sensors a combiner takes (a subset of sensors present is one int64 bit mask)
MAX_SENSORS = 62
#: two parity columns with |cos| above this are parallel (their faults indistinguishable)
_PARALLEL_COS = 1.0 - 1e-9
#: a parity column of squared length below this (relative to 1) is zero: no redundancy
_NO_REDUNDANCY = 1e-12


class GeometryError(ValueError):
    """The sensors' input axes do not observe a 3-D vector (collinear, coplanar, too few)."""


def check_geometry(axes, max_condition: float = MAX_CONDITION) -> np.ndarray:
    """The N×3 matrix of unit input axes (rows normalised); GeometryError when there are
    fewer than 3, a row is not finite or has zero length, or the axes are collinear,
    coplanar or worse conditioned than ``max_condition`` (named with the condition number
    and the unobservable direction)."""
    H = np.asarray(axes, dtype=float)
    if H.ndim != 2 or H.shape[1] != 3:
        raise GeometryError(f"axes of shape {H.shape}: need an N×3 array (one axis a row)")
    n = H.shape[0]
    if n < 3:
        raise GeometryError(f"{n} axes: a 3-D vector needs at least 3 sensors")
    if not np.isfinite(H).all():
        bad = int(np.argwhere(~np.isfinite(H))[0, 0])
        raise GeometryError(f"axis {bad} = {H[bad].tolist()}: every component must be finite")
    norm = np.sqrt(np.einsum("ij,ij->i", H, H))
    if (norm == 0).any():
        bad = int(np.argmax(norm == 0))
        raise GeometryError(f"axis {bad} = {H[bad].tolist()}: a zero-length axis has no direction")
    H = H / norm[:, None]
    _, s, vt = np.linalg.svd(H, full_matrices=False)
    cond = s[0] / s[2] if s[2] > 0 else math.inf
    if cond > max_condition:
        rank = int((s > s[0] / max_condition).sum())
        shape = {1: "collinear", 2: "coplanar"}.get(rank, "ill-conditioned")
        weak = np.round(vt[2], 6) + 0.0  # + 0.0: no −0 in the message
        raise GeometryError(
            f"the {n} input axes are {shape} (condition number {cond:.3g} > "
            f"{max_condition:g}): the acceleration along {weak.tolist()} is unobservable"
        )
    return H


def parity_matrix(axes) -> np.ndarray:
    """A parity matrix V ((N−3)×N) of the unit axes H: VH = 0 and VVᵀ = I (the left null
    space of H from its SVD; unique up to an orthogonal transform of its rows). Empty
    (0×N) for N = 3."""
    H = check_geometry(axes)
    u, _, _ = np.linalg.svd(H, full_matrices=True)
    return np.ascontiguousarray(u[:, 3:].T)


def isolability(axes) -> np.ndarray:
    """Per sensor, whether a fault on it alone can be isolated (bool, N): it has a
    non-zero parity column parallel to no other sensor's. All False for N ≤ 4."""
    H = check_geometry(axes)
    return _isolable(H, np.ones(H.shape[0], bool))


def _isolable(H: np.ndarray, present: np.ndarray) -> np.ndarray:
    """``isolability`` of the present sensors' subset (absent ones False). Parallelism of
    parity columns does not depend on σ (a diagonal weight does not change whether a bias
    on i and one on j reach the same parity direction), so this is unweighted."""
    out = np.zeros(H.shape[0], bool)
    idx = np.flatnonzero(present)
    if idx.size <= 4:
        return out
    h = H[idx]
    g = np.linalg.inv(h.T @ h)
    resid = np.eye(idx.size) - h @ g @ h.T  # Gram of the parity columns: VᵀV = I − hat
    d = np.diag(resid).copy()
    ok = d > _NO_REDUNDANCY
    scale = np.sqrt(np.where(ok, d, 1.0))
    cos = np.abs(resid / scale[:, None] / scale[None, :])
    np.fill_diagonal(cos, 0.0)
    cos[~ok, :] = 0.0
    cos[:, ~ok] = 0.0
    out[idx] = ok & ~(cos > _PARALLEL_COS).any(axis=1)
    return out


@dataclass(frozen=True)
class VectorResult:
    """The vector per epoch and its integrity test (T epochs, N sensors).

    vector (T, 3): â in the instrument frame (NaN where not ``observable``);
    covariance (T, 3, 3): (HᵀWH)⁻¹ over the sensors used;
    parity (T, N−3): p = V·a with V = ``VectorCombiner.parity`` (NaN at epochs with a
    sensor missing);
    parity_norm (T,): |p| of the sensors used (m/s², the norm of their unweighted
    least-squares residual, any subset; 0 with 3 used, NaN where not ``observable``);
    chi2 (T,): the normalized parity Σ(a_i − h_iᵀâ)²/σ_i² of the sensors used (NaN with
    dof 0); dof (T,): sensors used − 3 (0 where fewer than 4);
    threshold (T,): χ²(dof) quantile of tail ``parity_p`` (NaN with dof 0);
    fault (T,): χ² > threshold; isolated (T,): the sensor the GLT names when ``fault``
    and it is isolable, else −1;
    statistic (T, N): the isolation statistics t_i² (NaN for sensors not used);
    used (T, N): the sensors that entered the epoch; observable (T,): ≥ 3 used, well
    conditioned.
    """

    vector: np.ndarray
    covariance: np.ndarray
    parity: np.ndarray
    parity_norm: np.ndarray
    chi2: np.ndarray
    dof: np.ndarray
    threshold: np.ndarray
    fault: np.ndarray
    isolated: np.ndarray
    statistic: np.ndarray
    used: np.ndarray
    observable: np.ndarray


class VectorCombiner:
    """The vector estimator of a fixed sensor geometry (see the module docstring).

    ``VectorCombiner(axes, parity_p)(accel, sigma, valid=None, exclude_isolated=False)``
    → :class:`VectorResult`; ``accel`` and ``sigma`` of shape (T, N) (or (N,) for one
    epoch: the result's leading axis is then dropped), m/s². The axes are checked
    (:func:`check_geometry`) and normalised once; the per-subset geometry (which sensors
    are present) is cached. ``exclude_isolated``: at epochs where a sensor is isolated,
    ``vector``, ``covariance`` and ``used`` come from the others (fault exclusion); the
    test's fields (``chi2`` … ``statistic``) stay those of all sensors present.

    Examples
    --------
    A triad and two skew sensors; the x sensor reads 0.05 m/s² high:

    >>> c = VectorCombiner([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [-1, 1, 1]])
    >>> accel = c.axes @ np.array([0.0, 0.0, 9.81]) + [0.05, 0, 0, 0, 0]
    >>> r = c(accel, np.full(5, 1e-3))
    >>> int(r.dof), bool(r.fault), int(r.isolated), r.vector.round(4).tolist()
    (2, True, 0, [0.03, 0.0, 9.81])
    >>> c(accel, np.full(5, 1e-3), exclude_isolated=True).vector.round(4).tolist()
    [0.0, 0.0, 9.81]

    Here y and z are not isolable (the three others are coplanar: a bias on y looks like
    one on z):

    >>> isolability(c.axes).tolist()
    [True, False, False, True, True]
    """

    def __init__(self, axes, parity_p: float = 1e-4, max_condition: float = MAX_CONDITION) -> None:
        from scipy.stats import chi2  # scipy only when a vector is combined

        if not 0.0 < parity_p < 0.5:
            raise ValueError(f"parity_p = {parity_p!r}: a tail probability must lie in (0, 0.5)")
        self.axes = check_geometry(axes, max_condition)
        self.n_sensors = self.axes.shape[0]
        if self.n_sensors > MAX_SENSORS:
            raise GeometryError(f"{self.n_sensors} axes: at most {MAX_SENSORS} sensors")
        self.parity_p = float(parity_p)
        self.max_condition = float(max_condition)
        self.parity = parity_matrix(self.axes)
        #: χ² threshold per dof (index 0: no test)
        self.thresholds = np.array(
            [math.nan] + [float(chi2.isf(parity_p, k)) for k in range(1, self.n_sensors - 2)]
        )
        self._bits = 1 << np.arange(self.n_sensors, dtype=np.int64)
        #: h_i·h_iᵀ flattened (N × 9): HᵀWH = w @ _hh, h_iᵀ·C·h_i = C.flat @ _hh.T
        self._hh = (self.axes[:, :, None] * self.axes[:, None, :]).reshape(self.n_sensors, 9)
        self._full_isolable = _isolable(self.axes, np.ones(self.n_sensors, bool))
        self._full_isolable.flags.writeable = False
        #: the residual projector I − H(HᵀH)⁻¹Hᵀ = VᵀV: |V·a| = |a @ _full_projector|
        self._full_projector = self.parity.T @ self.parity
        self._subsets: dict[int, tuple[bool, np.ndarray, np.ndarray]] = {
            (1 << self.n_sensors) - 1: (True, self._full_isolable, self._full_projector)
        }

    def _subset(self, code: int) -> tuple[bool, np.ndarray, np.ndarray]:
        """(observable, isolable per sensor, residual projector N×N) of the subset of
        sensors ``code`` (bit i: sensor i present; absent rows and columns of the projector
        zero)."""
        got = self._subsets.get(code)
        if got is None:
            N = self.n_sensors
            present = (code >> np.arange(N)) & 1 == 1
            h = self.axes[present]
            s = np.linalg.svd(h, compute_uv=False) if h.shape[0] >= 3 else np.zeros(3)
            observable = bool(s.size == 3 and s[2] > 0 and s[0] / s[2] <= self.max_condition)
            iso = _isolable(self.axes, present) if observable else np.zeros(N, bool)
            proj = np.zeros((N, N))
            if observable:
                idx = np.flatnonzero(present)
                proj[np.ix_(idx, idx)] = np.eye(idx.size) - h @ np.linalg.solve(h.T @ h, h.T)
            got = self._subsets[code] = (observable, iso, proj)
        return got

    def __call__(self, accel, sigma, valid=None, exclude_isolated: bool = False) -> VectorResult:
        a = np.asarray(accel, dtype=float)
        s = np.asarray(sigma, dtype=float)
        single = a.ndim == 1
        a, s = np.atleast_2d(a), np.atleast_2d(s)
        N = self.n_sensors
        if a.shape[-1] != N or s.shape != a.shape or a.ndim != 2:
            raise ValueError(
                f"accel {np.shape(accel)} and sigma {np.shape(sigma)}: need the same shape "
                f"(T, {N}) or ({N},), one column per sensor"
            )
        used = np.isfinite(a) & (s > 0) & (s < math.inf)  # a NaN σ compares False
        if valid is not None:
            v = np.atleast_2d(np.asarray(valid, dtype=bool))
            if v.shape != a.shape:
                raise ValueError(f"valid {np.shape(valid)}: need the shape of accel {a.shape}")
            used &= v
        T = a.shape[0]
        H = self.axes
        full = used.all(axis=1)
        if full.all():  # the usual block: every sensor present, the geometry checked at init
            observable = np.ones(T, bool)
            isolable = np.broadcast_to(self._full_isolable, (T, N))
            use = used
            project = self._full_projector
        else:  # per subset of sensors present: observable, isolable (a handful per block)
            uniq, inv = np.unique(used @ self._bits, return_inverse=True)
            obs_u = np.empty(uniq.size, bool)
            iso_u = np.empty((uniq.size, N), bool)
            proj_u = np.empty((uniq.size, N, N))
            for k, c in enumerate(uniq.tolist()):
                obs_u[k], iso_u[k], proj_u[k] = self._subset(c)
            observable, isolable = obs_u[inv], iso_u[inv]
            use = used & observable[:, None]
            project = proj_u[inv]
        sw = np.where(use, s, math.inf)
        w = 1.0 / (sw * sw)  # W = 1/σ², 0 for a sensor left out
        az = np.where(use, a, 0.0)
        info = (w @ self._hh).reshape(T, 3, 3)  # HᵀWH = Σ w_i·h_i·h_iᵀ
        if not observable.all():
            info[~observable] = np.eye(3)  # keep the inverse finite; NaN'd below
        # LU (LAPACK) per epoch: an adjugate was 7× faster but 1000× less accurate (1e-8
        # relative at cond(H) = 24 with σ spread 100×: µGal at 10 m/s²)
        cov = np.linalg.inv(info)
        vec = np.matmul(cov, ((az * w) @ H)[:, :, None])[:, :, 0]
        # whitened residuals e_i² = (a_i − h_iᵀâ)²·w_i and leverages h_ii = w_i·h_iᵀ·cov·h_i
        r = az - vec @ H.T
        e2 = r * r * w
        one_minus = 1.0 - (cov.reshape(T, 9) @ self._hh.T) * w
        dof = use.sum(axis=1) - 3
        dof[~observable] = 0
        chi2 = e2.sum(axis=1)
        chi2[dof <= 0] = math.nan
        threshold = self.thresholds[dof]
        fault = chi2 > threshold  # NaN compares False
        # t_i² = e_i²/(1 − h_ii); 0 for a sensor with no redundancy (h_ii = 1, e_i = 0)
        stat = np.zeros_like(e2)
        np.divide(e2, one_minus, out=stat, where=use & (one_minus > _NO_REDUNDANCY))
        best = np.argmax(stat, axis=1)  # ≥ 0 where used, 0 where not
        isolated = np.where(fault & isolable[np.arange(T), best], best, -1)
        stat[~use] = math.nan
        # |p| of the sensors used: the norm of their unweighted least-squares residual
        if project.ndim == 2:
            ols = az @ project
        else:
            ols = np.matmul(az[:, None, :], project)[:, 0, :]
        parity_norm = np.sqrt(np.einsum("tn,tn->t", ols, ols))
        if not observable.all():
            vec[~observable] = math.nan
            cov[~observable] = math.nan
            parity_norm[~observable] = math.nan
        parity = a @ self.parity.T
        parity[~full] = math.nan
        result = VectorResult(
            vector=vec,
            covariance=cov,
            parity=parity,
            parity_norm=parity_norm,
            chi2=chi2,
            dof=dof,
            threshold=threshold,
            fault=fault,
            isolated=isolated,
            statistic=stat,
            used=use,
            observable=observable,
        )
        if exclude_isolated and (isolated >= 0).any():
            rest = self(a, s, use & (np.arange(N) != isolated[:, None]))
            result = replace(result, vector=rest.vector, covariance=rest.covariance, used=rest.used)
        if single:
            result = VectorResult(*(getattr(result, f)[0] for f in result.__dataclass_fields__))
        return result


def combine(
    axes, accel, sigma, valid=None, parity_p: float = 1e-4, exclude_isolated: bool = False
) -> VectorResult:
    """One-shot :class:`VectorCombiner` ``(axes, parity_p)(accel, sigma, valid, …)``."""
    return VectorCombiner(axes, parity_p)(accel, sigma, valid, exclude_isolated)
