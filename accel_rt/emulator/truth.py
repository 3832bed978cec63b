"""The emulator's truth: what every sample slot really was, and every injected fault.

Per sample slot: true time ``t`` (s since power-up), ``alpha_h`` (rad), ``acceleration``
(m/s²), ``swing`` α_v (rad), the measured ``angle`` (rad, before quantization) and the
``counts`` sent, the ``epoch`` (boots so far) and wire ``index`` (-1: not sampled), and a
``status`` code (:data:`accel_rt.emulator.device.LOST`: 0 sent, 1 corrupted, 2 dropped,
3 booting, 4 disconnected, 5 stalled-and-lost, 6 no host attached, 7 not sent).
Events: one row per kick and per injected fault, with its slot, time, epoch, wire index,
size and details.

Saved as NPZ (``.npz``: arrays + ``events`` JSON + ``meta`` JSON) or CSV (``.csv`` for the
samples, ``<stem>.events.csv`` beside it, ``<stem>.meta.json``).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Truth", "TruthData", "load_truth"]

_COLUMNS = ("t", "alpha_h", "acceleration", "swing", "angle", "counts", "epoch", "index", "status")
_DTYPES = {"counts": np.int64, "epoch": np.int32, "index": np.int64, "status": np.uint8}


class _Grow:
    def __init__(self, dtype, fill=0) -> None:
        self.a = np.full(1024, fill, dtype=dtype)
        self.n = 0
        self.fill = fill

    def ensure(self, n: int) -> None:
        if n > self.a.size:
            b = np.full(max(n, 2 * self.a.size), self.fill, dtype=self.a.dtype)
            b[: self.n] = self.a[: self.n]
            self.a = b
        self.n = max(self.n, n)

    def view(self) -> np.ndarray:
        return self.a[: self.n]


class Truth:
    """Collects the truth while the device runs (append-only, slot by slot)."""

    def __init__(self, scenario=None, record: bool = True) -> None:
        self.record = record  # False: events only (an unbounded run keeps no per-slot rows)
        self.cols = {
            c: _Grow(_DTYPES.get(c, np.float64), -1 if c == "index" else 0) for c in _COLUMNS
        }
        self.events: list[dict] = []
        self.meta: dict = {}
        if scenario is not None:
            inst = scenario.config.instrument
            self.meta.update(
                scenario=scenario.name,
                source=scenario.source,
                seed=scenario.seed,
                duration=scenario.duration,
                delta0=inst.delta0,
                k_alpha=inst.k_alpha,
                clock_ppm=scenario.device.clock_ppm,
            )

    def add_block(self, pb, counts) -> None:
        if not self.record:
            return
        s0, n = pb.slot0, pb.t.size
        for c in self.cols.values():
            c.ensure(s0 + n)
        for name, v in (
            ("t", pb.t),
            ("alpha_h", pb.alpha_h),
            ("acceleration", pb.acceleration),
            ("swing", pb.swing),
            ("angle", pb.angle),
            ("counts", counts),
        ):
            self.cols[name].a[s0 : s0 + n] = v

    def set_wire(self, slot: int, n: int, epoch: int, index: int) -> None:
        if not self.record:
            return
        self.cols["epoch"].a[slot : slot + n] = epoch
        self.cols["index"].a[slot : slot + n] = np.arange(index, index + n)

    def mark(self, slot: int, n: int, status: str) -> None:
        from .device import LOST

        if not self.record:
            return
        self.cols["status"].a[slot : slot + n] = LOST[status]

    def event(
        self, kind: str, slot: int, t: float, epoch: int, index: int, n: int = 0, **detail
    ) -> int:
        self.events.append(
            dict(
                kind=kind,
                slot=int(slot),
                t=float(t),
                epoch=int(epoch),
                index=int(index),
                n=int(n),
                **detail,
            )
        )
        return len(self.events) - 1

    def set_event(self, ev: int, **detail) -> None:
        self.events[ev].update(detail)

    def set_kicks(self, kicks) -> None:
        for t, amp in kicks:
            self.events.append(
                dict(
                    kind="kick",
                    slot=-1,
                    t=float(t),
                    epoch=-1,
                    index=-1,
                    n=0,
                    amplitude_deg=float(np.rad2deg(amp)),
                )
            )

    def data(self) -> TruthData:
        n = self.cols["t"].n
        arrays = {c: g.view()[:n].copy() for c, g in self.cols.items()}
        return TruthData(arrays, list(self.events), dict(self.meta))

    def save(self, path: str | Path) -> Path:
        return self.data().save(path)


@dataclass
class TruthData:
    """Loaded (or snapshot) truth: ``arrays[column]`` per slot, ``events``, ``meta``."""

    arrays: dict
    events: list = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def __getattr__(self, name):
        try:
            return self.__dict__["arrays"][name]
        except KeyError:
            raise AttributeError(name) from None

    def events_of(self, kind: str) -> list[dict]:
        return [e for e in self.events if e["kind"] == kind]

    def slot_of(self, epoch: int, index) -> np.ndarray:
        """Slots of wire indices (unwrapped) in an epoch; -1 where unknown."""
        sel = (self.arrays["epoch"] == epoch) & (self.arrays["index"] >= 0)
        idx = np.asarray(index)
        if not np.any(sel):
            return np.full(idx.shape, -1)
        first = int(np.argmax(sel))
        offset = first - int(self.arrays["index"][first])
        return idx + offset

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        if path.suffix == ".csv":
            with path.open("w", newline="") as f:
                w = csv.writer(f)
                w.writerow(("slot",) + _COLUMNS)
                cols = [self.arrays[c] for c in _COLUMNS]
                for k in range(cols[0].size):
                    w.writerow(
                        [k]
                        + [repr(float(c[k])) if c.dtype.kind == "f" else int(c[k]) for c in cols]
                    )
            keys = sorted({k for e in self.events for k in e})
            with path.with_suffix(".events.csv").open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=keys)
                w.writeheader()
                w.writerows(self.events)
            path.with_suffix(".meta.json").write_text(json.dumps(self.meta, indent=1))
        else:
            np.savez_compressed(
                path, **self.arrays, events=json.dumps(self.events), meta=json.dumps(self.meta)
            )
            if path.suffix != ".npz":
                path = path.with_name(path.name + ".npz")
        return path


def load_truth(path: str | Path) -> TruthData:
    """Read a truth file written by :meth:`Truth.save` (NPZ or CSV)."""
    path = Path(path)
    if path.suffix == ".csv":
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        arrays = {
            c: np.array([float(r[c]) for r in rows], dtype=_DTYPES.get(c, np.float64))
            for c in _COLUMNS
        }
        ev_path = path.with_suffix(".events.csv")
        events = []
        if ev_path.exists():
            with ev_path.open(newline="") as f:
                for r in csv.DictReader(f):
                    events.append({k: _num(v) for k, v in r.items() if v != ""})
        meta_path = path.with_suffix(".meta.json")
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        return TruthData(arrays, events, meta)
    with np.load(path) as z:
        arrays = {c: z[c] for c in _COLUMNS}
        return TruthData(arrays, json.loads(str(z["events"])), json.loads(str(z["meta"])))


def _num(v: str):
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    return {"True": True, "False": False}.get(v, v)
