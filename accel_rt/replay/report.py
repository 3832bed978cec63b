"""Replay outputs: estimates as CSV / Parquet, the output frames as a CAN log, a summary,
and a plot (acceleration ± σ, swing amplitude, flagged spans, overlapping Allan
deviation)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from firmware_protocol import CanEncoder, CanLayout, OutputFlags

from ..drivers.sinks import csv_bytes, csv_header
from ..estimation.calibration import allan_deviation
from .engine import COLUMNS, ReplayResult

__all__ = ["write_csv", "write_parquet", "write_can_log", "format_summary", "write_summary",
           "plot", "acceleration_adev", "have_pyarrow"]

_INT_COLS = ("sample_index", "flags", "missing")


def have_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def _table(res: ReplayResult):
    import pyarrow as pa

    c = res.columns
    return pa.table({k: pa.array(np.asarray(c[k], np.int64 if k in _INT_COLS else float))
                     for k in COLUMNS})


def write_csv(res: ReplayResult, path) -> None:
    """Every estimate, one row each, the live ``--csv`` schema and text
    (``accel_rt.drivers.sinks.csv_bytes``: Python's shortest round-trip repr of each
    float, the same bytes with or without pyarrow, which only makes it faster), so the
    CSV of a live run and of its capture's replay are the same bytes."""
    path = Path(path)
    try:
        f = open(path, "wb")  # noqa: SIM115
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror}") from None
    try:
        with f:
            f.write(csv_header().encode())
            c = res.columns
            cols = {k: np.asarray(c[k]) for k in COLUMNS}
            n = len(cols[COLUMNS[0]])
            step = 65536
            for a in range(0, n, step):
                f.write(csv_bytes(cols, a, a + step))
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror}") from None


def write_parquet(res: ReplayResult, path) -> None:
    if not have_pyarrow():
        raise ValueError("--parquet needs pyarrow, which is not installed: "
                         "pip install 'accel-rt[parquet]'")
    import pyarrow.parquet as pq

    try:
        pq.write_table(_table(res), str(path))
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc}") from None


def write_can_log(res: ReplayResult, path, layout: CanLayout | None = None,
                  fd: bool = False) -> int:
    """The Output frames as CAN messages in a python-can log (writer by suffix), each at
    the receive time of the frame that completed its window. Returns the message count."""
    import can

    enc = CanEncoder(layout or CanLayout(), fd)
    try:
        writer = can.Logger(str(path))
    except (ValueError, OSError) as exc:
        raise ValueError(f"cannot write CAN log {path}: {exc}") from None
    n = 0
    try:
        for t, frame in res.outputs:
            for m in enc.encode_messages(frame):
                m.timestamp = t
                writer.on_message_received(m)
                n += 1
    finally:
        writer.stop()
    return n


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


def format_summary(s: dict) -> str:
    """A few readable lines."""
    lines = [f"{s['file']} ({s['kind']}, {s['mode']}): read {s['frames_read']} "
             f"{'records' if s['kind'] == 'serial' else 'messages'}, used "
             f"{s['frames_used']} frames, {s['pipeline']['samples_in']} samples, "
             f"{s['estimates']} estimates in {s['elapsed_s']:.3g} s "
             f"({s['samples_per_s'] / 1e6:.3g} M samples/s)"]
    if s["skipped"]:
        lines.append("  skipped: " + ", ".join(f"{k} {v}" for k, v in s["skipped"].items()))
    p = s["pipeline"]
    lines.append(f"  gaps {s['gaps']} (samples lost {s['samples_lost']}, masked "
                 f"{p['gaps_masked']}), resets {s['resets']}, restarts {s['restarts']}, "
                 f"duplicates {s['duplicates']}, invalid samples {p['samples_invalid']}, "
                 f"before DeviceInfo {p['samples_before_info']}")
    if "acceleration" in s:
        a, f = s["acceleration"], s["flags"]
        lines.append(f"  acceleration mean {a['mean']:.9g} m/s², std {_fmt(a['std'])}, "
                     f"range [{_fmt(a['min'])}, {_fmt(a['max'])}], median σ "
                     f"{_fmt(a['sigma_median'])}, median amplitude "
                     f"{_fmt(a['amplitude_median'])} rad; flags: tracking {f['tracking']}, "
                     f"degraded {f['gap_degraded']}, fault {f['fault']}")
    elif s["pipeline"]["samples_used"]:
        lines.append(f"  no window completed (window needs more valid contiguous samples "
                     f"than the {s['pipeline']['samples_used']} used)")
    t = s.get("timing", {})
    if "interval_median_s" in t:
        lines.append(f"  timing: frame interval median {_fmt(t['interval_median_s'])} s "
                     f"(std {_fmt(t['interval_std_s'])}, max {_fmt(t['interval_max_s'])}), "
                     f"jitter rms {_fmt(t['jitter_rms_s'])} s, max {_fmt(t['jitter_max_s'])} s"
                     f"; time gaps {t.get('time_gaps', 0)} (≈{t.get('time_gap_missing_frames', 0)}"
                     f" frames, longest {_fmt(t.get('time_gap_max_s', 0.0))} s)")
    return "\n".join(lines)


