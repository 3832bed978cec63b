"""Replay one file through the live pipeline; several files in parallel.

The pipeline is built exactly as ``accel-rt run`` builds it (same config, estimator,
``Pipeline`` arguments); only the source (a file) and the sinks (arrays, files) differ.

Two ways to drive it, both giving a capture's live estimates, flags and counters bit for
bit (the sliding estimator is batch-invariant, the capture records link losses; see
docs/REPLAY.md):

* ``exact=True`` — the live loop itself: every captured read (serial record; CAN/DBC:
  every message, as a live read of one message) goes through ``Runtime``'s own batch
  handler and the live decoder, with health ticks and the silence flush at the recorded
  times.
* default (fast) — bulk decode (serial captures in pieces of a few MB), runs of
  contiguous valid sample frames merged into one block, one ``Pipeline.feed_many`` per
  run (``Pipeline.feed_merged``: counted as the frames it merges), on a pipeline with a
  larger ring (``Pipeline(capacity=…)``) so a run is one or two steps of the compiled bulk
  loops.
"""

from __future__ import annotations

import functools
import gc
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from firmware_protocol import (
    DecodeError,
    DeviceInfo,
    ErrorReason,
    InfoFlags,
    OutputFlags,
    SampleBlock,
)

from ..config import load_config
from ..drivers.sinks import COLUMNS  # the one output schema, live and replay
from ..interfaces import SinkBase, SourceBase
from ..stream import Pipeline, Samples, hop_and_max_gap, pipeline_for
from ..stream.runtime import Runtime
from ..stream.sliding import Estimates
from .capture_input import LinkEvent, SkipRead
from .decode import make_block
from .inputs import DbcSignal, ReplayInput, expand_inputs, open_replay_input

__all__ = [
    "ReplayOptions",
    "ReplayResult",
    "NothingUsable",
    "replay_file",
    "replay_files",
    "COLUMNS",
    "expand_inputs",
    # the steps of one replay, public for the split replay (``accel_rt.replay.split``)
    "open_input",
    "replay_estimator",
    "replay_pipeline",
    "ReplayClock",
    "Timing",
    "run_fast",
    "columns_of",
    "summary_of",
]

_GOOD = 1  # SampleStatus.VALID alone
_FAULT = int(OutputFlags.FAULT)
_TRACKING = int(OutputFlags.TRACKING)
_DEGRADED = int(OutputFlags.GAP_DEGRADED)
_FAST_RING = 1 << 20
_BOOT = int(InfoFlags.BOOT)


class NothingUsable(ValueError):
    """The file was read but held nothing the pipeline could use."""


@dataclass
class ReplayOptions:
    config: str | None = None
    hop: int | None = None
    max_gap: int | None = None
    exact: bool = False
    dbc: str | None = None
    dbc_message: str | None = None
    dbc_angle: str | None = None
    dbc_counter: str | None = None
    dbc_unit: str | None = None
    dbc_max_angle: float | None = None  # None: DbcSource's default
    keep_outputs: bool = False  # Output frames (for a CAN log / publishing)
    progress: bool = False


@dataclass
class ReplayResult:
    path: str
    kind: str
    columns: dict
    summary: dict
    delta0: float
    outputs: list = field(default_factory=list)  # [(time, Output)] with keep_outputs

    def __len__(self) -> int:
        return int(self.columns["sample_index"].size)


# --------------------------------------------------------------------------------------


class _Collector(SinkBase):
    """A runtime sink keeping every estimate with its flags and time."""

    def __init__(self, keep_outputs: bool) -> None:
        self.parts: list = []
        self.keep = keep_outputs
        self.outputs: list = []

    def publish(self, frames, est, t_host) -> None:
        flags = np.fromiter((f.flags for f in frames), dtype=np.int64, count=len(frames))
        self.parts.append((est, flags, np.full(len(est), t_host)))
        if self.keep:
            self.outputs += [(t_host, f) for f in frames]


