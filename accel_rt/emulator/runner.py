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
import heapq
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
    check_can_id_blocks,
    encode_serial,
    sensor_base_id,
)

from ..config import ConfigError
from .device import LOST, Device, Unit
from .scenario import Scenario, sensor_axes, sensor_scenario
from .transports import FD_LENGTHS
from .truth import Truth, TruthData, combine_truths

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

    def __init__(self, scenario: Scenario, fd: bool, layout: CanLayout, link_blocks=None) -> None:
        self.scenario = scenario
        self.fd = fd
        self.layout = layout
        self.encoder = CanEncoder(layout, fd)
        # garbage ids avoid every sensor block of the bus (default: this one)
        self._own_bases = [b.base_id for b in (link_blocks or [layout])]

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
                            if not any(0 <= i - b < 16 for b in self._own_bases)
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
    #: per sensor of the link: samples_sent, units_sent, requests (answered)
    sensors: list = field(default_factory=list)
    requests_ignored: int = 0  # Requests to a sensor id the link does not have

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

    Several sensors (``scenario.sensors.count`` N > 1, ``accel-rt emulate --sensors N``):
    one :class:`Device` per sensor on the one transport, each from its own
    :func:`~accel_rt.emulator.scenario.sensor_scenario` (physics, seed, serial, faults),
    with its own sample index, DeviceInfo, BOOT and E2E counters; their transmissions are
    merged in deadline order (ties in bus priority: sensor id on serial, base id on CAN),
    as a multiplexed link carries them. Serial frames of sensor k carry sensor id k; on
    CAN sensor k has its own id block (``can_layouts``). A Request of sensor k is answered
    by sensor k only. ``devices``, ``links``, ``truths`` are per sensor; ``device``,
    ``link``, ``truth`` are sensor 0's; ``truth_data()`` all sensors' with a sensor column.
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
        n = scenario.sensors.count
        self.scenarios = [scenario] if n == 1 else [sensor_scenario(scenario, k) for k in range(n)]
        self.truths = [self.truth] + [
            Truth(sc, record=self.truth.record) for sc in self.scenarios[1:]
        ]
        self.devices = [
            Device(sc, transport.max_per_unit, tr)
            for sc, tr in zip(self.scenarios, self.truths, strict=True)
        ]
        self.device = self.devices[0]
        self.can_layouts: list[CanLayout] = []
        if transport.kind == "serial":
            self.links = [SerialLink(sc) for sc in self.scenarios]
        else:
            p = scenario.config.protocol
            fd = p.can_fd if transport.fd is None else transport.fd
            self.can_layouts = can_layouts(scenario, transport.layout or p.can_layout())
            self.links = [
                CanLink(sc, fd, lay, self.can_layouts)
                for sc, lay in zip(self.scenarios, self.can_layouts, strict=True)
            ]
            if hasattr(transport, "listen"):
                transport.listen(self.can_layouts)
        self.link = self.links[0]
        # ties between sensors' transmissions go in bus priority order
        self._priority = (
            sorted(range(n), key=lambda k: (self.can_layouts[k].base_id, k))
            if self.can_layouts
            else list(range(n))
        )
        frame_period = self.device.per * self.device.dt
        self._qsize = max(64, int(n * lookahead / frame_period))
        self.report = PacingReport(pacing, nominal_rate=1.0 / self.device.dt)
        self.report.sensors = [dict(samples_sent=0, units_sent=0, requests=0) for _ in range(n)]
        self.started = threading.Event()
        self._next_index = [0] * n
        self._epoch = [0] * n
        self._boot_sent = [-1] * n  # per sensor: epoch whose BOOT DeviceInfo has gone out
        self._last_slot_sent = [0] * n

    # -- several sensors -----------------------------------------------------------------
    def sensor_info(self) -> list[dict]:
        """What each sensor of the link is: id, serial, f, ξ, noise, axis, CAN base id."""
        axes = sensor_axes(self.scenario)
        out = []
        for k, sc in enumerate(self.scenarios):
            inst = sc.config.instrument
            row = dict(
                sensor=k,
                serial=sc.device_serial,
                frequency_hz=inst.frequency_hz,
                xi=inst.xi,
                sigma_white=sc.noise.sigma_white,
                sigma_ar1=sc.noise.sigma_ar1,
                rho=sc.noise.rho,
                axis=list(axes[k]),
                seed=sc.seed,
                acceleration0=float(self.devices[k].physics.profile.value_at(0.0)),
            )
            if self.can_layouts:
                row.update(
                    can_base_id=self.can_layouts[k].base_id,
                    can_extended_id=self.can_layouts[k].extended_id,
                )
            out.append(row)
        return out

    def truth_data(self) -> TruthData:
        """Every sensor's truth in one table (a ``sensor`` column; events with ``sensor``)."""
        data = combine_truths([t.data() for t in self.truths], self.sensor_info())
        p = self.scenario.profile
        data.meta["acceleration_vector"] = dict(  # A(t): physics.acceleration_vector
            direction=list(self.scenario.sensors.direction),
            value=p.value,
            steps=[list(x) for x in p.steps],
            ramps=[list(x) for x in p.ramps],
            csv=p.csv,
            vector=list(p.vector),
            vector_steps=[list(x) for x in p.vector_steps],
            vector_ramps=[list(x) for x in p.vector_ramps],
        )
        return data

    def _units(self):
        """Every sensor's units in deadline order; the link's control units once."""
        if len(self.devices) == 1:
            yield from self.device.units()
            return
        end = 0.0
        streams = [self.devices[k].units() for k in self._priority]
        for u in heapq.merge(*streams, key=lambda u: u.deadline):
            if u.control == "end":
                end = max(end, u.deadline)
                continue
            if u.control and u.sensor != 0:  # each sensor knows the link's state; one acts
                continue
            yield u
        yield Unit(end, control="end")

    # -- producer ------------------------------------------------------------------------
    def _produce(self, q: queue.Queue, stop: threading.Event) -> None:
        try:
            for unit in self._units():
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
    def _reply_info(self, request=None) -> None:
        """Sensor k's DeviceInfo for a Request of sensor k (another id: no sensor answers)."""
        k = getattr(request, "sensor", 0)
        if not 0 <= k < len(self.devices):
            self.report.requests_ignored += 1
            return
        flags = InfoFlags.REPLY
        if self._boot_sent[k] != self._epoch[k]:  # "BOOT: first DeviceInfo since reset"
            flags |= InfoFlags.BOOT
            self._boot_sent[k] = self._epoch[k]
        info = self.devices[k].device_info(flags, self._next_index[k])
        wire = self.links[k].encode(Unit(0.0, [info], sensor=k), self.truths[k])
        self.transport.send(wire, False)
        self.report.requests += 1
        self.report.sensors[k]["requests"] += 1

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
            for r in reqs:
                self._reply_info(r)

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
            units = self._units()
        mono0 = time.monotonic() + 0.001
        rep.mono0 = mono0
        truth.meta["mono0"] = mono0
        truth.meta["delta0_true"] = self.device.dt
        self.started.set()
        late: list[float] = []
        recent: collections.deque = collections.deque(maxlen=4096 * len(self.devices))
        self._last_slot_sent = [0] * len(self.devices)
        per_sensor = rep.sensors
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
                    self._last_slot_sent = [t.cols["t"].n for t in self.truths]
                    break
                target = mono0 + unit.deadline
                if realtime:
                    self._wait_until(target)
                elif unit.control or (unit.n and not tr.host_attached()):
                    for r in tr.service(0):
                        self._reply_info(r)
                if unit.control == "disconnect":
                    self._in_flight(tr.disconnect(), recent)
                    continue
                if unit.control == "reconnect":
                    tr.reconnect()
                    if not realtime and self.wait_for_host > 0:
                        self._await_host(stop, self.wait_for_host)
                    continue
                k = unit.sensor
                if unit.epoch != self._epoch[k]:  # the device rebooted
                    self._epoch[k] = unit.epoch
                    self._next_index[k] = 0
                    if self.transport.kind == "can":
                        self.links[k].reset()
                if unit.info and unit.frames and unit.frames[0].flags & InfoFlags.BOOT:
                    if self._boot_sent[k] == self._epoch[k]:  # a Reply already carried BOOT
                        unit.frames = [replace(unit.frames[0], flags=0)]
                    self._boot_sent[k] = self._epoch[k]
                if not unit.frames and not unit.faults:
                    continue
                wire = self.links[k].encode(unit, self.truths[k])
                delivered = tr.send(wire, not realtime) if wire else True
                if delivered and wire:
                    recent.append((self._wire_len(wire), unit))
                now = time.monotonic()
                if unit.n:
                    self._last_slot_sent[k] = unit.slot0 + unit.n
                    self._next_index[k] = unit.frames[0].first_index + unit.n
                    if delivered:
                        rep.samples_sent += unit.n
                        rep.units_sent += 1
                        per_sensor[k]["samples_sent"] += unit.n
                        per_sensor[k]["units_sent"] += 1
                        late.append(now - target)
                        if k == 0:  # the rate is per sensor: sensor 0's
                            if first_send is None:
                                first_send, first_slot = now, unit.slot0 + unit.n
                            last_send, last_slot = now, unit.slot0 + unit.n
                    else:
                        rep.units_undelivered += 1
                        rep.samples_undelivered += unit.n
                        self._mark_undelivered(unit)
                elif unit.faults and not delivered:
                    for _, _, ev, _ in unit.faults:
                        self.truths[k].set_event(ev, delivered=False)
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
                else per_sensor[0]["samples_sent"] / max(rep.wall_time, 1e-9)
            )
        for t in self.truths:
            t.meta["mono0"] = mono0
            t.meta["delta0_true"] = self.devices[0].dt
            t.meta["pacing"] = {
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
            truth = self.truths[unit.sensor]
            if unit.n and truth.record:
                seg = truth.cols["status"].a[unit.slot0 : unit.slot0 + unit.n]
                seg[seg == LOST["sent"]] = LOST["in_flight"]
            for _, _, ev, _ in unit.faults:
                truth.set_event(ev, delivered=False)
        recent.clear()

    def _mark_undelivered(self, unit: Unit) -> None:
        truth = self.truths[unit.sensor]
        st = truth.cols["status"].a if truth.record else None
        if st is not None:
            seg = st[unit.slot0 : unit.slot0 + unit.n]
            seg[seg == LOST["sent"]] = LOST["no_host"]
        for _, _, ev, _ in unit.faults:
            truth.set_event(ev, delivered=False)

    def _mark_not_sent(self) -> None:
        """Slots generated but never transmitted (the run was stopped early)."""
        for k, truth in enumerate(self.truths):
            if not truth.record:
                continue
            last = truth.cols["t"].n
            st = truth.cols["status"].a
            # slots past the last one handed to the transport
            sent_upto = self._last_slot_sent[k]
            if sent_upto < last:
                seg = st[sent_upto:last]
                seg[seg == LOST["sent"]] = LOST["not_sent"]


def can_layouts(scenario: Scenario, first: CanLayout) -> list[CanLayout]:
    """Sensor k's CAN id block: ``[sensors] can_base_ids[k]``, or ``first``'s base +
    0x10·k (SPEC.md §4.1's allocation); checked not to overlap and to fit the id space."""
    n = scenario.sensors.count
    bases = scenario.sensors.can_base_ids or tuple(
        sensor_base_id(k, first.base_id) for k in range(n)
    )
    layouts = [CanLayout(b, first.extended_id) for b in bases]
    if n > 1:
        try:
            check_can_id_blocks(layouts, [f"sensor {k}" for k in range(n)])
        except ValueError as exc:
            raise ConfigError(f"CAN base ids: {exc}") from None
    return layouts
