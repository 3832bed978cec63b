"""Angle records for calibration: any input the registry knows, read to angle samples.

    read_samples(path, layout=None, progress=None) -> AngleRecord

Formats (``accel_rt.replay.inputs.identify``; content first, then suffix): tables of
samples (CSV/TXT/TSV/DAT: one column of angles in rad, or ``time,angle``, one header line
skipped; NPZ ``angle`` [+ ``t``/``time`` or ``delta0``, ``index``]; NPY), accel-rt serial
captures (every version, a rotated set as one), every python-can log (our frames, ids of
``layout``; a ``.csv`` whose header names ``arbitration_id`` is one) and, for a file of
any other suffix, a raw serial byte stream of accel-rt frames.

Framed inputs are decoded by the replay's inputs and bulk decoders (the same items as the
live decoders); :class:`FrameCollector` keeps the valid samples at their unwrapped
indices, per boot epoch (a reboot splits the record; the longest stretch is used). A
truncated or damaged file gives what was readable, with one sentence per defect in
``AngleRecord.defects``. Errors are one sentence (``ValueError``).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from firmware_protocol import DeviceInfo, InfoFlags, SampleBlock, SampleIndexTracker, SampleStatus

from .capture_input import SkipRead
from .inputs import CAN_LOG, CAPTURE, SAMPLES, SERIAL_STREAM, identify, open_replay_input

__all__ = ["AngleRecord", "read_samples", "FrameCollector", "CALIBRATE_KINDS"]

#: What calibrate reads (a file of an unknown suffix: a raw serial byte stream).
CALIBRATE_KINDS = frozenset({CAPTURE, CAN_LOG, SAMPLES, SERIAL_STREAM})
_STREAM_PIECE = 1 << 20  # a raw serial stream is decoded in pieces of this many bytes


@dataclass
class AngleRecord:
    """Angle samples read from a file: ``angle`` (rad, or counts for framed inputs, then
    ``saturated`` is set) at integer sample ``index`` (gaps where it jumps);
    ``delta0``/``angle_lsb`` when the file states them."""

    angle: np.ndarray
    index: np.ndarray
    delta0: float | None
    angle_lsb: float | None
    source: str
    saturated: np.ndarray | None = None  # bool per sample: flagged SATURATED by the sensor
    notes: list = field(default_factory=list)
    #: the file is truncated or damaged (one sentence each; what was readable is used)
    defects: list = field(default_factory=list)


def read_samples(path, *, layout=None, progress=None) -> AngleRecord:
    """Read angle samples from any supported file (see the module docstring).
    ``layout``: the CanLayout of our frames in CAN logs; ``progress(text)``: called now
    and then while a framed input is read."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a directory, give one record file")
    fmt = identify(path, CALIBRATE_KINDS, default=SERIAL_STREAM, reader="calibrate")
    if fmt.kind == SAMPLES:
        if fmt.suffix == ".npz":
            return _read_npz(path)
        if fmt.suffix == ".npy":
            return _read_array(np.load(path, allow_pickle=False), str(path), None)
        return _read_text(path)
    if fmt.kind == SERIAL_STREAM:
        return _read_stream(path, progress)
    return _read_input(path, layout, progress, fmt.kind)


# -- tables of samples ----------------------------------------------------------------------


def _read_array(a, source, delta0):
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        return AngleRecord(a, np.arange(a.size), delta0, None, source)
    if a.ndim == 2 and a.shape[1] == 2:
        return _from_times(a[:, 0], a[:, 1], source)
    raise ValueError(
        f"{source}: expected one column of angles or two (time, angle), got an "
        f"array of shape {a.shape}"
    )