def write_summary(s: dict, path) -> None:
    def clean(v):
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, np.integer | np.floating):
            return v.item()
        return v

    try:
        with open(path, "w", encoding="utf-8") as f:
            json.dump(clean(s), f, indent=1)
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror}") from None


def acceleration_adev(res: ReplayResult):
    """Overlapping Allan deviation of the acceleration over the longest run of estimates
    evenly spaced by the hop (batch ``oadev`` definition; see
    ``accel_rt.estimation.calibration.allan_deviation``), or None if too short."""
    idx = np.asarray(res.columns["sample_index"], np.int64)
    a = np.asarray(res.columns["acceleration"], float)
    if idx.size < 16:
        return None
    step = np.diff(idx)
    hop = int(np.median(step)) if step.size else 1
    brk = np.flatnonzero(step != hop)
    edges = np.concatenate(([0], brk + 1, [idx.size]))
    k = int(np.argmax(np.diff(edges)))
    lo, hi = int(edges[k]), int(edges[k + 1])
    if hi - lo < 16:
        return None
    return allan_deviation(a[lo:hi], hop * res.delta0)


def _spans(mask: np.ndarray):
    if not mask.any():
        return []
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1, strict=True))


def plot(res: ReplayResult, path, max_points: int = 20000) -> None:
    """Acceleration with its ±σ band and flagged spans, swing amplitude, and the
    overlapping Allan deviation of the acceleration (matplotlib, Agg)."""
    try:
        import matplotlib
    except ImportError:
        raise ValueError("--plot needs matplotlib, which is not installed: "
                         "pip install 'accel-rt[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = res.columns
    n = len(res)
    fig, ax = plt.subplots(3, 1, figsize=(10, 10), constrained_layout=True)
    fig.suptitle(f"accel-rt replay: {Path(res.path).name}")
    if n == 0:
        for a in ax:
            a.text(0.5, 0.5, "no estimates", ha="center", va="center", transform=a.transAxes)
        fig.savefig(path, dpi=90)
        plt.close(fig)
        return
    t = np.asarray(c["time"], float)
    t = t - t[0]
    sel = np.unique(np.linspace(0, n - 1, min(n, max_points)).astype(np.int64))
    acc, sig = c["acceleration"][sel], c["sigma_acceleration"][sel]
    ts = t[sel]
    ax[0].fill_between(ts, acc - sig, acc + sig, color="tab:blue", alpha=0.3, lw=0,
                       label="±σ")
    ax[0].plot(ts, acc, color="tab:blue", lw=0.8, label="acceleration")
    flags = np.asarray(c["flags"], np.int64)
    flagged = (flags & (int(OutputFlags.GAP_DEGRADED) | int(OutputFlags.FAULT))) != 0
    for k, (a, b) in enumerate(_spans(flagged)):
        ax[0].axvspan(t[a], t[b] if b > a else t[a] + 1e-9, color="tab:red", alpha=0.25,
                      lw=0, label="degraded / fault" if k == 0 else None)
    ax[0].set_xlabel("time since first estimate (s)")
    ax[0].set_ylabel("acceleration (m/s²)")
    ax[0].legend(loc="best", fontsize="small")
    ax[1].plot(ts, c["amplitude"][sel], color="tab:green", lw=0.8)
    ax[1].set_xlabel("time since first estimate (s)")
    ax[1].set_ylabel("swing amplitude (rad)")
    adev = acceleration_adev(res)
    if adev is not None:
        ax[2].loglog(adev.tau, adev.adev, "o-", ms=3)
        ax[2].set_xlabel("τ (s)")
        ax[2].set_ylabel("overlapping Allan deviation (m/s²)")
        ax[2].grid(True, which="both", alpha=0.3)
    else:
        ax[2].text(0.5, 0.5, "too few evenly spaced estimates for an Allan deviation",
                   ha="center", va="center", transform=ax[2].transAxes)
    try:
        fig.savefig(path, dpi=90)
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror}") from None
    finally:
        plt.close(fig)
