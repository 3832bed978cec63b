"""The pipeline: decoded frames in, window estimates and output/health frames out.

``Pipeline.feed(items, t_host)`` takes what a decoder produced from one read (sample
blocks, device-info frames, decode-error events, anything else) and returns the
estimates those samples complete, in one vectorized step. Policy (SPEC.md §5–§7):

* samples are discarded until a DeviceInfo has given δ0 and the angle LSB (unless the
  source has no DeviceInfo, ``require_info=False``: DBC sensors);
* the sample index drives everything (``firmware_protocol.SampleIndexTracker``): a gap
  of up to ``max_gap`` samples keeps the window and the missing samples are masked
  (exact GLS on the samples present, outputs flagged GAP_DEGRADED); a longer gap, a run of
  more than ``max_gap`` invalid samples, a counter reset (a jump backwards beyond the
  duplicate window), a DeviceInfo with BOOT or with changed timing/scale, a reconnect or a
  silence beyond the index's unambiguous range restart the window;
* duplicates and out-of-order (late) blocks are dropped and counted; an overlapping
  block keeps its new tail;
* samples whose frame status lacks VALID or has SATURATED / SENSOR_FAULT, and non-finite
  values, are missing samples.

The other concerns are parts of their own: rate and jitter metering
(``accel_rt.stream.metering.RateMeter``), output framing — the one flag-and-clamp rule of
the live frames and the replay's columns (``accel_rt.stream.framing.OutputFraming``) — and
the restart reasons (``accel_rt.stream.restarts.RestartReason``).
"""

from __future__ import annotations

import math
import time
import warnings
from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from firmware_protocol import (
    DecodeError,
    DeviceInfo,
    ErrorReason,
    Health,
    HealthState,
    InfoFlags,
    Output,
    SampleBlock,
    SampleIndexTracker,
    SampleStatus,
)

from ..estimation import WindowEstimator
from .framing import OutputFraming, health_frame
from .metering import RateMeter
from .restarts import RestartReason
from .sliding import Estimates, SlidingEstimator

__all__ = [
    "PipelineStats",
    "Pipeline",
    "Samples",
    "RestartReason",
    "hop_and_max_gap",
    "pipeline_for",
]

_U32 = 0xFFFF_FFFF
_BAD_STATUS = int(SampleStatus.SATURATED | SampleStatus.SENSOR_FAULT)
_VALID = int(SampleStatus.VALID)
_BOOT = int(InfoFlags.BOOT)  # plain ints: IntFlag arithmetic costs microseconds
_warned_dup_window = False


@dataclass
class Samples:
    """Samples already in radians (e.g. from a DBC-described third-party frame).

    ``first_index`` is the wire index (``bits`` wide as configured for the pipeline), or
    None when the source has no counter (the pipeline numbers them contiguously).
    """

    first_index: int | None
    values: np.ndarray
    valid: np.ndarray | bool = True


@dataclass
class PipelineStats:
    """Pipeline counters (monotonic, since start)."""

    blocks: int = 0  # sample blocks received
    samples_in: int = 0  # samples received (all blocks, before any dropping)
    samples_used: int = 0  # samples written into the window (valid or masked)
    samples_invalid: int = 0  # samples flagged invalid/saturated/fault or non-finite
    samples_before_info: int = 0  # discarded while waiting for DeviceInfo
    samples_behind: int = 0  # dropped from estimation because the estimator fell behind
    duplicates: int = 0  # blocks dropped as duplicates
    out_of_order: int = 0  # blocks dropped because they arrived after their gap
    overlap_samples: int = 0  # already-seen samples cut from overlapping blocks
    gaps: int = 0
    samples_lost: int = 0
    gaps_masked: int = 0  # gaps kept in the window (≤ max_gap)
    resets: int = 0  # sample-counter resets (device restart, long silence)
    restarts: int = 0  # window restarts (any reason)
    restarts_gap: int = 0
    restarts_invalid: int = 0
    restarts_reset: int = 0
    restarts_info: int = 0
    restarts_link: int = 0
    info_frames: int = 0
    info_mismatch: int = 0  # DeviceInfo δ0 differing from the configured estimator
    other_frames: int = 0  # well-formed frames that are not for us (e.g. Output echoes)
    other_sensor_frames: int = 0  # frames of another sensor on a shared link (protocol 1.2)
    decode_errors: int = 0  # DecodeError events seen
    unsupported_version: int = 0  # frames of a protocol version we do not speak (→ INIT)
    outputs_clamped: int = 0  # non-finite or out-of-range estimates sent clamped with FAULT
    windows: int = 0  # estimates produced
    windows_degraded: int = 0  # estimates with masked samples
    windows_skipped: int = 0  # windows whose samples present did not identify the model
    windows_mismatch: int = 0  # estimates whose χ² the model does not explain (MODEL_MISMATCH)

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    def count_restart(self, reason: RestartReason) -> None:
        self.restarts += 1
        name = reason.counter
        if name is not None:
            setattr(self, name, getattr(self, name) + 1)