def _from_times(t, angle, source):
    if t.size < 2:
        raise ValueError(f"{source}: too few samples ({t.size})")
    dt = np.diff(t)
    if np.any(dt <= 0) or not np.all(np.isfinite(t)):
        raise ValueError(f"{source}: the time column must increase strictly")
    d0 = float(f"{np.median(dt):.12g}")
    idx = np.rint((t - t[0]) / d0).astype(np.int64)
    if np.any(np.diff(idx) <= 0) or np.max(np.abs(t - t[0] - idx * d0)) > 0.25 * d0:
        raise ValueError(
            f"{source}: the sample times are not on a regular grid of "
            f"δ0 = {d0:.6g} s (jitter above a quarter sample)"
        )
    return AngleRecord(np.asarray(angle, dtype=float), idx, d0, None, source)


def _read_npz(path):
    with np.load(path, allow_pickle=False) as z:
        keys = list(z.keys())
        name = next((k for k in ("angle", "angles", "alpha") if k in keys), None)
        if name is None:
            if len(keys) == 1:
                return _read_array(z[keys[0]], str(path), None)
            raise ValueError(f"{path}: no 'angle' array (arrays: {', '.join(keys)})")
        angle = np.asarray(z[name], dtype=float).ravel()
        tkey = next((k for k in ("t", "time") if k in keys), None)
        if tkey is not None:
            s = _from_times(np.asarray(z[tkey], dtype=float).ravel(), angle, str(path))
        else:
            d0 = float(z["delta0"]) if "delta0" in keys else None
            s = AngleRecord(angle, np.arange(angle.size), d0, None, str(path))
        if "index" in keys:
            s.index = np.asarray(z["index"], dtype=np.int64).ravel()
        return s


def _read_text(path):
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"{path}: the file holds no samples")
    delim = "," if "," in lines[-1] else (";" if ";" in lines[-1] else None)
    start = 0
    try:
        [float(v) for v in lines[0].split(delim)]
    except ValueError:
        start = 1  # header line
    try:
        a = np.loadtxt(io.StringIO("\n".join(lines[start:])), delimiter=delim, ndmin=2)
    except ValueError as exc:
        raise ValueError(f"{path}: not a table of numbers ({exc})") from None
    if a.shape[1] == 1:
        a = a[:, 0]
    return _read_array(a, str(path), None)


# -- frames ---------------------------------------------------------------------------------


class FrameCollector:
    """SampleBlocks → angle counts at unwrapped indices, per boot epoch (DeviceInfo with
    BOOT starts one); duplicates and samples not VALID or SENSOR_FAULT are dropped."""

    def __init__(self, bits: int, source: str) -> None:
        self.bits = bits
        self.source = source
        self.tracker = SampleIndexTracker(bits)
        self.info = None
        self.epochs: list = [[]]  # per epoch: list of (index array, counts, saturated)
        self.frames = 0
        self.invalid = 0
        self.before_info = 0
        self.lsb_changed = False

    def feed(self, item, frames: int = 1) -> None:
        """One decoded item (others than DeviceInfo and SampleBlock are ignored);
        ``frames``: how many frames a (merged) SampleBlock stands for."""
        tp = type(item)
        if tp is DeviceInfo:
            if self.info is not None and (
                item.sample_interval_ns != self.info.sample_interval_ns
                or item.angle_lsb_frad != self.info.angle_lsb_frad
            ):
                self.lsb_changed = True
            if item.flags & InfoFlags.BOOT and self.epochs[-1]:
                self.epochs.append([])
                self.tracker.reset()
            self.info = item
        elif tp is SampleBlock:
            self.frames += frames
            count = len(item.angles)
            if self.info is None:
                self.before_info += count
            up = self.tracker.update(item.first_index, count)
            if up.duplicate or not up.new_samples:
                return
            status = item.status
            if not status & SampleStatus.VALID or status & SampleStatus.SENSOR_FAULT:
                self.invalid += up.new_samples
                return
            k0 = count - up.new_samples
            idx = up.first_index + k0 + np.arange(up.new_samples, dtype=np.int64)
            counts = np.asarray(item.angles[k0:], dtype=np.int64)
            self.epochs[-1].append((idx, counts, bool(status & SampleStatus.SATURATED)))

    def result(self, kind: str) -> AngleRecord:
        epochs = [e for e in self.epochs if e]
        if not epochs:
            raise ValueError(
                f"{self.source}: no accel-rt sample frames found ({kind}; "
                f"{self.frames} sample frames decoded)"
            )
        notes = []
        best = max(epochs, key=lambda e: sum(c.size for _, c, _ in e))
        if len(epochs) > 1:
            notes.append(
                f"the device rebooted {len(epochs) - 1}× in the record; using the "
                "longest stretch between boots"
            )
        if self.invalid:
            notes.append(f"{self.invalid} samples flagged invalid or faulty were dropped")
        if self.lsb_changed:
            notes.append(
                "DeviceInfo changed δ0 or the angle LSB during the record; the last values are used"
            )
        idx = np.concatenate([i for i, _, _ in best])
        counts = np.concatenate([c for _, c, _ in best])
        sat = np.concatenate([np.full(c.size, s) for _, c, s in best])
        idx = idx - idx[0]
        lsb = d0 = None
        if self.info is not None:
            lsb, d0 = self.info.angle_lsb_rad, self.info.sample_interval_s
        return AngleRecord(counts.astype(float), idx, d0, lsb, self.source, sat, notes)