class _Adapter(SourceBase):
    """The replay input as a runtime source (decode only; the file is the link), with the
    serial stream decoder ``decoder`` (None: CAN, messages are whole)."""

    def __init__(self, inp, decode, decoder=None) -> None:
        self.inp = inp
        self.decode = decode
        self.decoder = decoder
        self.index_bits = inp.index_bits
        self.kind = inp.kind

    def flush_decoder(self) -> list:
        return [] if self.decoder is None else list(self.decoder.flush())

    def decoder_buffered(self) -> int:
        return 0 if self.decoder is None else self.decoder.buffered

    def reset_decoder(self) -> None:
        if self.decoder is not None:
            self.decoder.reset()

    def link_stats(self) -> dict:
        s = self.inp.decoder_stats()
        return {
            "frames_ok": s.get("frames_ok", 0),
            "crc_failures": s.get("bad_crc", s.get("decode_failures", 0)),
            "resyncs": s.get("resyncs", s.get("counter_jumps", 0)),
        }

    def decoder_stats(self) -> dict:
        return self.inp.decoder_stats()


def open_input(path: Path, opt: ReplayOptions, cfg) -> ReplayInput:
    dbc = None
    if opt.dbc:
        dbc = DbcSignal(
            opt.dbc,
            opt.dbc_message,
            opt.dbc_angle,
            opt.dbc_counter,
            opt.dbc_unit,
            opt.dbc_max_angle,
        )
    return open_replay_input(path, cfg.protocol.can_layout(), dbc)


def replay_pipeline(cfg, opt: ReplayOptions, inp, clock):
    hop, max_gap = hop_and_max_gap(cfg, opt.hop, opt.max_gap)
    est = replay_estimator(cfg)
    # exactly as accel_rt.commands.run builds it; the fast replay's ring is larger (the
    # same estimates), so that a merged run is one or two steps of the bulk loops
    capacity = None if opt.exact else est.window + _FAST_RING
    return pipeline_for(cfg, est, inp, hop, max_gap, clock, capacity), hop


@functools.lru_cache(maxsize=4)
def replay_estimator(cfg):
    """``cfg.build_estimator()``, built once per configuration and process (the refined
    compensation's fit at construction costs ~0.1 s; replaying many files reuses it)."""
    return cfg.build_estimator()


class ReplayClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def replay_file(path, opt: ReplayOptions | None = None) -> ReplayResult:
    """Replay one capture or log; raises ReplayInputError / NothingUsable / ValueError.

    Examples
    --------
    A capture of 3000 samples (the default instrument: δ0 = 1 ms, K = 2000):

    >>> import pathlib, tempfile
    >>> from accel_rt.drivers import SerialCapture
    >>> from firmware_protocol import DeviceInfo, SampleBlock, encode_serial
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "rec.artcap"
    >>> i = np.arange(3000)
    >>> counts = np.rint((0.01 + 0.02 * np.sin(2 * np.pi * 5e-3 * i)) * 1e9).astype(int)
    >>> cap = SerialCapture(path)
    >>> cap.put(0.0, encode_serial(DeviceInfo(1, 1_000_000, 1_000_000)))
    >>> for k in range(0, 3000, 250):
    ...     cap.put(k * 1e-3, encode_serial(SampleBlock(k, counts[k:k + 250].tolist(), 1)))
    >>> cap.close()
    >>> res = replay_file(path)
    >>> len(res), int(res.columns["sample_index"][0])  # 1001 windows; the first ends at 1999
    (1001, 1999)
    >>> round(float(res.columns["alpha_0h"][0]), 6)
    0.01
    """
    opt = opt or ReplayOptions()
    path = Path(path)
    cfg = load_config(opt.config)
    inp = open_input(path, opt, cfg)
    clock = ReplayClock()
    pipe, hop = replay_pipeline(cfg, opt, inp, clock)
    t0 = time.perf_counter()
    timing = Timing(inp.index_bits)
    # The cyclic garbage collector is paused meanwhile: the items are acyclic, and its
    # passes over the thousands held in memory cost ~10 % of a bulk replay.
    was = gc.isenabled()
    gc.disable()
    try:
        if opt.exact:
            cols, outputs = _run_exact(inp, pipe, clock, opt, timing)
        else:
            cols, outputs = run_fast(inp, pipe, clock, opt, timing)
    finally:
        if was:
            gc.enable()
    elapsed = time.perf_counter() - t0
    summary = summary_of(path, inp, pipe, cols, timing, elapsed, hop, opt)
    if pipe.stats.samples_in == 0:
        said = "".join(f"; {d}" for d in inp.defects)
        raise NothingUsable(_nothing_message(path, inp, cfg) + said)
    if pipe.require_info and pipe.info is None:
        raise NothingUsable(
            f"{path.name}: {pipe.stats.samples_in} accel-rt samples but no "
            "DeviceInfo frame, so their sample interval and scale are unknown"
        )
    return ReplayResult(str(path), inp.kind, cols, summary, pipe.delta0, outputs)