class Pipeline:
    """Frames → index/gap policy → ``SlidingEstimator`` → estimates, plus health.

    ``index_bits``: 32 (serial) or 16 (CAN). ``capacity``: the sliding estimator's ring
    (default: ``SlidingEstimator``'s; a bulk replay takes a larger one, so a long run of
    samples is one or two steps). ``dup_window``: how far back (samples) a block may start
    and still be a duplicate rather than a counter reset (default: the default ring's
    capacity, whatever ``capacity`` is, so a larger ring judges as the live one does).
    ``angle_lsb``/``delta0`` are used until a DeviceInfo supplies them
    (``require_info=False`` only). ``sensor``: the sensor id served on a link that
    carries several (protocol 1.2); the others' frames are counted, not estimated.

    Examples
    --------
    A DeviceInfo (δ0 = 1 ms, LSB 1 nrad), then 1000 samples in two sample frames:

    >>> from accel_rt.estimation import WhiteNoise, WindowEstimator
    >>> from firmware_protocol import DeviceInfo, SampleBlock
    >>> omega, delta0 = 2 * np.pi * 5.0, 1e-3
    >>> est = WindowEstimator(omega, delta0, 400, noise=WhiteNoise(1e-6),
    ...                       compensation="none")
    >>> pipe = Pipeline(est, hop=100)
    >>> angle = 0.01 + 0.02 * np.sin(omega * delta0 * np.arange(1000) + 0.3)
    >>> counts = np.rint(angle * 1e9).astype(int).tolist()
    >>> r = pipe.feed([DeviceInfo(1, 1_000_000, 1_000_000), SampleBlock(0, counts[:500], 1),
    ...                SampleBlock(500, counts[500:], 1)])
    >>> r.index.tolist()  # the newest sample of each window, every hop = 100 samples
    [399, 499, 599, 699, 799, 899, 999]
    >>> pipe.outputs(r)[0].acceleration_nms2  # K_α·α̂_0H in 1e-9 m/s² (K_α = 1)
    10000000
    """

    def __init__(
        self,
        est: WindowEstimator,
        *,
        hop: int = 1,
        max_gap: int = 50,
        index_bits: int = 32,
        require_info: bool = True,
        angle_lsb: float = 1e-9,
        dup_window: int | None = None,
        no_data_timeout: float | None = None,
        clock=time.monotonic,
        capacity: int | None = None,
        sensor: int = 0,
    ) -> None:
        self.est = est
        #: the sensor id served (protocol 1.2: a link may carry several); frames of the
        #: others are counted (``other_sensor_frames``), not estimated
        self.sensor = int(sensor)
        self.sliding = SlidingEstimator(est, hop=hop)
        live_capacity = self.sliding.ring.capacity
        if capacity is not None:
            self.sliding = SlidingEstimator(est, hop=hop, capacity=capacity)
        self.max_gap = int(max_gap)
        self.bits = int(index_bits)
        self.tracker = SampleIndexTracker(self.bits)
        self._mask = (1 << self.bits) - 1
        self._half = 1 << (self.bits - 1)
        self.dup_window = int(dup_window or live_capacity)
        _warn_dup_window(self.bits, self.dup_window)
        self.require_info = require_info
        self.info: DeviceInfo | None = None
        self.angle_lsb = float(angle_lsb)
        self.delta0 = est.delta0
        self.stats = PipelineStats()
        self.clock = clock
        self._run = 0  # trailing run of missing samples in the window
        self._recent_gaps: deque[tuple[int, int]] = deque(maxlen=64)
        self._pending: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.framing = OutputFraming()
        self.meter = RateMeter()
        self.fault = False  # sensor reports SENSOR_FAULT (latest block)
        self.linked = True
        self.last_data = None  # host time of the latest frame
        self.first_data = None  # host time of the first sample block
        self._auto_index = 0
        self.no_data_timeout = no_data_timeout
        self.last_restart: RestartReason | None = None

    # -- state -------------------------------------------------------------------------
    @property
    def state(self) -> HealthState:
        if not self.linked or self.silent():
            return HealthState.NO_DATA
        if self.require_info and self.info is None:
            return HealthState.INIT
        if self.fault or self._mismatch:
            return HealthState.FAULT
        if self.sliding.warming_up:
            return HealthState.WARMING_UP
        if self.sliding.window_missing():
            return HealthState.DEGRADED
        return HealthState.TRACKING

    def silent(self, now: float | None = None) -> bool:
        """No frame for longer than the NO_DATA timeout at ``now`` (default: the clock):
        ``no_data_timeout``, or SPEC §6.5's 3 × the latest block's frame period, ≥ 100 ms.
        False before the first frame."""
        if self.last_data is None:
            return False
        timeout = self.no_data_timeout
        if timeout is None:
            timeout = max(0.1, 3 * self._last_block * self.delta0)
        return (self.clock() if now is None else now) - self.last_data > timeout

    _mismatch = False
    _last_block = 10

    # -- input -------------------------------------------------------------------------
    def feed(self, items, t_host: float | None = None) -> Estimates:
        """Process the items of one read; return the estimates they complete."""
        return self.feed_many([(self.clock() if t_host is None else t_host, items)])

    def feed_many(self, batches, ends: list | None = None) -> Estimates:
        """Process several reads [(t_host, items), …] in one vectorized step.

        ``ends``, if given, receives after each read the unwrapped index that follows its
        samples (``tracker.next_index``; None before the first), so an estimate (its
        ``index``, the window's newest sample) can be traced to the read that carried it.
        """
        out: list[Estimates] = []
        if ends is None:
            for t_host, items in batches:
                self._feed(items, t_host, out)
        else:
            tracker = self.tracker
            for t_host, items in batches:
                self._feed(items, t_host, out)
                ends.append(tracker.next_index)
        self._flush(out)
        return Estimates.concat(out)

    def feed_merged(self, block, t_host: float, frames: int) -> Estimates:
        """Process one SampleBlock that stands for ``frames`` consecutive sample frames a
        bulk reader merged (a replay's run of contiguous valid frames): one step, counted
        as ``frames`` blocks, as ``feed`` of those frames one by one counts them."""
        r = self.feed_many([(t_host, [block])])
        self.stats.blocks += frames - 1
        return r

    def _feed(self, items, t_host, out) -> None:
        sensor = self.sensor
        for item in items:
            if type(item) is SampleBlock:
                if item.sensor != sensor:
                    self.stats.other_sensor_frames += 1
                    continue
                self._block(item.first_index, item.angles, item.status, t_host, out)
            elif type(item) is Samples:
                self._samples(item, t_host, out)
            elif type(item) is DeviceInfo:
                if item.sensor != sensor:
                    self.stats.other_sensor_frames += 1
                    continue
                self._info(item, t_host, out)
            elif type(item) is DecodeError:
                self.stats.decode_errors += 1
                if item.reason == ErrorReason.UNSUPPORTED_VERSION:
                    self._unsupported_version(out)
            else:
                self.stats.other_frames += 1

    def account(self, item, t_host: float) -> None:
        """Count an item that changes nothing but counters — a DeviceInfo repeating the
        current one's timing and scale and announcing the index expected next, or a
        decode error event other than UNSUPPORTED_VERSION — exactly as ``feed`` would at
        its place in the stream, whatever the index tracker holds now (the bulk replay
        feeds the run of samples around it as one step)."""
        if type(item) is DeviceInfo:
            if item.sensor != self.sensor:
                self.stats.other_sensor_frames += 1
                return
            self.stats.info_frames += 1
            self.info = item
            self.last_data = t_host
        else:
            self.stats.decode_errors += 1

    def skip(self, items, t_host: float | None = None) -> None:
        """Account for items the estimator cannot keep up with: the index tracker and
        counters see them, the window does not (it restarts after them)."""
        n = 0
        for item in items:
            if type(item) is SampleBlock:
                if item.sensor != self.sensor:
                    self.stats.other_sensor_frames += 1
                    continue
                if self.require_info and self.info is None:
                    continue
                upd = self.tracker.update(item.first_index & self._mask, len(item.angles))
                if not upd.duplicate:
                    n += upd.new_samples
            elif type(item) is DeviceInfo:
                if item.sensor != self.sensor:
                    self.stats.other_sensor_frames += 1
                    continue
                self._info(item, t_host or self.clock(), [])
        if n:
            self.stats.samples_behind += n
            self.stats.samples_in += n
            self._restart(RestartReason.BEHIND, [])

    def link_lost(self) -> None:
        """The transport went away (port unplugged, bus error)."""
        self.linked = False

    def link_restored(self) -> None:
        """Reconnected: the window restarts, the index is re-learned."""
        self.linked = True
        self.tracker.reset(count=False)
        self._restart(RestartReason.LINK, [])

    def tick(self, now: float | None = None) -> None:
        """Housekeeping without data: the index's unambiguous range after a silence."""
        now = self.clock() if now is None else now
        if self.last_data is not None and self.tracker.next_index is not None:
            limit = 0.9 * self._half * self.delta0
            if now - self.last_data > limit:
                self.tracker.reset(count=True)
                self.stats.resets += 1
                self._restart(RestartReason.RESET, [])

    def _info(self, info: DeviceInfo, t_host: float, out) -> None:
        if self._pending:
            self._flush(out)  # the windows before it keep the state (δ0 check) they had
        self.stats.info_frames += 1
        self.last_data = t_host
        prev = self.info
        self.info = info
        restart = self._info_restarts(prev, info)
        nxt = self.tracker.next_index
        self.angle_lsb = info.angle_lsb_rad
        d0 = info.sample_interval_s
        self._mismatch = abs(d0 - self.est.delta0) > 1e-6 * self.est.delta0
        if self._mismatch and (prev is None or prev.sample_interval_ns != info.sample_interval_ns):
            self.stats.info_mismatch += 1
        self.delta0 = d0
        if restart:
            if prev is not None and nxt is not None:
                self.tracker.reset(count=True)
                self.stats.resets += 1
            else:
                self.tracker.reset(count=False)
            self._restart(RestartReason.INFO, out)

    def _info_restarts(self, prev: DeviceInfo | None, info: DeviceInfo) -> bool:
        """Does this DeviceInfo restart the window: the first one, BOOT, changed timing or
        scale, or an announced next index behind the expected one by more than the
        duplicate window (the device's counter went backwards: it restarted)."""
        if (
            prev is None
            or info.flags & _BOOT
            or (
                prev.sample_interval_ns != info.sample_interval_ns
                or prev.angle_lsb_frad != info.angle_lsb_frad
            )
        ):
            return True
        nxt = self.tracker.next_index
        if nxt is None:
            return False
        back = (nxt - info.next_sample_index) & self._mask
        return 0 < back < self._half and back > self.dup_window

    def _unsupported_version(self, out) -> None:
        """A frame of a protocol version we do not speak: the device was swapped or
        reflashed, so its stored DeviceInfo (δ0, LSB) can no longer be trusted — forget it
        and wait for a new one (state INIT; samples are discarded until then)."""
        self.stats.unsupported_version += 1
        if self.info is not None:
            self.info = None
            self._mismatch = False
            self.tracker.reset(count=False)
            self._restart(RestartReason.INFO, out)

    def _samples(self, s: Samples, t_host: float, out) -> None:
        vals = np.asarray(s.values, dtype=float)
        first = s.first_index
        if first is None:
            first = self._auto_index & self._mask
        self._auto_index = first + vals.size
        ok = s.valid if isinstance(s.valid, bool | np.bool_) else np.asarray(s.valid, bool)
        self._accept(first, vals, ok, t_host, out)

    def _block(self, first: int, angles, status: int, t_host: float, out) -> None:
        n = len(angles)
        if n == 1 and not self._pending and not self._run and status == _VALID:
            nxt = self.tracker.next_index
            if nxt is not None and self.info is not None and not (first - nxt) & self._mask:
                # contiguous valid single sample: the scalar path
                st = self.stats
                st.blocks += 1
                st.samples_in += 1
                st.samples_used += 1
                self.last_data = t_host
                self._last_block = 1
                self.fault = False
                upd = self.tracker.update(first & self._mask, 1)
                self.meter.observe(t_host, upd.first_index + 1, self.delta0)
                r = self.sliding.push_one(upd.first_index, angles[0] * self.angle_lsb)
                if len(r):
                    if self._mismatch:
                        r.fault = np.ones(1, dtype=bool)
                    st.windows += 1
                    if r.missing[0]:
                        st.windows_degraded += 1
                    if r.mismatch[0]:
                        st.windows_mismatch += 1
                    out.append(r)
                return
        if self.require_info and self.info is None:
            self.stats.blocks += 1
            self.stats.samples_in += n
            self.stats.samples_before_info += n
            self.last_data = t_host
            return
        vals = np.asarray(angles, dtype=float)
        vals *= self.angle_lsb
        good = bool(status & SampleStatus.VALID) and not (status & _BAD_STATUS)
        fault = bool(status & SampleStatus.SENSOR_FAULT)
        if fault != self.fault and self._pending:
            self._flush(out)  # windows keep the fault state of the block completing them
        self.fault = fault
        self._accept(first, vals, good, t_host, out)

    def _accept(self, first: int, vals: np.ndarray, ok, t_host: float, out) -> None:
        st = self.stats
        n = vals.size
        st.blocks += 1
        st.samples_in += n
        self.last_data = t_host
        if self.first_data is None:
            self.first_data = t_host
        self._last_block = n
        tracker = self.tracker
        wire = first & self._mask
        if self._far_behind(wire):
            # far in the past: the device restarted without telling us
            tracker.reset(count=True)
            st.resets += 1
            self._restart(RestartReason.RESET, out)
        upd = tracker.update(wire, n)
        if upd.duplicate:
            self._count_duplicate(upd.first_index, n)
            return
        if upd.new_samples < n:
            cut = n - upd.new_samples
            st.overlap_samples += cut
            vals = vals[cut:]
            ok = ok[cut:] if np.ndim(ok) else ok
            n = vals.size
        start = tracker.next_index - n  # unwrapped index of the block's first new sample
        okarr = np.isfinite(vals)
        if isinstance(ok, bool | np.bool_):
            if not ok:
                okarr[:] = False
        else:
            okarr &= ok
        n_bad = int(n - np.count_nonzero(okarr))
        st.samples_invalid += n_bad
        self.meter.observe(t_host, tracker.next_index, self.delta0)
        if upd.gap:
            self._gap(upd.gap, start, out)
        self._take(start, vals, okarr, n_bad, out)

    def _far_behind(self, wire: int) -> bool:
        """A block starting behind the index expected next by more than the duplicate
        window (within half the index range): not a duplicate but a counter reset."""
        nxt = self.tracker.next_index
        if nxt is None:
            return False
        back = (nxt - wire) & self._mask
        return self._half <= (wire - nxt) & self._mask and back > self.dup_window

    def _count_duplicate(self, lo: int, n: int) -> None:
        """A block already seen: late (it falls into a gap already counted) or repeated."""
        hi = lo + n
        if any(g_lo < hi and lo < g_hi for g_lo, g_hi in self._recent_gaps):
            self.stats.out_of_order += 1
        else:
            self.stats.duplicates += 1

    def _gap(self, gap: int, start: int, out) -> None:
        """``gap`` samples lost before ``start``: masked in the window (up to ``max_gap``
        together with the trailing run of missing samples), or the window restarts."""
        st = self.stats
        st.gaps += 1
        st.samples_lost += gap
        self._recent_gaps.append((start - gap, start))
        if self.sliding.filled == 0 and not self._pending:
            pass  # nothing to keep: the window starts at this block
        elif gap <= self.max_gap and self._run + gap <= self.max_gap:
            st.gaps_masked += 1
            self._queue(start - gap, np.zeros(gap), np.zeros(gap, dtype=bool))
            self._run += gap
        else:
            self._restart(RestartReason.GAP, out)

    def _take(self, start: int, vals: np.ndarray, okarr: np.ndarray, n_bad: int, out) -> None:
        """Queue a block's new samples (``okarr``: valid ones; ``n_bad`` invalid): its
        leading invalid samples continue the window's trailing run of missing samples, and
        a run longer than ``max_gap`` restarts the window; a window never starts on a
        missing sample."""
        n = vals.size
        if n_bad == n:
            lead = n
        elif n_bad == 0:
            lead = 0
        else:
            lead = int(np.argmax(okarr))
        if self._run + lead > self.max_gap:
            if self.sliding.filled or self._pending:
                self._restart(RestartReason.INVALID, out)
            if lead == n:
                self._run += n
                return  # no valid sample to start a window on
            self._run = 0
            start, vals, okarr = start + lead, vals[lead:], okarr[lead:]
            n = vals.size
        elif self.sliding.filled == 0 and not self._pending and lead:
            if lead == n:
                self._run += n
                return
            start, vals, okarr = start + lead, vals[lead:], okarr[lead:]
            n = vals.size
        self._queue(start, vals, okarr)
        if n_bad == 0:
            self._run = 0
        else:
            trail = int(np.argmax(okarr[::-1])) if okarr.any() else n
            self._run = trail if okarr.any() else self._run + n

    def _queue(self, start: int, vals: np.ndarray, ok: np.ndarray) -> None:
        self._pending.append((start, vals, ok))

    def _flush(self, out) -> None:
        if not self._pending:
            return
        start = self._pending[0][0]
        if len(self._pending) == 1:
            _, vals, ok = self._pending[0]
        else:
            vals = np.concatenate([p[1] for p in self._pending])
            ok = np.concatenate([p[2] for p in self._pending])
        self._pending.clear()
        self.stats.samples_used += vals.size
        r = self.sliding.push(start, vals, ok)
        self.stats.windows_skipped = self.sliding.unidentifiable
        if len(r):
            if self.fault or self._mismatch:
                r.fault = np.ones(len(r), dtype=bool)
            self.stats.windows += len(r)
            self.stats.windows_degraded += int(np.count_nonzero(r.missing))
            self.stats.windows_mismatch += int(np.count_nonzero(r.mismatch))
            out.append(r)

    def _restart(self, reason: RestartReason, out) -> None:
        self._flush(out)
        self.stats.count_restart(reason)
        self.last_restart = reason
        self.sliding.restart()
        self._run = 0
        self.meter.forget_previous()

    def carried_state(self) -> tuple:
        """What the pipeline carries from one stretch of samples into the next and that
        decides what comes after (a split replay checks it on both sides of every cut):
        the next index, the trailing missing run, the DeviceInfo's identity, the fault
        and interval-mismatch states, the window position, link and data state, pending
        blocks, and the gaps still inside the duplicate window. Not the latest block's
        length (a bulk replay's merged runs set it; only the live silence timeout reads it)."""
        nxt = self.tracker.next_index
        mask = self._mask
        info = self.info
        gaps = ()
        if nxt is not None:
            gaps = tuple(
                (lo & mask, hi & mask)
                for lo, hi in self._recent_gaps
                if 0 <= nxt - hi <= self.dup_window
            )
        return (
            None if nxt is None else nxt & mask,
            self._run,
            None
            if info is None
            else (info.device_serial, info.sample_interval_ns, info.angle_lsb_frad),
            self.fault,
            self._mismatch,
            self.sliding.ring.count,
            self.linked,
            self.last_data,
            len(self._pending),
            gaps,
        )

    # -- rate and jitter ---------------------------------------------------------------
    @property
    def rate_hz(self) -> float:
        """Samples per second of host time over the latest health period."""
        return self.meter.rate_hz

    @property
    def jitter_rms(self) -> float:
        return self.meter.jitter_rms

    @property
    def jitter_max(self) -> float:
        return self.meter.jitter_max

    @property
    def mean_rate_hz(self) -> float:
        """Samples received per second of host time, first block to latest."""
        if self.first_data is None or self.last_data is None or self.last_data <= self.first_data:
            return math.nan
        return self.stats.samples_in / (self.last_data - self.first_data)

    def end_period(self, now: float | None = None) -> None:
        """Close a health period: achieved input rate and δ0 jitter since the last call."""
        self.meter.end_period(self.clock() if now is None else now)

    # -- output ------------------------------------------------------------------------
    def outputs(self, r: Estimates) -> list[Output]:
        """Output frames for a batch of estimates (sequence numbers advance; the flags
        and the clamping: ``accel_rt.stream.framing``; clamped values counted)."""
        frames, clamped = self.framing.frames(r)
        self.stats.outputs_clamped += clamped
        return frames

    def output_flags(self, r: Estimates) -> np.ndarray:
        """The Output frames' flags for a batch, as ``outputs`` puts them in the frames,
        without building the frames (clamped values counted, the sequence number
        advances as if the frames were sent)."""
        flags, clamped = self.framing.flags(r)
        self.stats.outputs_clamped += clamped
        return flags

    def health(self, link: dict | None = None) -> Health:
        """A Health frame: link counters (decoder), sample counters and the windows flagged
        MODEL_MISMATCH (pipeline): ``framing.health_frame``."""
        return health_frame(self.state, link, self.tracker, self.stats)