def _feed_batch(col: FrameCollector, items, stimes) -> None:
    for k, it in enumerate(items):
        if type(it) is SkipRead:  # read by the live run, not estimated: still samples
            for sub in it.items:
                col.feed(sub)
        else:  # a merged run of CAN messages stands for as many frames
            col.feed(it, stimes[k].size if k in stimes else 1)


def _read_input(path: Path, layout, progress, kind: str) -> AngleRecord:
    """A capture or a CAN log through the replay's input (its bulk decoding)."""
    inp = open_replay_input(path, layout)
    col = FrameCollector(inp.index_bits, str(path))
    size = sum(p.stat().st_size for p in inp.paths if p.exists()) if kind == CAPTURE else 0
    for _times, items in inp.batches():
        _feed_batch(col, items, inp.stimes)
        if progress:
            progress(
                f"reading {100 * inp.bytes / max(size, 1):.0f} %"
                if kind == CAPTURE
                else f"reading {inp.messages} CAN messages"
            )
    if kind == CAPTURE:
        if col.frames == 0:
            raise ValueError(
                f"{path}: no accel-rt frames found in {size} bytes (not a serial "
                "stream or capture; CSV, NPZ and CAN logs are recognised by "
                "suffix)"
            )
        s = col.result("serial stream")
        _bad_crc_note(s, inp.decoder_stats())
    else:
        if col.frames == 0:
            raise ValueError(
                f"{path}: no accel-rt sample frames among {inp.messages} CAN "
                "messages (ids from protocol.can_base_id; foreign ids: "
                f"{inp.decoder_stats()['foreign_ids']})"
            )
        s = col.result("CAN log")
    s.defects = list(inp.defects)
    return s


def _read_stream(path: Path, progress) -> AngleRecord:
    """A raw serial byte stream (no capture header), through the bulk serial decoder."""
    from .decode import SerialBulkDecoder

    size = path.stat().st_size
    col = FrameCollector(32, str(path))
    bulk = SerialBulkDecoder()
    done = 0
    with open(path, "rb") as f:
        while data := f.read(_STREAM_PIECE):
            for _, item in bulk.decode(data, np.array([len(data)], np.int64)):
                col.feed(item)
            done += len(data)
            if progress:
                progress(f"reading {100 * done / max(size, 1):.0f} %")
    for item in bulk.flush():
        col.feed(item)
    if col.frames == 0:
        raise ValueError(
            f"{path}: no accel-rt frames found in {size} bytes (not a serial "
            "stream or capture; CSV, NPZ and CAN logs are recognised by suffix)"
        )
    s = col.result("serial stream")
    _bad_crc_note(s, bulk.stats())
    return s


def _bad_crc_note(s: AngleRecord, stats: dict) -> None:
    bad = stats.get("bad_crc", 0)
    if bad:
        s.notes.append(f"{bad} frames failed their CRC and were skipped")
