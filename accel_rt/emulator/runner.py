"""The emulator's main loop: units from the Device, encoded, faulted, paced, sent.

Pacing ``"realtime"``: each transmission goes out at its absolute deadline
``mono0 + unit.deadline`` (``time.monotonic``; never a sum of sleeps, so no drift), while
the transport's input (slcan commands, host Requests) is served in the waits. Physics and
framing run ahead in a producer thread (bounded queue, ~0.5 s), and the interpreter's
switch interval is lowered to 0.2 ms for the run so that the sender gets the GIL back
quickly. Pacing ``"fast"``: no waiting; writes block until the transport accepts them.

Lateness (send time − deadline) of every sample transmission is kept: the
:class:`PacingReport` gives the achieved sample rate and the jitter percentiles.
"""

from __future__ import annotations

import collections
import contextlib
import math
import queue
import random
import sys
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np

from firmware_protocol import (
    CanEncoder,
    CanFrame,
    CanLayout,
    InfoFlags,
    encode_serial,
)

from .device import LOST, Device, Unit
from .scenario import Scenario
from .transports import FD_LENGTHS
from .truth import Truth

__all__ = ["Emulator", "PacingReport", "SerialLink", "CanLink"]


class SerialLink:
    """Frames → serial bytes, with the unit's faults applied to the encoding."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario

    def encode(self, unit: Unit, truth: Truth) -> bytes:
        out = bytearray()
        for f in unit.frames:
            raw = bytearray(encode_serial(f))
            dup = False
            for kind, seed, ev, _n in unit.faults:
                rng = random.Random(seed)
                if kind == "bit_flip":
                    bits = self.scenario.fault("bit_flip").option("bits")
                    for b in rng.sample(range(len(raw) * 8), min(bits, len(raw) * 8)):
                        raw[b // 8] ^= 1 << (b % 8)
                    truth.set_event(ev, wire_bytes=len(raw))
                elif kind == "dropped_bytes":
                    k = rng.randint(1, self.scenario.fault("dropped_bytes").option("max_bytes"))
                    for _ in range(min(k, len(raw) - 1)):
                        del raw[rng.randrange(len(raw))]
                    truth.set_event(ev, wire_bytes=len(raw))
                elif kind == "drop_frame":
                    raw = bytearray()
                elif kind == "duplicate_frame":
                    dup = True
            out += raw
            if dup:
                out += raw
        for kind, seed, ev, nbytes in unit.faults:
            if kind == "garbage":
                rng = random.Random(seed)
                junk = bytes(rng.randrange(256) for _ in range(nbytes))
                truth.set_event(ev, wire_bytes=len(junk))
                out += junk
        return bytes(out)


class CanLink:
    """Frames → CAN messages (E2E counters kept across the run), with faults applied."""

    def __init__(self, scenario: Scenario, fd: bool, layout: CanLayout) -> None:
        self.scenario = scenario
        self.fd = fd
        self.layout = layout
        self.encoder = CanEncoder(layout, fd)

    def reset(self) -> None:
        """A reboot restarts the E2E counters."""
        self.encoder = CanEncoder(self.layout, self.fd)

    def encode(self, unit: Unit, truth: Truth) -> list[CanFrame]:
        out: list[CanFrame] = []
        for f in unit.frames:
            msgs = self.encoder.encode(f)
            for kind, seed, _ev, _ in unit.faults:
                rng = random.Random(seed)
                if kind == "bit_flip":
                    bits = self.scenario.fault("bit_flip").option("bits")
                    m = msgs[0]
                    data = bytearray(m.data)
                    for b in rng.sample(range(len(data) * 8), min(bits, len(data) * 8)):
                        data[b // 8] ^= 1 << (b % 8)
                    msgs = [m._replace(data=bytes(data))] + msgs[1:]
                elif kind == "dropped_bytes":  # a short DLC: the bus carries fewer bytes
                    m = msgs[0]
                    k = rng.randint(1, self.scenario.fault("dropped_bytes").option("max_bytes"))
                    n = len(m.data)
                    if m.is_fd:
                        shorter = [x for x in FD_LENGTHS if x < n]
                        n = shorter[max(0, len(shorter) - k)]
                    else:
                        n = max(0, n - k)
                    msgs = [m._replace(data=m.data[:n])] + msgs[1:]
                elif kind == "drop_frame":
                    msgs = []
                elif kind == "duplicate_frame":
                    msgs = msgs + msgs
            out += msgs
        for kind, seed, ev, nbytes in unit.faults:
            if kind == "garbage":  # foreign ids on a shared bus: ids past our 16
                rng = random.Random(seed)
                count = max(1, nbytes // 8)
                span = (1 << 29 if self.layout.extended_id else 1 << 11) - 1
                for _ in range(count):
                    cid = rng.choice(
                        [
                            i
                            for i in (rng.randrange(span + 1) for _ in range(8))
                            if not 0 <= i - self.layout.base_id < 16
                        ]
                        or [0]
                    )
                    out.append(
                        CanFrame(
                            cid,
                            bytes(rng.randrange(256) for _ in range(8)),
                            False,
                            self.layout.extended_id,
                        )
                    )
                truth.set_event(ev, messages=count)
        return out


@dataclass
class PacingReport:
    """What the sender achieved: rate, lateness (jitter), deliveries."""

    pacing: str
    samples_sent: int = 0
    units_sent: int = 0
    units_undelivered: int = 0
    samples_undelivered: int = 0
    requests: int = 0
    nominal_rate: float = 0.0
    achieved_rate: float = 0.0
    wall_time: float = 0.0
    lateness: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mono0: float = 0.0
    host_attached: bool | None = None  # None: not waited for (no_wait, or a bus)
    host_wait: float = 0.0  # s spent waiting for the host before power-up
    started: bool = False  # the device powered up (False: stopped or gave up waiting)
    stopped: bool = False  # ended by the stop event before the scenario's end

    @property
    def rate_error(self) -> float:
        """(achieved − nominal) / nominal."""
        return self.achieved_rate / self.nominal_rate - 1.0 if self.nominal_rate else math.nan

    def jitter(self) -> dict:
        x = self.lateness
        if x.size == 0:
            return {}
        return {
            "mean": float(x.mean()),
            "p50": float(np.percentile(x, 50)),
            "p99": float(np.percentile(x, 99)),
            "p999": float(np.percentile(x, 99.9)),
            "max": float(x.max()),
            "std": float(x.std()),
        }

    def summary(self) -> str:
        j = self.jitter()
        s = (
            f"{self.samples_sent} samples in {self.units_sent} transmissions, "
            f"{self.wall_time:.2f} s"
        )
        if self.pacing == "realtime" and j:
            s += (
                f"; rate {self.achieved_rate:.3f}/s vs nominal {self.nominal_rate:.3f}/s "
                f"({self.rate_error * 100:+.4f} %); lateness p50 {j['p50'] * 1e6:.0f} µs, "
                f"p99 {j['p99'] * 1e6:.0f} µs, max {j['max'] * 1e6:.0f} µs"
            )
        if self.samples_undelivered:
            s += f"; {self.samples_undelivered} samples found no host"
        return s


class Emulator:
    """The emulated accelerometer on one transport.

    ``Emulator(scenario, transport, pacing="realtime", truth=Truth(...))``; ``run(stop=)``
    runs the scenario (or until ``stop`` is set) and returns a :class:`PacingReport`.
    ``wait_for_host`` s: the device powers up when the host opens the port (serial pty:
    slave opened; slcan: channel opened) or after that many seconds anyway (0: at once;
    ``math.inf``: until a host comes or ``stop`` is set). With ``give_up=True`` a device
    whose host did not come within ``wait_for_host`` s never powers up: ``run`` returns at
    once with ``report.started`` False and ``report.host_attached`` False. The wait
    watches ``stop`` (every 50 ms), so a stop request ends it promptly.
    """

    def __init__(
        self,
        scenario: Scenario,
        transport,
        *,
        pacing: str = "realtime",
        truth: Truth | None = None,
        wait_for_host: float = 30.0,
        give_up: bool = False,
        lookahead: float = 0.5,
    ) -> None:
        if pacing not in ("realtime", "fast"):
            raise ValueError(f"pacing = {pacing!r}: choose realtime or fast")
        self.scenario = scenario
        self.transport = transport
        self.pacing = pacing
        self.truth = truth if truth is not None else Truth(scenario)
        self.wait_for_host = wait_for_host
        self.give_up = give_up
        self.device = Device(scenario, transport.max_per_unit, self.truth)
        if transport.kind == "serial":
            self.link = SerialLink(scenario)
        else:
            p = scenario.config.protocol
            fd = p.can_fd if transport.fd is None else transport.fd
            self.link = CanLink(scenario, fd, transport.layout or p.can_layout())
        frame_period = self.device.per * self.device.dt
        self._qsize = max(64, int(lookahead / frame_period))
        self.report = PacingReport(pacing, nominal_rate=1.0 / self.device.dt)
        self.started = threading.Event()
        self._next_index = 0
        self._epoch = 0
        self._boot_sent = -1  # epoch whose BOOT DeviceInfo has gone out

    # -- producer ------------------------------------------------------------------------
    def _produce(self, q: queue.Queue, stop: threading.Event) -> None:
        try:
            for unit in self.device.units():
                while not stop.is_set():
                    try:
                        q.put(unit, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
        except BaseException as exc:  # pragma: no cover - surfaced in run()
            q.put(exc)

    # -- sending -------------------------------------------------------------------------
    def _reply_info(self) -> None:
        flags = InfoFlags.REPLY
        if self._boot_sent != self._epoch:  # "BOOT: first DeviceInfo since reset"
            flags |= InfoFlags.BOOT
            self._boot_sent = self._epoch
        info = self.device.device_info(flags, self._next_index)
        self.transport.send(self.link.encode(Unit(0.0, [info]), self.truth), False)
        self.report.requests += 1

    def _wait_until(self, target: float) -> None:
        # poll() rounds its timeout up to whole milliseconds: poll for the coarse part of
        # the wait, sleep (nanosleep) for the last stretch.
        while True:
            delay = target - time.monotonic()
            if delay <= 0:
                return
            if delay > 0.0025:
                reqs = self.transport.service(min(delay - 0.002, 0.005))
            else:
                reqs = self.transport.service(0.0)
                delay = target - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            for _ in reqs:
                self._reply_info()

    def _await_host(self, stop: threading.Event, timeout: float) -> bool:
        """Wait up to ``timeout`` s for the host, looking at ``stop`` every 50 ms."""
        deadline = time.monotonic() + timeout
        while not stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            if self.transport.wait_for_host(min(0.05, remaining)):
                return True
        return False

    def run(self, stop: threading.Event | None = None) -> PacingReport:
        stop = stop or threading.Event()
        tr, rep, truth = self.transport, self.report, self.truth
        realtime = self.pacing == "realtime"
        if self.wait_for_host > 0:
            t_wait = time.monotonic()
            rep.host_attached = self._await_host(stop, self.wait_for_host)
            rep.host_wait = time.monotonic() - t_wait
            if stop.is_set() or (self.give_up and not rep.host_attached):
                rep.stopped = stop.is_set()
                return rep
        rep.started = True
        old_switch = sys.getswitchinterval()
        q: queue.Queue = queue.Queue(maxsize=self._qsize)
        producer = threading.Thread(
            target=self._produce, args=(q, stop), daemon=True, name="emulator-physics"
        )
        if realtime:
            sys.setswitchinterval(2e-4)
            producer.start()
            # let the producer fill part of its lookahead before the clock starts
            t_fill = time.monotonic() + 0.2
            while q.qsize() < self._qsize // 2 and time.monotonic() < t_fill:
                time.sleep(0.005)
            units = None
        else:
            units = self.device.units()
        mono0 = time.monotonic() + 0.001
        rep.mono0 = mono0
        truth.meta["mono0"] = mono0
        truth.meta["delta0_true"] = self.device.dt
        self.started.set()
        late: list[float] = []
        recent: collections.deque = collections.deque(maxlen=4096)
        self._last_slot_sent = 0
        first_send = last_send = None
        first_slot = last_slot = None
        try:
            while not stop.is_set():
                if units is None:
                    try:
                        unit = q.get(timeout=1.0)
                    except queue.Empty:
                        continue
                    if isinstance(unit, BaseException):
                        raise unit
                else:
                    unit = next(units)
                if unit.control == "end":
                    if realtime:
                        self._wait_until(mono0 + unit.deadline)
                    self._last_slot_sent = truth.cols["t"].n
                    break
                target = mono0 + unit.deadline
                if realtime:
                    self._wait_until(target)
                elif unit.control or (unit.n and not tr.host_attached()):
                    for _ in tr.service(0):
                        self._reply_info()
                if unit.control == "disconnect":
                    self._in_flight(tr.disconnect(), recent)
                    continue
                if unit.control == "reconnect":
                    tr.reconnect()
                    if not realtime and self.wait_for_host > 0:
                        self._await_host(stop, self.wait_for_host)
                    continue
                if unit.epoch != self._epoch:  # the device rebooted
                    self._epoch = unit.epoch
                    self._next_index = 0
                    if self.transport.kind == "can":
                        self.link.reset()
                if unit.info and unit.frames and unit.frames[0].flags & InfoFlags.BOOT:
                    if self._boot_sent == self._epoch:  # a Reply already carried BOOT
                        unit.frames = [replace(unit.frames[0], flags=0)]
                    self._boot_sent = self._epoch
                if not unit.frames and not unit.faults:
                    continue
                wire = self.link.encode(unit, truth)
                delivered = tr.send(wire, not realtime) if wire else True
                if delivered and wire:
                    recent.append((self._wire_len(wire), unit))
                now = time.monotonic()
                if unit.n:
                    self._last_slot_sent = unit.slot0 + unit.n
                    self._next_index = unit.frames[0].first_index + unit.n
                    if delivered:
                        rep.samples_sent += unit.n
                        rep.units_sent += 1
                        late.append(now - target)
                        if first_send is None:
                            first_send, first_slot = now, unit.slot0 + unit.n
                        last_send, last_slot = now, unit.slot0 + unit.n
                    else:
                        rep.units_undelivered += 1
                        rep.samples_undelivered += unit.n
                        self._mark_undelivered(unit)
                elif unit.faults and not delivered:
                    for _, _, ev, _ in unit.faults:
                        truth.set_event(ev, delivered=False)
        finally:
            rep.stopped = stop.is_set()  # asked to stop: end now, no draining
            stop.set()
            sys.setswitchinterval(old_switch)
            if producer.is_alive():
                producer.join(timeout=2.0)
            with contextlib.suppress(Exception):
                # let the host read the tail before anyone closes (not when told to stop)
                if not rep.stopped:
                    tr.drain(1.0)
        rep.wall_time = time.monotonic() - mono0
        rep.lateness = np.asarray(late)
        if first_send is not None and last_send > first_send:
            rep.achieved_rate = (
                (last_slot - first_slot) / (last_send - first_send)
                if realtime
                else rep.samples_sent / max(rep.wall_time, 1e-9)
            )
        truth.meta["pacing"] = {
            "achieved_rate": rep.achieved_rate,
            "nominal_rate": rep.nominal_rate,
            **rep.jitter(),
        }
        self._mark_not_sent()
        return rep

    def _wire_len(self, wire) -> int:
        return self.transport.wire_size(wire)

    def _in_flight(self, pending, recent) -> None:
        """The newest ``pending`` bytes died with the closed pty: mark their samples."""
        if not pending or not isinstance(pending, int):
            recent.clear()
            return
        while recent and pending > 0:
            nbytes, unit = recent.pop()
            pending -= nbytes
            if unit.n and self.truth.record:
                seg = self.truth.cols["status"].a[unit.slot0 : unit.slot0 + unit.n]
                seg[seg == LOST["sent"]] = LOST["in_flight"]
            for _, _, ev, _ in unit.faults:
                self.truth.set_event(ev, delivered=False)
        recent.clear()

    def _mark_undelivered(self, unit: Unit) -> None:
        st = self.truth.cols["status"].a if self.truth.record else None
        if st is not None:
            seg = st[unit.slot0 : unit.slot0 + unit.n]
            seg[seg == LOST["sent"]] = LOST["no_host"]
        for _, _, ev, _ in unit.faults:
            self.truth.set_event(ev, delivered=False)

    def _mark_not_sent(self) -> None:
        """Slots generated but never transmitted (the run was stopped early)."""
        if not self.truth.record:
            return
        last = self.truth.cols["t"].n
        st = self.truth.cols["status"].a
        # slots past the last one handed to the transport
        sent_upto = self._sent_upto()
        if sent_upto < last:
            seg = st[sent_upto:last]
            seg[seg == LOST["sent"]] = LOST["not_sent"]

    def _sent_upto(self) -> int:
        return self._last_slot_sent