def hop_and_max_gap(cfg, hop: int | None = None, max_gap: int | None = None) -> tuple[int, int]:
    """``--hop``/``--max-gap`` over the configuration's ``estimator.hop``/``max_gap``,
    checked (ValueError naming the option)."""
    hop = hop if hop is not None else cfg.estimator.hop
    max_gap = max_gap if max_gap is not None else cfg.estimator.max_gap
    if hop < 1:
        raise ValueError(f"--hop {hop}: must be ≥ 1")
    if max_gap < 0:
        raise ValueError(f"--max-gap {max_gap}: must be ≥ 0")
    return hop, max_gap


def pipeline_for(
    cfg,
    est: WindowEstimator,
    source,
    hop: int,
    max_gap: int,
    clock=time.monotonic,
    capacity: int | None = None,
) -> Pipeline:
    """The pipeline ``accel-rt run`` and ``replay`` put behind a source (anything with
    ``index_bits`` and ``kind``; a DBC source sends no DeviceInfo). ``capacity``: a
    larger ring for a bulk replay (``Pipeline``), the same estimates."""
    return Pipeline(
        est,
        hop=hop,
        max_gap=max_gap,
        index_bits=source.index_bits,
        require_info=source.kind != "dbc",
        angle_lsb=cfg.instrument.angle_lsb,
        clock=clock,
        capacity=capacity,
    )


def _warn_dup_window(bits: int, dup_window: int) -> None:
    """Once per process: on 16-bit (CAN) indices a duplicate window of half the index
    range or more hides device restarts."""
    global _warned_dup_window
    half = 1 << (bits - 1)
    if dup_window >= half and not _warned_dup_window:
        _warned_dup_window = True
        warnings.warn(
            f"duplicate window {dup_window} samples ≥ {half} with {bits}-bit sample indices "
            f"(CAN): a block that jumps back by less than the window is taken as a duplicate, "
            f"so a device restart can no longer be seen from the index alone; use a smaller "
            f"window (ring capacity / dup_window < {half}) or rely on DeviceInfo with BOOT",
            RuntimeWarning,
            stacklevel=3,
        )