_LABEL = {
    "error_frame": "error frames",
    "remote_frame": "remote frames",
    "fd_foreign": "CAN FD frames not ours",
    "foreign_id": "frames of other ids",
}


def _nothing_message(path: Path, inp, cfg) -> str:
    if inp.kind == "serial":
        st = inp.decoder_stats()
        return (
            f"no accel-rt sample frames in {path.name} ({inp.bytes} bytes, "
            f"{st.get('frames_ok', 0)} valid frames)"
        )
    if not inp.ids_seen:
        return f"{path.name}: the log holds no CAN messages"
    seen = inp.data_ids()
    ids = ", ".join(seen[:12]) + (", …" if len(seen) > 12 else "")
    skipped = ", ".join(f"{v} {_LABEL.get(k, k)}" for k, v in sorted(inp.skipped.items()))
    extra = f"; skipped: {skipped}" if skipped else ""
    if inp.kind == "dbc":
        fid = inp.fid
        if inp.data_frames_with(fid, inp.ext) == 0:
            return (
                f"no frames with id 0x{fid:X} ({inp.src.message.name}) in {path.name} "
                f"(ids seen: {ids or 'none'}{extra})"
            )
        st = inp.decoder_stats()
        return (
            f"{path.name}: {inp.ids_seen[fid]} frames with id 0x{fid:X}, none decoded "
            f"with DBC message {inp.src.message.name} ({st['decode_failures']} failures)"
        )
    sid, fid = inp.sid, inp.fid
    st = inp.decoder_stats()
    if inp.data_frames_with(sid, inp.ext) or inp.data_frames_with(fid, inp.ext):
        return (
            f"no valid accel-rt sample frames in {path.name}: the frames with id "
            f"0x{sid:X}/0x{fid:X} fail the protocol checks ({st['bad_crc']} bad E2E "
            f"CRC, {st['bad_length']} bad length; ids seen: {ids})"
        )
    return (
        f"no frames with id 0x{sid:X} or 0x{fid:X} (accel-rt samples, base "
        f"0x{cfg.protocol.can_base_id:X}) in {path.name} (ids seen: {ids or 'none'}"
        f"{extra})"
    )


# -- exact: the live loop ---------------------------------------------------------------


def _run_exact(inp, pipe: Pipeline, clock: ReplayClock, opt: ReplayOptions, timing):
    dec = inp.live_decoder()  # a byte stream's live decoder, or None: messages
    if dec is not None:
        decode = lambda chunk: list(dec.feed(chunk))  # noqa: E731
    else:
        decode = inp.decode_live

    def timed(chunk):
        items = decode(chunk)
        if items:
            timing.add(
                np.full(len(items), clock.now), items, [type(it) is SampleBlock for it in items]
            )
        return items

    src = _Adapter(inp, timed, dec)
    sink = _Collector(opt.keep_outputs)
    rt = Runtime(src, pipe, [sink], None, health_period=1.0, log=lambda m: None)
    chunks = inp.chunks()
    first = True
    # a v3 capture says where the live run flushed its decoder after a silence; older
    # ones only give the times, from which the silence is inferred
    infer_flush = dec is not None and not inp.flushes_recorded
    for kind, t, chunk in _progress(chunks, opt.progress, inp, pipe):
        clock.now = t
        if first:
            rt.last_health = t
            first = False
        elif infer_flush and dec.buffered and pipe.silent(t):
            pipe.feed(src.flush_decoder(), t)  # SPEC §7: a frame cut off by silence
        if t - rt.last_health >= rt.health_period:
            rt.health_tick(t)
        if kind == "context":  # the DeviceInfo a piece replayed alone starts with
            pipe.feed([chunk], t)
            continue
        rt.handle([(kind, t, chunk)], t, final=True)
    if dec is not None:
        pipe.feed(list(dec.flush()), clock.now)
    _timing_from_pipeline(timing, pipe)
    return columns_of(sink.parts), sink.outputs


# -- fast: bulk decode, merged runs ------------------------------------------------------


