"""What the run's process sends the dashboard's process: a few packed columns, no pickles.

A drain of the sink's queue becomes, in order, one ``block`` message per run of estimate
batches and one ``health`` message per health report, then (at the end) ``quit``:

* ``B`` + a header of four int64 (estimates n, batches, items queued, items dropped) +
  the columns, each ``n`` values, in ``COLUMNS`` order (little-endian): the host receive
  time (Unix s, f8), the sample index (i8), acceleration and σ (m/s², f8), the swing
  amplitude (rad, f8), the masked samples in the window (i8), flags (u1: bit 0 FAULT,
  bit 1 MODEL_MISMATCH);
* ``H`` + JSON ``{"t", "info", "queued", "dropped"}``: the health report, only the keys the
  page shows (``HEALTH_KEYS``: the state and the counters), once per health tick;
* ``Q``: the run is over (the page says so and the process exits).

``pack`` turns the runtime's batches (``Estimates``, the references the sink queued) into
these columns with one ``numpy.concatenate`` per column per drain: microseconds per batch
on the run's side, whatever the batch size. Pure (no I/O).
"""

from __future__ import annotations

import json
import math
import struct
from operator import attrgetter

import numpy as np

from .state import COUNTERS, MISMATCH_KEYS

__all__ = [
    "COLUMNS",
    "FAULT",
    "HEALTH_KEYS",
    "MISMATCH",
    "decode",
    "encode_block",
    "encode_health",
    "json_plain",
    "QUIT",
    "pack",
]

#: (name, dtype) of the block's columns, in their order on the wire
COLUMNS = (
    ("t", "<f8"),
    ("index", "<i8"),
    ("acceleration", "<f8"),
    ("sigma", "<f8"),
    ("amplitude", "<f8"),
    ("missing", "<i8"),
    ("flags", "u1"),
)
FAULT, MISMATCH = 1, 2  # the flags column's bits
#: the health report's keys the page shows; the rest of ``Runtime.info()`` stays home
HEALTH_KEYS = (
    ("state", "rate_hz", "stall", "output_error")
    + tuple(key for _, key in COUNTERS)
    + MISMATCH_KEYS
)
QUIT = b"Q"
_HEADER = struct.Struct("<4q")


def _times(ests, n: int) -> np.ndarray:
    """Each estimate's receive time: the runtime gives one per estimate (one concatenate),
    a test may give one per batch."""
    try:
        t = np.concatenate([tt for tt, _ in ests])
        if t.size == n:
            return t.astype(float, copy=False)
    except ValueError:  # a scalar time per batch
        pass
    out = []
    for tt, e in ests:
        a = np.asarray(tt, dtype=float)
        out.append(a if a.ndim else np.full(len(e), float(a)))
    return np.concatenate(out)


def _column(es, name: str, dtype) -> np.ndarray:
    return np.concatenate(list(map(attrgetter(name), es))).astype(dtype, copy=False)


def pack(ests) -> dict:
    """``[(t_host, estimates), ...]`` → the block's columns (a dict of arrays, ``COLUMNS``'
    names). ``estimates`` has the names of ``accel_rt.stream.sliding.Estimates``; its
    ``mismatch`` may be None or absent (an estimator without the χ² test: not flagged)."""
    es = [e for _, e in ests]
    index = _column(es, "index", np.int64)
    cols = {
        "t": _times(ests, index.size),
        "index": index,
        "acceleration": _column(es, "acceleration", float),
        "sigma": _column(es, "sigma_acceleration", float),
        "amplitude": _column(es, "amplitude", float),
        "missing": _column(es, "missing", np.int64),
    }
    flags = _column(es, "fault", np.uint8)
    mm = [getattr(e, "mismatch", None) for e in es]
    if any(m is not None for m in mm):
        m = np.concatenate(
            [np.zeros(len(e), bool) if x is None else x for e, x in zip(es, mm, strict=True)]
        )
        flags = flags | (m.astype(np.uint8) << 1)
    cols["flags"] = flags
    return cols


def encode_block(cols: dict, batches: int, queued: int, dropped: int) -> bytes:
    n = int(cols["t"].size)
    parts = [b"B", _HEADER.pack(n, batches, queued, dropped)]
    parts += [np.ascontiguousarray(cols[name], dtype=dt).tobytes() for name, dt in COLUMNS]
    return b"".join(parts)


def json_plain(v):
    """JSON for what ``json`` does not know: numpy scalars (as their value; not finite:
    null), anything else as its text."""
    item = getattr(v, "item", None)
    if item is not None:  # numpy scalars (the runtime's counters may be)
        v = item()
        return None if isinstance(v, float) and not math.isfinite(v) else v
    return str(v)


def encode_health(t: float, info: dict, queued: int, dropped: int) -> bytes:
    sub = {k: info[k] for k in HEALTH_KEYS if k in info}
    msg = {"t": t, "info": sub, "queued": queued, "dropped": dropped}
    return b"H" + json.dumps(msg, default=json_plain).encode()


def decode(data: bytes):
    """A message → ``("block", cols, batches, queued, dropped)``, ``("health", t, info,
    queued, dropped)`` or ``("quit",)``; ValueError for anything else."""
    tag = data[:1]
    if tag == b"B":
        n, batches, queued, dropped = _HEADER.unpack_from(data, 1)
        off, cols = 1 + _HEADER.size, {}
        for name, dt in COLUMNS:
            d = np.dtype(dt)
            cols[name] = np.frombuffer(data, d, n, off)
            off += n * d.itemsize
        if off != len(data):
            raise ValueError(f"a block of {n} estimates has {len(data)} bytes, not {off}")
        return ("block", cols, batches, queued, dropped)
    if tag == b"H":
        m = json.loads(data[1:])
        return ("health", m["t"], m["info"], m["queued"], m["dropped"])
    if tag == QUIT:
        return ("quit",)
    raise ValueError(f"unknown dashboard message {tag!r}")
