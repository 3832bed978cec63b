"""Replay outputs: estimates as CSV / Parquet, the output frames as a CAN log, a summary,
and a plot (``accel_rt.plots.replay_plot``: acceleration ± σ, swing amplitude, flagged
spans, Allan deviation over independent estimates)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from firmware_protocol import CanEncoder, CanLayout

from ..drivers.sinks import csv_bytes, csv_header
from ..estimation.calibration import allan_deviation
from .engine import COLUMNS, ReplayResult

__all__ = [
    "write_csv",
    "write_parquet",
    "write_can_log",
    "format_summary",
    "write_summary",
    "plot",
    "acceleration_adev",
    "have_pyarrow",
]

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
    return pa.table(
        {k: pa.array(np.asarray(c[k], np.int64 if k in _INT_COLS else float)) for k in COLUMNS}
    )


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
        raise ValueError(
            "--parquet needs pyarrow, which is not installed: pip install 'accel-rt[parquet]'"
        )
    import pyarrow.parquet as pq

    try:
        pq.write_table(_table(res), str(path))
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc}") from None


def write_can_log(
    res: ReplayResult, path, layout: CanLayout | None = None, fd: bool = False
) -> int:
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
    lines = [
        f"{s['file']} ({s['kind']}, {s['mode']}): read {s['frames_read']} "
        f"{'records' if s['kind'] == 'serial' else 'messages'}, used "
        f"{s['frames_used']} frames, {s['pipeline']['samples_in']} samples, "
        f"{s['estimates']} estimates in {s['elapsed_s']:.3g} s "
        f"({s['samples_per_s'] / 1e6:.3g} M samples/s)"
    ]
    if s["skipped"]:
        lines.append("  skipped: " + ", ".join(f"{k} {v}" for k, v in s["skipped"].items()))
    p = s["pipeline"]
    lines.append(
        f"  gaps {s['gaps']} (samples lost {s['samples_lost']}, masked "
        f"{p['gaps_masked']}), resets {s['resets']}, restarts {s['restarts']}, "
        f"duplicates {s['duplicates']}, invalid samples {p['samples_invalid']}, "
        f"before DeviceInfo {p['samples_before_info']}"
    )
    if p.get("other_sensor_frames"):
        lines.append(
            f"  {p['other_sensor_frames']} frames of other sensors (protocol 1.2) counted, "
            "not estimated: sensor 0 only"
        )
    if "acceleration" in s:
        a, f = s["acceleration"], s["flags"]
        lines.append(
            f"  acceleration mean {a['mean']:.9g} m/s², std {_fmt(a['std'])}, "
            f"range [{_fmt(a['min'])}, {_fmt(a['max'])}], median σ "
            f"{_fmt(a['sigma_median'])}, median amplitude "
            f"{_fmt(a['amplitude_median'])} rad; flags: tracking {f['tracking']}, "
            f"degraded {f['gap_degraded']}, fault {f['fault']}, model mismatch "
            f"{f.get('mismatch', 0)}"
        )
    elif s["pipeline"]["samples_used"]:
        lines.append(
            f"  no window completed (window needs more valid contiguous samples "
            f"than the {s['pipeline']['samples_used']} used)"
        )
    t = s.get("timing", {})
    if "interval_median_s" in t:
        lines.append(
            f"  timing: frame interval median {_fmt(t['interval_median_s'])} s "
            f"(std {_fmt(t['interval_std_s'])}, max {_fmt(t['interval_max_s'])}), "
            f"jitter rms {_fmt(t['jitter_rms_s'])} s, max {_fmt(t['jitter_max_s'])} s"
            f"; time gaps {t.get('time_gaps', 0)} (≈{t.get('time_gap_missing_frames', 0)}"
            f" frames, longest {_fmt(t.get('time_gap_max_s', 0.0))} s)"
        )
    return "\n".join(lines)


def json_plain(v):
    """A summary value as JSON takes it: dicts with str keys, numpy scalars as Python
    ones, a non-finite float as None (null)."""
    if isinstance(v, dict):
        return {str(k): json_plain(x) for k, x in v.items()}
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.integer | np.floating):
        return json_plain(v.item())
    return v


def write_summary(s: dict, path) -> None:
    try:
        with open(path, "w", encoding="utf-8") as f:
            json.dump(json_plain(s), f, indent=1)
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


def plot(res: ReplayResult, path, max_points: int = 20000) -> None:
    """Acceleration (deviation from its mean, µm/s²) with its ±σ band and flagged spans,
    swing amplitude (°), and the Allan deviation of the acceleration over independent
    estimates: ``accel_rt.plots.replay_plot`` (matplotlib, Agg)."""
    from ..plots import replay_plot

    replay_plot(res, path, max_points)