def run_fast(inp, pipe: Pipeline, clock: ReplayClock, opt: ReplayOptions, timing):
    parts: list = []
    outputs: list = []
    mask = (1 << inp.index_bits) - 1
    last_t = None
    for times, items in _progress(inp.batches(), opt.progress, inp, pipe):
        stimes = inp.stimes  # per-sample times of merged CAN runs
        n_items = len(items)
        is_block = [type(it) is SampleBlock for it in items]
        good = [b and it.status == _GOOD for b, it in zip(is_block, items, strict=True)]
        timing.add(times, items, is_block)
        k = 0
        tl = times.tolist()
        while k < n_items:
            t = tl[k]
            if last_t is not None and t - last_t >= 1.0:
                clock.now = t
                pipe.tick(t)
            if good[k]:
                # a run of contiguous valid blocks: one merged block, one pipeline step
                j = k + 1
                nxt = (items[k].first_index + len(items[k].angles)) & mask
                hoisted = []  # items that change nothing but counters: fed first
                sel = [k]
                while j < n_items:
                    if good[j]:
                        if items[j].first_index != nxt:
                            break
                        nxt = (nxt + len(items[j].angles)) & mask
                        sel.append(j)
                    elif _transparent(items[j], pipe.info, nxt):
                        hoisted.append((tl[j], items[j]))
                    else:
                        break
                    j += 1
                if len(sel) != j - k:
                    while not good[j - 1]:  # a run ends on a block
                        hoisted.pop()
                        j -= 1
                run = [items[q] for q in sel] if len(sel) != j - k else items[k:j]
                t_run = times[sel] if len(sel) != j - k else times[k:j]
                if len(run) == 1:
                    blk = run[0]
                    sizes = np.array([len(blk.angles)])
                else:
                    sizes = np.fromiter((len(b.angles) for b in run), np.int64, len(run))
                    blk = make_block(
                        run[0].first_index,
                        np.concatenate([np.asarray(b.angles) for b in run]),
                        _GOOD,
                    )
                clock.now = tl[j - 1]
                for t_h, it_h in hoisted:
                    pipe.account(it_h, t_h)
                # frames, as the live loop counts them (a CAN item is a run of messages)
                frames = (
                    len(run)
                    if not stimes
                    else sum(stimes[q].size if q in stimes else 1 for q in sel)
                )
                r = pipe.feed_merged(blk, tl[j - 1], frames)
                if len(r):
                    pos = int(sizes.sum()) - 1 - (pipe.tracker.next_index - 1 - r.index)
                    t_samples = np.repeat(t_run, sizes)
                    st = stimes
                    if st:
                        at = np.concatenate(([0], np.cumsum(sizes)))
                        for w, q in enumerate(sel):
                            if q in st:
                                t_samples[at[w] : at[w + 1]] = st[q]
                    p0, p1 = int(pos[0]), int(pos[-1])
                    if p1 - p0 == pos.size - 1 and p0 >= 0 and p1 < t_samples.size:
                        t_est = t_samples[p0 : p1 + 1]  # consecutive windows: a slice
                    else:
                        t_est = t_samples[np.clip(pos, 0, t_samples.size - 1)]
                    parts.append(_emit(pipe, r, t_est, opt.keep_outputs, outputs))
                last_t = tl[j - 1]
                k = j
                continue
            clock.now = t
            it = items[k]
            if type(it) is SkipRead:  # a read the live run did not estimate
                pipe.skip(it.items, t)
                last_t = t
                k += 1
                continue
            if type(it) is LinkEvent:  # as Runtime.handle does it
                if it.kind == "lost":
                    pipe.link_lost()
                else:
                    pipe.link_restored()
                last_t = t
                k += 1
                continue
            if type(it) is Samples and it.first_index is None and it.valid is True:
                j = k + 1
                while (
                    j < n_items
                    and type(items[j]) is Samples
                    and items[j].first_index is None
                    and items[j].valid is True
                ):
                    j += 1
                vals = np.concatenate([np.asarray(s.values, float) for s in items[k:j]])
                sizes = np.fromiter((np.size(s.values) for s in items[k:j]), np.int64, j - k)
                clock.now = tl[j - 1]
                r = pipe.feed_many([(tl[j - 1], [Samples(None, vals, True)])])
                if len(r):
                    n = int(sizes.sum())
                    pos = n - 1 - (pipe.tracker.next_index - 1 - r.index)
                    where = np.searchsorted(np.cumsum(sizes), pos, side="right")
                    parts.append(
                        _emit(
                            pipe,
                            r,
                            times[k:j][np.minimum(where, j - k - 1)],
                            opt.keep_outputs,
                            outputs,
                        )
                    )
                last_t = tl[j - 1]
                k = j
                continue
            if stimes and k in stimes and type(it) is SampleBlock:
                r = pipe.feed_merged(it, t, stimes[k].size)  # a run of CAN messages
            else:
                r = pipe.feed_many([(t, [it])])
            if len(r):
                t_est = np.full(len(r), t)
                st = stimes
                if st and k in st and pipe.tracker.next_index is not None:
                    ts = st[k]
                    pos = ts.size - 1 - (pipe.tracker.next_index - 1 - r.index)
                    inside = pos >= 0
                    t_est[inside] = ts[pos[inside]]
                parts.append(_emit(pipe, r, t_est, opt.keep_outputs, outputs))
            last_t = t
            k += 1
    _timing_from_pipeline(timing, pipe)
    return columns_of(parts), outputs


