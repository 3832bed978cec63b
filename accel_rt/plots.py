"""Plots people read: ``accel-rt replay --plot`` and ``accel-rt calibrate --plot``.

Engineering units throughout: acceleration as its deviation from the mean in µm/s²
(1 µm/s² = 0.1 mGal; the mean itself, in m/s², is in the title), swing
amplitude and angles in degrees, small angles (residuals, noise) in µrad; no offset
notation on any axis (``1e-5+9.8066`` is unreadable), grids, units on every label.

The Allan deviation of the replay plot is computed over *independent* estimates: an
estimate comes from a window of K samples, so estimates less than K samples apart share
samples and are correlated, and the overlapping Allan deviation of the raw series rises up
to τ ≈ K·δ0 for that reason alone. :func:`independent_adev` keeps one estimate per window
(every ⌈K/hop⌉-th: disjoint windows), computes the overlapping Allan deviation of that
series (τ from K·δ0 on) and averages σ² over the ⌈K/hop⌉ ways to pick it.

matplotlib is imported inside the plotting functions (``import accel_rt.plots`` costs
nothing); the figures are ``matplotlib.figure.Figure`` objects drawn by Agg, never pyplot's
global state, and each plotting function returns its Figure (already saved) so tests can
look at its axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "ACCEL_UNIT",
    "ACCEL_SCALE",
    "AdevCurve",
    "independent_adev",
    "replay_plot",
    "ringdown_plot",
    "noise_plot",
    "calibration_plot",
]

#: the unit of the acceleration axes and its factor from m/s²
ACCEL_UNIT = "µm/s²"
ACCEL_SCALE = 1e6
_URAD = 1e6  # rad → µrad
_DPI = 100
_MIN_POINTS = 16  # as estimation.calibration.allan_deviation: below that, no curve


# --------------------------------------------------------------------------------------
# the Allan deviation of the estimates (pure numpy)


@dataclass(frozen=True)
class AdevCurve:
    """An Allan deviation curve of the acceleration estimates.

    ``tau`` (s), ``adev`` (m/s²), ``adev_err`` (1σ, ≈ adev/√(N/m) counting one
    decimation phase: the phases share samples), ``n_terms`` (second differences summed
    at each τ, over all decimation phases); ``independent`` True when computed over
    estimates of disjoint windows (then ``tau[0]`` ≥ ``window``·δ0), False for the
    overlapping deviation of the raw, correlated series (the window was unknown or the
    record too short); ``decimation`` the estimates per independent one (⌈K/hop⌉);
    ``spacing`` the interval of the series it was computed on (s); ``count`` its length
    (estimates);
    ``window`` K (samples) or None when unknown.
    """

    tau: np.ndarray
    adev: np.ndarray
    adev_err: np.ndarray
    n_terms: np.ndarray
    independent: bool
    decimation: int
    spacing: float
    count: int
    window: int | None


def _log_factors(n: int) -> np.ndarray:
    """Averaging factors m ≈ 8 per decade, 1 … (n − 1)/4 (as allan_deviation's default)."""
    top = max((n - 1) // 4, 1)
    m = np.unique(
        np.rint(np.logspace(0, math.log10(top), max(int(8 * math.log10(top)) + 1, 2))).astype(
            np.int64
        )
    )
    return m[(m >= 1) & (2 * m <= n - 1)]


def _evenly_spaced_run(index: np.ndarray, finite: np.ndarray) -> tuple[int, int, int]:
    """(start, stop, hop) of the longest run of finite estimates evenly spaced by the
    median step (gaps, restarts and NaN estimates break the series an Allan deviation
    needs)."""
    step = np.diff(index)
    hop = int(np.median(step)) if step.size else 1
    brk = np.flatnonzero((step != hop) | ~finite[1:] | ~finite[:-1])
    edges = np.concatenate(([0], brk + 1, [index.size]))
    k = int(np.argmax(np.diff(edges)))
    return int(edges[k]), int(edges[k + 1]), max(hop, 1)


def independent_adev(
    sample_index, acceleration, delta0: float, window: int | None
) -> AdevCurve | None:
    """Allan deviation of acceleration estimates over independent (disjoint-window)
    estimates, on the longest evenly spaced run of them; None if it is too short.

    With hop h samples between estimates and windows of K samples, every d-th estimate
    (d = ⌈K/h⌉) comes from a window disjoint from the previous one's. For each of the d
    phases o the series y_o = a[o::d] (spacing τ0 = d·h·δ0 ≥ K·δ0) gives the overlapping
    sums Σ (x_{j+2m} − 2x_{j+m} + x_j)² of its phase x = τ0·cumsum(y_o); σ²(m·τ0) is their
    total over the phases divided by 2·(m·τ0)²·(number of terms). With ``window`` None the
    correlation length is unknown and the overlapping deviation of the whole run is
    returned (``independent`` False).
    """
    idx = np.asarray(sample_index, np.int64)
    a = np.asarray(acceleration, float)
    if idx.size < _MIN_POINTS:
        return None
    lo, hi, hop = _evenly_spaced_run(idx, np.isfinite(a))
    y = a[lo:hi]
    d = 1 if window is None else max(1, -(-int(window) // hop))
    n_dec = y.size // d
    independent = window is not None
    if n_dec < _MIN_POINTS:
        if not independent or y.size < _MIN_POINTS:
            return None
        d, n_dec, independent = 1, y.size, False  # too short: correlated, said on the plot
    spacing = d * hop * delta0
    # column o of the (n_dec, d) array is the decimated series of phase o
    cols = (y[: n_dec * d] - np.mean(y[: n_dec * d])).reshape(n_dec, d)
    x = np.vstack((np.zeros((1, d)), np.cumsum(cols, axis=0)))  # phase in units of τ0
    m = _log_factors(n_dec)
    if m.size == 0:
        return None
    adev = np.empty(m.size)
    nt = np.empty(m.size, np.int64)
    for j, mj in enumerate(m):
        dd = x[2 * mj :] - 2.0 * x[mj:-mj] + x[: -2 * mj]
        nt[j] = dd.size
        adev[j] = math.sqrt(float(np.sum(dd * dd)) / (2.0 * dd.size)) / mj
    err = adev / np.sqrt(np.maximum(nt / (d * m), 1.0))
    return AdevCurve(
        tau=m * spacing,
        adev=adev,
        adev_err=err,
        n_terms=nt,
        independent=independent,
        decimation=d,
        spacing=spacing,
        count=int(y.size),
        window=None if window is None else int(window),
    )


# --------------------------------------------------------------------------------------
# matplotlib helpers


def _figure(nrows: int, height: float):
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise ValueError(
            "--plot needs matplotlib, which is not installed: pip install 'accel-rt[plot]'"
        ) from None
    fig = Figure(figsize=(10, height), layout="constrained")
    return fig, fig.subplots(nrows, 1, squeeze=False)[:, 0]


def _log_label(v: float, _pos=None) -> str:
    """A log-axis tick as a plain number (0.01, 20, 5000); powers of ten beyond."""
    if v <= 0:
        return ""
    if 1e-4 <= v < 1e5:
        return f"{v:g}"
    e = math.floor(math.log10(v) + 1e-9)
    m = v / 10.0**e
    return f"$10^{{{e}}}$" if abs(m - 1) < 1e-6 else f"${m:g}\\cdot10^{{{e}}}$"


def _plain(*axes) -> None:
    """No offset (``1e-5+9.8066``) nor ×10ⁿ multiplier on linear axes (the units are
    chosen so that tick labels are plain numbers), plain numbers on log axes (minor
    ticks labelled too when the axis spans less than about a decade), grids."""
    from matplotlib.ticker import FuncFormatter, NullFormatter, ScalarFormatter

    for ax in axes:
        for axis, scale, lim in (
            (ax.xaxis, ax.get_xscale(), ax.get_xlim),
            (ax.yaxis, ax.get_yscale(), ax.get_ylim),
        ):
            if scale == "log":
                axis.set_major_formatter(FuncFormatter(_log_label))
                lo, hi = lim()
                decades = math.log10(hi / lo) if lo > 0 and hi > 0 else 99
                if decades < 2.2:  # few major ticks: label some minor ones (2, 5; +3)
                    keep = (2, 3, 5) if decades < 1.2 else (2, 5)
                    axis.set_minor_formatter(
                        FuncFormatter(
                            lambda v, _p, keep=keep: (
                                _log_label(v)
                                if round(v / 10.0 ** math.floor(math.log10(v) + 1e-9), 6) in keep
                                else ""
                            )
                        )
                    )
                else:
                    axis.set_minor_formatter(NullFormatter())
                continue
            fmt = axis.get_major_formatter()
            if type(fmt) is ScalarFormatter:
                fmt.set_useOffset(False)
                fmt.set_scientific(False)
        ax.grid(True, which="major", alpha=0.35)
        if ax.get_xscale() == "log" or ax.get_yscale() == "log":
            ax.grid(True, which="minor", alpha=0.12)


def _save(fig, path):
    try:
        fig.savefig(path, dpi=_DPI)
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror}") from None
    return fig


def _time_axis(t: np.ndarray) -> tuple[np.ndarray, str]:
    """Seconds, minutes or hours since the first value, whichever reads best."""
    span = float(t[-1] - t[0]) if t.size else 0.0
    t = t - t[0] if t.size else t
    if span >= 3 * 3600:
        return t / 3600.0, "h"
    if span >= 600:
        return t / 60.0, "min"
    return t, "s"


def _spans(
    mask: np.ndarray, t: np.ndarray, min_gap: float, min_width: float
) -> list[tuple[float, float]]:
    """(start, width) of the runs of True in ``mask`` at times ``t``, runs closer than
    ``min_gap`` merged (a plot cannot show them apart; thousands of spans draw slowly),
    each at least ``min_width`` wide (a single flagged estimate stays visible)."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    a, b = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    ta, tb = t[a], t[b]
    keep = np.concatenate(([True], ta[1:] - tb[:-1] > min_gap))
    starts = ta[keep]
    ends = np.maximum.reduceat(tb, np.flatnonzero(keep))
    width = np.maximum(ends - starts, min_width)
    return list(zip(starts.tolist(), width.tolist(), strict=True))


_SPAN_STYLE = (
    ("gap-degraded", "tab:orange", 0.25),
    ("fault", "tab:red", 0.3),
    ("no estimates", "0.5", 0.15),
)


def _shade(ax, spans_by_kind) -> None:
    for (label, color, alpha), spans in zip(_SPAN_STYLE, spans_by_kind, strict=True):
        if spans:
            ax.broken_barh(
                spans,
                (0, 1),
                transform=ax.get_xaxis_transform(),
                color=color,
                alpha=alpha,
                lw=0,
                label=f"{label} ({len(spans)} span{'s' if len(spans) > 1 else ''})",
            )


def _time_gaps(t: np.ndarray) -> np.ndarray:
    """Indices i with no estimate between t[i] and t[i + 1] for much longer than the
    usual interval between frames (a restart refilling its window, a lost stretch):
    lines break there."""
    dt = np.diff(t)
    step = dt[dt > 0]  # the estimates of one frame share its receive time
    if step.size == 0:
        return np.zeros(0, np.int64)
    return np.flatnonzero(dt > 5 * float(np.median(step)))


# --------------------------------------------------------------------------------------
# replay


def replay_plot(res, path, max_points: int = 20000, *, window: int | None = None):
    """Acceleration deviation from its mean (µm/s²) with the ±σ band, swing amplitude
    (°), flagged spans shaded on both, and the Allan deviation of the acceleration over
    independent estimates; PNG at ``path``. ``res`` is a ``ReplayResult``; ``window``
    (K, samples) defaults to ``res.summary["window"]``. Returns the Figure."""
    from firmware_protocol import OutputFlags

    c = res.columns
    n = len(res)
    if window is None:
        window = res.summary.get("window") if isinstance(res.summary, dict) else None
    fig, ax = _figure(3, 10.5)
    hop = res.summary.get("hop") if isinstance(res.summary, dict) else None
    about = (
        f"{n} estimates"
        + (f", window K = {window}" if window else "")
        + (f", hop {hop}" if hop else "")
        + f", δ0 = {res.delta0 * 1e3:g} ms"
    )
    fig.suptitle(f"accel-rt replay: {Path(res.path).name}  ({about})", fontsize="large")
    if n == 0:
        for a in ax:
            a.text(0.5, 0.5, "no estimates", ha="center", va="center", transform=a.transAxes)
            a.set_axis_off()
        return _save(fig, path)
    t, t_unit = _time_axis(np.asarray(c["time"], float))
    acc = np.asarray(c["acceleration"], float)
    sig = np.asarray(c["sigma_acceleration"], float)
    amp = np.asarray(c["amplitude"], float)
    flags = np.asarray(c["flags"], np.int64)
    degraded = (flags & int(OutputFlags.GAP_DEGRADED)) != 0
    fault = (flags & int(OutputFlags.FAULT)) != 0
    clean = ~(degraded | fault) & np.isfinite(acc)
    basis = clean if clean.any() else np.isfinite(acc)
    mean = float(np.mean(acc[basis])) if basis.any() else 0.0
    std = float(np.std(acc[basis])) if basis.any() else math.nan
    gaps = _time_gaps(t)
    sel = np.unique(
        np.concatenate((np.linspace(0, n - 1, min(n, max_points)).astype(np.int64), gaps, gaps + 1))
    )
    # a NaN after each gap's first estimate: the lines and the band break there
    cut = np.searchsorted(sel, gaps) + 1

    def shown(v):
        return np.ma.masked_invalid(np.insert(np.asarray(v, float)[sel], cut, np.nan))

    ts = shown(t).filled(np.nan)
    dev = shown((acc - mean) * ACCEL_SCALE)
    band = shown(sig * ACCEL_SCALE)
    width = float(t[-1] - t[0]) or 1.0
    spans = [
        _spans(degraded & ~fault, t, width / 2000, width / 400),
        _spans(fault, t, width / 2000, width / 400),
        list(zip(t[gaps].tolist(), (t[gaps + 1] - t[gaps]).tolist(), strict=True)),
    ]

    a0 = ax[0]
    a0.fill_between(
        ts, dev - band, dev + band, color="tab:blue", alpha=0.25, lw=0, label="±σ (estimator)"
    )
    a0.plot(ts, dev, color="tab:blue", lw=0.8, label="acceleration − mean")
    _shade(a0, spans)
    if (~clean).any() and clean.any():
        # flagged estimates can be far off: scale the axis to the unflagged ones
        lo = float(np.min(acc[clean] - sig[clean] - mean)) * ACCEL_SCALE
        hi = float(np.max(acc[clean] + sig[clean] - mean)) * ACCEL_SCALE
        pad = 0.08 * (hi - lo or 1.0)
        a0.set_ylim(lo - pad, hi + pad)
    a0.set_title(
        f"acceleration: mean {mean:.9g} m/s² (unflagged), std "
        f"{std * ACCEL_SCALE:.3g} {ACCEL_UNIT}, median σ "
        f"{float(np.median(sig)) * ACCEL_SCALE:.3g} {ACCEL_UNIT}"
    )
    a0.set_xlabel(f"time since first estimate ({t_unit})")
    a0.set_ylabel(f"acceleration − mean ({ACCEL_UNIT})")
    a0.legend(loc="upper right", fontsize="small", ncol=2)

    a1 = ax[1]
    a1.plot(ts, np.rad2deg(shown(amp)), color="tab:green", lw=0.9, label="swing amplitude")
    _shade(a1, spans)
    a1.set_title(f"swing amplitude: median {np.rad2deg(float(np.median(amp))):.3g}°")
    a1.set_xlabel(f"time since first estimate ({t_unit})")
    a1.set_ylabel("swing amplitude (°)")
    if any(spans):
        a1.legend(loc="upper right", fontsize="small")

    a2 = ax[2]
    curve = independent_adev(c["sample_index"], acc, res.delta0, window)
    if curve is None:
        a2.text(
            0.5,
            0.5,
            "too few evenly spaced estimates for an Allan deviation",
            ha="center",
            va="center",
            transform=a2.transAxes,
        )
        a2.set_axis_off()
    else:
        _adev_panel(a2, curve, float(np.median(sig)), res.delta0)
    _plain(a0, a1, a2)
    return _save(fig, path)


def _adev_panel(ax, curve: AdevCurve, sigma: float, delta0: float) -> None:
    y = curve.adev * ACCEL_SCALE
    err = curve.adev_err * ACCEL_SCALE
    if curve.independent:
        label = (
            f"Allan deviation, independent estimates (1 in {curve.decimation}: disjoint windows)"
        )
    else:
        label = "overlapping Allan deviation of all estimates"
    ax.errorbar(curve.tau, y, err, fmt="o-", ms=3.5, lw=1, capsize=2, label=label)
    if curve.independent and math.isfinite(sigma) and sigma > 0:
        # white estimates: σ(τ) = σ_est·√(τ0/τ); the estimator's own σ, for comparison
        ax.plot(
            curve.tau,
            sigma * ACCEL_SCALE * np.sqrt(curve.tau[0] / curve.tau),
            ":",
            color="0.3",
            label=r"median σ$\cdot\sqrt{\tau_0/\tau}$ (white)",
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("τ (s)")
    ax.set_ylabel(f"Allan deviation ({ACCEL_UNIT})")
    if curve.independent:
        ax.set_title(
            f"Allan deviation of the acceleration over {curve.count // curve.decimation}"
            f" independent estimates (τ from the window K·δ0 = "
            f"{curve.window * delta0:.3g} s)"
        )
    else:
        why = (
            "window length unknown"
            if curve.window is None
            else f"fewer than {_MIN_POINTS} independent estimates"
        )
        ax.set_title(f"Allan deviation of the acceleration ({why})")
        note = (
            "estimates of overlapping windows are correlated: the curve rises "
            "up to τ ≈ the window length for that reason alone"
        )
        if curve.window is not None:
            edge = curve.window * delta0
            ax.axvspan(curve.tau[0] * 0.9, edge, color="0.85", alpha=0.6, lw=0)
            note += f" (shaded: τ < K·δ0 = {edge:.3g} s)"
        ax.text(
            0.01,
            0.97,
            note,
            transform=ax.transAxes,
            fontsize="small",
            va="top",
            color="tab:red",
            wrap=True,
            bbox=dict(boxstyle="round", facecolor="white", edgecolor="none", alpha=0.85),
        )
    ax.legend(loc="lower left" if not curve.independent else "upper right", fontsize="small")


# --------------------------------------------------------------------------------------
# calibrate


def ringdown_plot(res, angle, t, path):
    """Ring-down fit (``RingdownResult``): data and model in degrees, residuals in µrad,
    and the frequency against amplitude (relative deviation in ppm, amplitude in
    degrees) with METHOD.md's ω(1 − A²/16) and the fitted line. Returns the Figure."""
    angle = np.asarray(angle, float)
    t = np.asarray(t, float)
    fig, ax = _figure(3, 10)
    fig.suptitle(
        f"accel-rt calibrate ringdown: f = {res.frequency_hz:.8g} ± "
        f"{res.frequency_hz_stderr:.2g} Hz, ξ = {res.xi:.4g} ± {res.xi_stderr:.2g}",
        fontsize="large",
    )
    step = max(1, angle.size // 20000)
    ts = t[::step] - t[0]
    ax[0].plot(ts, np.rad2deg(angle[::step]), ".", ms=1.2, color="tab:blue", label="data")
    ax[0].plot(ts, np.rad2deg(res.model(t)[::step]), "-", lw=0.6, color="tab:orange", label="fit")
    ax[0].set(
        xlabel="time (s)",
        ylabel="angle (°)",
        title=f"angle: amplitude {np.rad2deg(res.amplitude):.3g}° → "
        f"{np.rad2deg(res.final_amplitude):.3g}° over {res.duration:.3g} s, "
        f"α_H = {np.rad2deg(res.alpha_h):.5g}°",
    )
    ax[0].legend(loc="upper right", fontsize="small")
    ax[1].plot(ts, res.residuals[::step] * _URAD, ".", ms=1.2, color="tab:blue")
    ax[1].set(
        xlabel="time (s)",
        ylabel="residual (µrad)",
        title=f"data − fit: RMS {res.residual_rms * _URAD:.3g} µrad ({res.n_samples} samples)",
    )
    c = res.frequency_check
    if c is not None:
        w0 = res.omega
        rel = (c.frequencies / w0 - 1) * 1e6
        ax[2].errorbar(
            np.rad2deg(c.amplitudes),
            rel,
            c.frequencies_stderr / w0 * 1e6,
            fmt="o",
            ms=3,
            capsize=2,
            label="sub-window fits",
        )
        xs = np.linspace(0, float(c.amplitudes.max()) * 1.05, 100)
        damp = math.sqrt(max(1 - res.xi**2, 0.0))
        ax[2].plot(np.rad2deg(xs), (damp * (1 - xs**2 / 16) - 1) * 1e6, "-", label="ω(1 − A²/16)")
        ax[2].plot(
            np.rad2deg(xs),
            (c.omega * damp * (1 - c.coefficient * xs**2) / w0 - 1) * 1e6,
            "--",
            label=f"fit: c = {c.coefficient:.4g} ± {c.coefficient_stderr:.2g}",
        )
        ax[2].set(
            xlabel="swing amplitude (°)",
            ylabel="frequency − f (ppm of f)",
            title="frequency against amplitude (1/16 = 0.0625 expected)",
        )
        ax[2].legend(loc="lower left", fontsize="small")
    else:
        _note_panel(ax[2], "too few periods for the frequency-against-amplitude check")
    _plain(*ax)
    return _save(fig, path)


def _note_panel(ax, text: str) -> None:
    """A panel that has nothing to plot: say why in it, no axes."""
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)
    ax.set_axis_off()


def noise_plot(res, path):
    """Noise fit (``NoiseResult``), angles in µrad: periodogram with the white + AR(1)
    spectrum, autocovariance with the model's, and the Allan deviation with its
    IEEE-952 terms. Returns the Figure."""
    fig, ax = _figure(3, 10.5)
    fig.suptitle(
        f"accel-rt calibrate noise: σ_AS = {res.sigma_white * _URAD:.4g} µrad, "
        f"σ_d = {res.sigma_ar1 * _URAD:.4g} µrad, ρ = {res.rho:.4f}",
        fontsize="large",
    )
    u2 = _URAD**2
    ax[0].loglog(res.frequencies, res.periodogram * u2, ".", ms=3, label="periodogram")
    ax[0].loglog(res.frequencies, res.spectrum * u2, "-", label="white + AR(1) fit")
    ax[0].set(
        xlabel="frequency (Hz)",
        ylabel="PSD (µrad²/Hz)",
        title=f"spectrum ({res.n_samples} samples, {res.n_segments} gap-free "
        f"piece{'s' if res.n_segments > 1 else ''})",
    )
    ax[0].legend(loc="lower left", fontsize="small")
    L = min(res.autocovariance.size, max(int(10 * res.correlation_time / res.delta0), 50))
    lag = np.arange(L) * res.delta0 * 1e3
    ax[1].plot(lag, res.autocovariance[:L] * u2, ".", ms=3, label="sample")
    ax[1].plot(lag, res.model_autocovariance(L) * u2, "-", label="model")
    ax[1].set(
        xlabel="lag (ms)",
        ylabel="autocovariance (µrad²)",
        title=f"autocovariance (correlation time {res.correlation_time * 1e3:.3g} ms)",
    )
    ax[1].legend(loc="upper right", fontsize="small")
    a = res.allan
    if a is not None:
        ax[2].errorbar(
            a.tau,
            a.adev * _URAD,
            a.adev_err * _URAD,
            fmt="o",
            ms=3,
            capsize=2,
            label="overlapping Allan deviation (raw samples)",
        )
        ax[2].plot(a.tau, a.model() * _URAD, "-", label="IEEE-952 terms fit")
        ax[2].plot(a.tau, a.white_noise / np.sqrt(a.tau) * _URAD, ":", label="N/√τ")
        ax[2].set(
            xscale="log",
            yscale="log",
            xlabel="τ (s)",
            ylabel="Allan deviation (µrad)",
            title=f"Allan deviation: N = {a.white_noise * _URAD:.3g} µrad·√s, B "
            f"{'≤ ' if a.bias_instability_bounded else ''}"
            f"{a.bias_instability * _URAD:.3g} µrad",
        )
        ax[2].legend(loc="upper right", fontsize="small")
    else:
        _note_panel(ax[2], "record too short for an Allan deviation")
    _plain(*ax)
    return _save(fig, path)


def calibration_plot(kind: str, res, angle, t, path):
    """``accel-rt calibrate --plot``: :func:`ringdown_plot` or :func:`noise_plot`."""
    if kind == "ringdown":
        return ringdown_plot(res, angle, t, path)
    return noise_plot(res, path)
