"""The interim host: decoded frames → samples → WindowEstimator → Output frames.

**Stand-in for the streaming runtime (issue 5, ``accel_rt.stream``)**, which does not
exist yet. ``accel-rt demo`` and ``tools/hil_bench.py`` call exactly one function for
their host side, :func:`run_host`; when the runtime lands, that call is swapped for the
runtime pipeline (``accel-rt run``) and nothing else in the demo or bench changes.

What it does, deliberately simply: waits for a DeviceInfo (δ0, LSB), unwraps sample
indices with ``SampleIndexTracker``, drops duplicates, fills gaps of up to
``estimator.max_gap`` samples from a local sine fit of the samples before the gap (the
outputs whose window holds filled samples are flagged GAP_DEGRADED), restarts the window on
longer gaps and on a reset (DeviceInfo with BOOT, or a backward index jump after a link
loss), and publishes one Output frame per ``1/output_rate`` s of samples, encoded with
``firmware_protocol.encode_serial`` into ``HostResult.output_wire``.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from firmware_protocol import (
    CanDecoder,
    CanLayout,
    DecodeError,
    DeviceInfo,
    ErrorReason,
    InfoFlags,
    Output,
    OutputFlags,
    Request,
    SampleBlock,
    SampleIndexTracker,
    SampleStatus,
    SerialDecoder,
    encode_can,
    encode_serial,
    to_can_message,
)

__all__ = ["InterimHost", "HostResult", "run_host"]


@dataclass
class HostResult:
    """Everything the host saw and published (arrays of equal length per output)."""

    outputs: dict = field(default_factory=dict)  # seq, epoch, index, accel, sigma, amp, flags, t
    output_wire: bytes = b""  # the Output frames, serial-encoded
    counters: dict = field(default_factory=dict)
    decoder: dict = field(default_factory=dict)  # firmware_protocol decoder stats
    lost: list = field(default_factory=list)  # (epoch, first unwrapped index, n) per gap
    arrivals: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # epoch, idx, n, t
    link_losses: list = field(default_factory=list)  # monotonic times
    no_data: list = field(default_factory=list)  # (start, end) monotonic
    device_info: DeviceInfo | None = None


class InterimHost:
    """Frames in (``feed``), outputs out. Not thread-safe; one per stream."""

    def __init__(self, config, output_rate: float = 100.0, on_output=None) -> None:
        self.config = config
        self.est = config.build_estimator()
        self.K = self.est.window
        self.max_gap = config.estimator.max_gap
        self.delta0 = config.instrument.delta0
        self.hop = max(1, int(round(1.0 / (output_rate * self.delta0))))
        self.on_output = on_output
        self.tracker = SampleIndexTracker(32)
        self.info: DeviceInfo | None = None
        self.lsb = config.instrument.angle_lsb
        self.epoch = -1
        self.buf = np.zeros(0)
        self.filled = np.zeros(0, dtype=bool)
        self.bad = np.zeros(0, dtype=bool)
        self.seq = 0
        self.out: dict[str, list] = {k: [] for k in
                                     ("seq", "epoch", "index", "accel", "sigma", "amp", "flags",
                                      "t")}
        self.wire = bytearray()
        self.arrivals: list[tuple[int, int, int, float]] = []
        self.lost: list[tuple[int, int, int]] = []
        self.c = dict(frames_ok=0, samples_ok=0, crc_failures=0, decode_errors=0, gaps=0,
                      samples_lost=0, duplicates=0, resets=0, filled_samples=0,
                      window_restarts=0, no_data=0, link_losses=0, outputs=0,
                      outputs_degraded=0, samples_before_info=0, device_infos=0)
        self.last_arrival: float | None = None
        self.no_data: list[tuple[float, float]] = []
        self._in_no_data = False
        self.link_losses: list[float] = []
        self._after_link_loss = False
        self.no_data_timeout = max(0.1, 3 * 10 * self.delta0)

    # -- inputs --------------------------------------------------------------------------
    def feed(self, item, now: float) -> None:
        if isinstance(item, SampleBlock):
            self._samples(item, now)
        elif isinstance(item, DeviceInfo):
            self._info(item)
        elif isinstance(item, DecodeError):
            self.c["decode_errors"] += 1
            if item.reason in (ErrorReason.BAD_CRC, ErrorReason.BAD_HEADER):
                self.c["crc_failures"] += 1

    def tick(self, now: float) -> None:
        """Call periodically: detects NO_DATA (no samples for the timeout)."""
        if self.last_arrival is not None and not self._in_no_data \
                and now - self.last_arrival > self.no_data_timeout:
            self._in_no_data = True
            self.c["no_data"] += 1
            self.no_data.append((self.last_arrival, math.inf))

    def link_lost(self, now: float) -> None:
        self.c["link_losses"] += 1
        self.link_losses.append(now)
        self._after_link_loss = True

    # -- internals -----------------------------------------------------------------------
    def _info(self, info: DeviceInfo) -> None:
        self.c["device_infos"] += 1
        first = self.info is None
        self.info = info
        self.lsb = info.angle_lsb_rad
        if first:
            self.epoch = 0
        elif info.flags & InfoFlags.BOOT and self.tracker.next_index is not None:
            self._reset()

    def _reset(self) -> None:
        self.c["resets"] += 1
        self.epoch += 1
        self.tracker.reset(count=False)
        self._restart_window()

    def _restart_window(self) -> None:
        if self.buf.size:
            self.c["window_restarts"] += 1
        self.buf = np.zeros(0)
        self.filled = np.zeros(0, dtype=bool)
        self.bad = np.zeros(0, dtype=bool)

    def _samples(self, b: SampleBlock, now: float) -> None:
        if self.info is None:
            self.c["samples_before_info"] += b.count
            return
        self.c["frames_ok"] += 1
        if self._in_no_data:
            self._in_no_data = False
            self.no_data[-1] = (self.no_data[-1][0], now)
        self.last_arrival = now
        expected = self.tracker.next_index
        if expected is not None:
            back = (expected - b.first_index) % (1 << 32)
            if 0 < back < (1 << 31) and back >= b.count and (
                    self._after_link_loss or back > 10 * self.hop + 1000):
                self._reset()  # restarted without a BOOT we heard
        self._after_link_loss = False
        up = self.tracker.update(b.first_index, b.count)
        if up.duplicate:
            self.c["duplicates"] += 1
            return
        self.arrivals.append((self.epoch, up.first_index, b.count, now))
        x = np.asarray(b.angles[b.count - up.new_samples:], dtype=float) * self.lsb
        self.c["samples_ok"] += x.size
        bad = bool(b.status != SampleStatus.VALID)
        if up.gap:
            self.c["gaps"] += 1
            self.c["samples_lost"] += up.gap
            self.lost.append((self.epoch, up.first_index - up.gap, up.gap))
            if up.gap <= self.max_gap and self.buf.size >= 16:
                self._fill(up.gap)
            else:
                self._restart_window()
        n_old = self.buf.size
        self.buf = np.concatenate([self.buf, x])
        self.filled = np.concatenate([self.filled, np.zeros(x.size, dtype=bool)])
        self.bad = np.concatenate([self.bad, np.full(x.size, bad)])
        # outputs at every hop-th sample index of this block, once the window is full
        last = up.first_index + up.new_samples - 1  # unwrapped index of the newest sample
        first_new = last - x.size + 1
        k0 = first_new + (-(first_new + 1)) % self.hop  # first index with (i+1) % hop == 0
        K = self.K
        for i in range(k0, last + 1, self.hop):
            end = self.buf.size - (last - i)  # buffer position just after sample i
            if end < K:
                self._publish(i, None, now)
                continue
            self._publish(i, slice(end - K, end), now)
        keep = K - 1 + self.hop
        if self.buf.size > keep:
            self.buf = self.buf[-keep:]
            self.filled = self.filled[-keep:]
            self.bad = self.bad[-keep:]
        del n_old

    def _fill(self, gap: int) -> None:
        """Predict ``gap`` missing samples from a sine fit of the samples before them."""
        L = min(self.buf.size, 400)
        y = self.buf[-L:]
        amp = float(self.out["amp"][-1]) if self.out["amp"] else 0.0
        # the damped, amplitude-shifted swing: e^(−ξωt)·(c sin ω0t + s cos ω0t)
        w = self.est.omega * (1.0 - amp * amp / 16.0) * self.delta0
        d = self.est.xi * self.est.omega * self.delta0

        def basis(t):
            e = np.exp(-d * t)
            return np.column_stack([np.ones(t.size), e * np.sin(w * t), e * np.cos(w * t)])

        coef, *_ = np.linalg.lstsq(basis(np.arange(-L, 0, dtype=float)), y, rcond=None)
        Hg = basis(np.arange(0, gap, dtype=float))
        self.buf = np.concatenate([self.buf, Hg @ coef])
        self.filled = np.concatenate([self.filled, np.ones(gap, dtype=bool)])
        self.bad = np.concatenate([self.bad, np.zeros(gap, dtype=bool)])
        self.c["filled_samples"] += gap

    def _publish(self, index: int, window: slice | None, now: float) -> None:
        if window is None:
            accel, sigma, amp, flags = 0.0, math.inf, 0.0, OutputFlags.WARMING_UP
        else:
            r = self.est.estimate(self.buf[window])
            accel, sigma, amp = r.acceleration, r.sigma_acceleration, r.amplitude
            flags = OutputFlags.TRACKING
            if self.filled[window].any():
                flags |= OutputFlags.GAP_DEGRADED
            if self.bad[window].any():
                flags |= OutputFlags.FAULT
        if window is not None and flags != OutputFlags.TRACKING:
            self.c["outputs_degraded"] += 1
        frame = Output(self.seq & 0xFFFF_FFFF, index & 0xFFFF_FFFF,
                       int(round(accel * 1e9)) if math.isfinite(accel) else 0,
                       sigma if math.isfinite(sigma) else 0.0, amp, int(flags))
        self.wire += encode_serial(frame)
        for k, v in (("seq", self.seq), ("epoch", self.epoch), ("index", index),
                     ("accel", accel), ("sigma", sigma), ("amp", amp), ("flags", int(flags)),
                     ("t", now)):
            self.out[k].append(v)
        self.seq += 1
        self.c["outputs"] += 1
        if self.on_output is not None:
            self.on_output(frame, self)

    def result(self, decoder_stats: dict | None = None) -> HostResult:
        outs = {k: np.asarray(v) for k, v in self.out.items()}
        return HostResult(outs, bytes(self.wire), dict(self.c), decoder_stats or {},
                          list(self.lost), np.asarray(self.arrivals, dtype=float).reshape(-1, 4),
                          list(self.link_losses), list(self.no_data), self.info)


# -- the host side of the demo and the bench ---------------------------------------------
def run_host(endpoint: tuple, config, stop: threading.Event, *, output_rate: float = 100.0,
             on_output=None, on_tick=None, tick_period: float = 1.0,
             open_timeout: float = 10.0) -> HostResult:
    """Read the device at ``endpoint`` until ``stop`` is set; returns the HostResult.

    ``endpoint``: ``("serial", path)`` (pyserial), ``("slcan", path)`` (stock python-can
    ``slcan`` interface) or ``("bus", bus)`` (any python-can bus). Link failures are
    survived: the port is reopened (at the same path) until ``stop``. ``on_tick(host)``
    is called every ``tick_period`` s (the demo's live line).
    """
    host = InterimHost(config, output_rate, on_output)
    kind = endpoint[0]
    if kind == "serial":
        stats = _serial_loop(endpoint[1], host, stop, on_tick, tick_period, open_timeout)
    elif kind in ("slcan", "bus"):
        stats = _can_loop(endpoint, host, stop, on_tick, tick_period, open_timeout, config)
    else:
        raise ValueError(f"endpoint {endpoint!r}: choose serial, slcan or bus")
    return host.result(stats)


def _serial_loop(path, host, stop, on_tick, tick_period, open_timeout):
    import serial

    decoder = SerialDecoder()
    total = {}
    next_tick = time.monotonic() + tick_period
    port = None
    deadline = time.monotonic() + open_timeout
    while not stop.is_set():
        if port is None:
            try:
                port = serial.Serial(path, timeout=0.01)
                port.write(encode_serial(Request(1)))  # ask for DeviceInfo at once
            except (serial.SerialException, OSError):
                port = None
                if time.monotonic() > deadline and host.info is None:
                    raise ValueError(f"{path}: cannot open the device's port") from None
                time.sleep(0.02)
                continue
        try:
            data = port.read(max(1, port.in_waiting))
        except (serial.SerialException, OSError):
            now = time.monotonic()
            host.link_lost(now)
            _add(total, decoder.stats.as_dict())
            decoder = SerialDecoder()
            with contextlib.suppress(Exception):
                port.close()
            port = None
            continue
        now = time.monotonic()
        if data:
            for item in decoder.feed(data):
                host.feed(item, now)
        host.tick(now)
        if on_tick is not None and now >= next_tick:
            next_tick += tick_period
            on_tick(host)
    if port is not None:
        port.close()
    _add(total, decoder.stats.as_dict())
    return total


def _can_loop(endpoint, host, stop, on_tick, tick_period, open_timeout, config):
    import can

    p = config.protocol
    layout = CanLayout(p.can_base_id, p.can_extended_id)
    total = {}
    next_tick = time.monotonic() + tick_period
    bus = None if endpoint[0] == "slcan" else endpoint[1]
    decoder = CanDecoder(layout)
    deadline = time.monotonic() + open_timeout
    errors = (can.CanError, OSError, ValueError, IndexError)
    request = [to_can_message(f) for f in encode_can(Request(1), 0, layout)]
    sent_request = False
    while not stop.is_set():
        if bus is None:
            try:
                bus = can.Bus(interface="slcan", channel=endpoint[1], sleep_after_open=0)
                sent_request = False
            except errors:
                bus = None
                if time.monotonic() > deadline and host.info is None:
                    raise ValueError(f"{endpoint[1]}: cannot open the slcan adapter") from None
                time.sleep(0.02)
                continue
        try:
            if not sent_request:
                for m in request:
                    bus.send(m)
                sent_request = True
            msg = bus.recv(timeout=0.01)
        except errors:
            host.link_lost(time.monotonic())
            _add(total, decoder.stats.as_dict())
            decoder = CanDecoder(layout)
            with contextlib.suppress(Exception):
                bus.shutdown()
            bus = None
            continue
        now = time.monotonic()
        if msg is not None:
            for item in decoder.feed(msg):
                host.feed(item, now)
                if isinstance(item, DeviceInfo) and item.flags & InfoFlags.BOOT:
                    decoder.reset()
        host.tick(now)
        if on_tick is not None and now >= next_tick:
            next_tick += tick_period
            on_tick(host)
    if bus is not None and endpoint[0] == "slcan":
        with contextlib.suppress(Exception):
            bus.shutdown()
    _add(total, decoder.stats.as_dict())
    return total


def _add(total: dict, d: dict) -> None:
    for k, v in d.items():
        total[k] = total.get(k, 0) + v