def _transparent(item, info, nxt: int) -> bool:
    """True for an item that only counts (a repeated DeviceInfo announcing the index
    expected next, with unchanged timing and scale; a decode error event other than an
    unsupported version): ``Pipeline.account`` at its place changes no estimate, flag or
    state, so the run of samples around it can be one step."""
    tp = type(item)
    if tp is DeviceInfo:
        return (
            info is not None
            and not item.flags & _BOOT
            and item.sample_interval_ns == info.sample_interval_ns
            and item.angle_lsb_frad == info.angle_lsb_frad
            and item.next_sample_index == nxt
        )
    return tp is DecodeError and item.reason != ErrorReason.UNSUPPORTED_VERSION


def _emit(pipe: Pipeline, r: Estimates, t_est, keep: bool, outputs: list):
    """Flags as ``Pipeline.outputs`` sets them (``Pipeline.output_flags``)."""
    if keep:
        frames = pipe.outputs(r)
        outputs += list(zip(np.asarray(t_est).tolist(), frames, strict=True))
        flags = np.fromiter((f.flags for f in frames), np.int64, len(frames))
    else:
        flags = pipe.output_flags(r)
    return r, flags, np.asarray(t_est, float)


def columns_of(parts) -> dict:
    if parts:
        est = Estimates.concat([p[0] for p in parts])
        flags = np.concatenate([p[1] for p in parts])
        t = np.concatenate([p[2] for p in parts])
    else:
        est, flags, t = Estimates.empty(), np.empty(0, np.int64), np.empty(0)
    return _Columns(
        dict(
            sample_index=est.index,
            time=t,
            alpha_h=est.alpha_h,
            alpha_0h=est.alpha_0h,
            acceleration=est.acceleration,
            sigma_acceleration=est.sigma_acceleration,
            amplitude=est.amplitude,
            flags=flags,
            missing=est.missing,
            delta_alpha_h=est.delta_alpha_h,
            chi2=est.chi2,
            mismatch=est.mismatch,
        ),
        (est.alpha_s, est.alpha_c),
    )


class _Columns(dict):
    """The result columns; ``phase`` (an arctan2 per estimate of the states ``(alpha_s,
    alpha_c)``) is computed on first use."""

    def __init__(self, columns: dict, states=None) -> None:
        super().__init__(columns)
        self._states = states

    @property
    def states(self):
        """(alpha_s, alpha_c) of every estimate, the phase's inputs (None: none kept)."""
        return self._states

    def __missing__(self, key):
        if key == "phase" and self._states is not None:
            s, c = self._states
            v = self["phase"] = np.arctan2(s, c)
            return v
        raise KeyError(key)

    def __contains__(self, key) -> bool:
        return super().__contains__(key) or (key == "phase" and self._states is not None)

    def keys(self):
        if "phase" not in dict.keys(self) and self._states is not None:
            self["phase"]
        return super().keys()

    def items(self):
        self.keys()
        return super().items()

    def values(self):
        self.keys()
        return super().values()

    def __iter__(self):
        self.keys()
        return super().__iter__()


# -- timing: receive-time jitter and gaps ------------------------------------------------


class Timing:
    """Receive times against sample indices: jitter of (Δt − Δindex·δ0) between
    consecutive frames, and silences (Δt > 1.5 × the median frame interval)."""

    def __init__(self, bits: int) -> None:
        self.bits = bits
        self.t: list = []
        self.first: list = []
        self.n: list = []
        self.delta0 = None

    def add(self, times, items, is_block) -> None:
        if all(is_block):  # the common case: sample frames only
            self.t += times.tolist()
            self.first += [it.first_index for it in items]
            self.n += [len(it.angles) for it in items]
            return
        for t, it, b in zip(times.tolist(), items, is_block, strict=True):
            if b:
                self.t.append(t)
                self.first.append(it.first_index)
                self.n.append(len(it.angles))
            elif type(it) is Samples:
                self.t.append(t)
                self.first.append(-1)
                self.n.append(np.size(it.values))

    def stats(self, delta0: float, arrays=None) -> dict:
        if arrays is not None:
            self.t, self.first, self.n = arrays
        t = np.asarray(self.t, float)
        out = {"frames_timed": int(t.size)}
        if t.size < 3:
            return out
        dt = np.diff(t)
        med = float(np.median(dt))
        first = np.asarray(self.first, np.int64)
        n = np.asarray(self.n, np.int64)
        mod = 1 << self.bits
        if (first >= 0).all():
            d = (first[1:] - first[:-1]) % mod
            ok = (d > 0) & (d < mod // 2)
            dev = dt[ok] - d[ok] * delta0
        else:
            dev = dt - n[1:] * delta0
        dev = dev - np.median(dev) if dev.size else dev
        out.update(
            duration_s=float(t[-1] - t[0]),
            interval_median_s=med,
            interval_mean_s=float(dt.mean()),
            interval_std_s=float(dt.std()),
            interval_max_s=float(dt.max()),
            jitter_rms_s=float(np.sqrt(np.mean(dev**2))) if dev.size else math.nan,
            jitter_max_s=float(np.abs(dev).max()) if dev.size else math.nan,
        )
        if med > 0:
            long = dt > 1.5 * med
            out["time_gaps"] = int(np.count_nonzero(long))
            out["time_gap_missing_frames"] = int(np.sum(np.rint(dt[long] / med) - 1))
            out["time_gap_max_s"] = float(dt[long].max()) if long.any() else 0.0
        return out


def _timing_from_pipeline(timing: Timing, pipe: Pipeline) -> None:
    timing.delta0 = pipe.delta0


def summary_of(
    path: Path,
    inp,
    pipe: Pipeline,
    cols: dict,
    timing: Timing,
    elapsed: float,
    hop: int,
    opt: ReplayOptions,
) -> dict:
    st = pipe.stats.as_dict()
    dec = inp.decoder_stats()
    d: dict = {"file": path.name, "kind": inp.kind, "mode": "exact" if opt.exact else "fast"}
    if inp.kind == "serial":
        d.update(records=inp.records, bytes=inp.bytes)
    else:
        d.update(messages=inp.messages)
    frames_used = dec.get("frames_ok", 0)
    d["frames_read"] = inp.frames_read
    d["frames_used"] = frames_used
    skipped = dict(sorted(inp.skipped.items()))
    for k in (
        "bad_crc",
        "bad_length",
        "bad_header",
        "truncated",
        "unknown_type",
        "unsupported_version",
        "incomplete",
        "decode_failures",
    ):
        if dec.get(k):
            skipped[k] = dec[k]
    d["skipped"] = skipped
    d["decoder"] = dec
    d["defects"] = list(inp.defects)
    if len(inp.paths) > 1:
        d["pieces"] = [p.name for p in inp.paths]
    if inp.records_skipped:
        d["records_skipped_live"] = inp.records_skipped
    if isinstance(pipe.info, DeviceInfo):
        d["device_info"] = {
            "serial": pipe.info.device_serial,
            "delta0_s": pipe.info.sample_interval_s,
            "angle_lsb_rad": pipe.info.angle_lsb_rad,
        }
    d["pipeline"] = st
    d.update(
        gaps=pipe.tracker.gaps,
        samples_lost=pipe.tracker.samples_lost,
        resets=st["resets"],
        restarts=st["restarts"],
        duplicates=st["duplicates"] + st["out_of_order"],
    )
    n = len(cols["sample_index"])
    d["estimates"] = n
    d["hop"] = hop
    d["window"] = pipe.est.window  # K: estimates closer than this share samples
    if n:
        a = cols["acceleration"]
        f = cols["flags"]
        fin = np.isfinite(a)
        if not fin.all():
            a = a[fin]
        d["acceleration"] = {
            "mean": float(np.mean(a)),
            "std": float(np.std(a)),
            "min": float(np.min(a)),
            "max": float(np.max(a)),
            "sigma_median": _median(cols["sigma_acceleration"]),
            "amplitude_median": float(np.median(cols["amplitude"])),
        }
        d["flags"] = {
            "tracking": int(np.count_nonzero(f & _TRACKING)),
            "gap_degraded": int(np.count_nonzero(f & _DEGRADED)),
            "fault": int(np.count_nonzero(f & _FAULT)),
            "mismatch": int(np.count_nonzero(cols["mismatch"])),
        }
    arrays = inp.timing_arrays()
    d["timing"] = timing.stats(pipe.delta0, arrays)
    d["delta0_s"] = pipe.delta0
    d["elapsed_s"] = elapsed
    d["samples_per_s"] = st["samples_in"] / elapsed if elapsed > 0 else math.nan
    return d


def _median(v) -> float:
    """np.median, without its sort when every value is the same (σ of clean windows)."""
    lo, hi = float(np.min(v)), float(np.max(v))
    return lo if lo == hi else float(np.median(v))


def _progress(it, show: bool, inp, pipe):
    """The reads of one file, with a tqdm bar on stderr when ``show`` (``--progress``;
    on a TTY by default): a serial capture's bytes against the total its index gives,
    a CAN log's messages (their number is unknown until read), and the samples fed so
    far. The bar is updated at most every 0.1 s (the exact mode yields per record)."""
    if not show:
        return it
    from tqdm import tqdm

    total = inp.progress()[1]  # a capture's index knows every record's length
    bar = tqdm(
        total=total,
        desc=inp.path.name,
        unit=inp.progress_unit,
        unit_scale=True,
        leave=False,
        dynamic_ncols=True,
    )

    def reads():
        last = 0.0
        try:
            for x in it:
                yield x
                now = time.perf_counter()
                if now - last >= 0.1:
                    last = now
                    bar.update(inp.progress()[0] - bar.n)
                    bar.set_postfix_str(f"{pipe.stats.samples_in:,} samples", refresh=False)
        finally:
            bar.close()

    return reads()


def _files_progress(results, total: int, show: bool | None):
    """The results of several files, with a tqdm bar over them (files done of the total,
    samples so far): ``show`` None means on a TTY (tqdm's own check)."""
    if show is False or total <= 1:
        return results
    from tqdm import tqdm

    bar = tqdm(
        results,
        total=total,
        desc="replay",
        unit=" file",
        leave=False,
        disable=None if show is None else False,
        dynamic_ncols=True,
    )

    def done():
        samples = 0
        for r in bar:
            if r[1] is not None:
                samples += r[1].summary["pipeline"]["samples_in"]
                bar.set_postfix_str(f"{samples:,} samples", refresh=False)
            yield r

    return done()


# -- several files -----------------------------------------------------------------------


def _one(args):
    path, opt, writer = args
    try:
        res = replay_file(path, opt)
    except (ValueError, OSError) as exc:  # ReplayInputError, NothingUsable, config errors
        return str(path), None, f"{exc}", isinstance(exc, NothingUsable)
    extra = writer(res) if writer is not None else None
    res.columns = {} if writer is not None else res.columns  # written: keep the reply small
    return str(path), res, extra, False


def replay_files(
    paths,
    opt: ReplayOptions | None = None,
    *,
    jobs: int | None = None,
    writer=None,
    progress: bool | None = None,
) -> list:
    """Replay each file independently, in parallel (processes) when there are several.

    Returns ``[(path, ReplayResult | None, error_or_writer_result, nothing_usable)]`` in
    the order given, whatever order the workers finish in. ``writer(result)``, if given,
    runs in the worker (outputs are written there; the arrays are not sent back).
    ``progress``: a bar over the files when there are several (None: on a TTY).
    """
    opt = opt or ReplayOptions()
    paths = [str(p) for p in paths]
    jobs = jobs or min(2, os.cpu_count() or 1)
    work = [(p, opt, writer) for p in paths]
    if len(paths) <= 1 or jobs <= 1:
        return list(_files_progress(map(_one, work), len(paths), progress))
    with ProcessPoolExecutor(max_workers=min(jobs, len(paths))) as ex:
        return list(_files_progress(ex.map(_one, work), len(paths), progress))
