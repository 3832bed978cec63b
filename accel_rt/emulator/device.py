"""The device: physics → sample slots → protocol frames, with the fault plan applied.

``Device.units()`` yields what the sensor puts on its link, in deadline order, as
:class:`Unit` objects (logical frames plus the faults to apply to their encoding) and
control units (disconnect / reconnect). It is pure computation: no clock, no I/O, so the
same scenario and seed give the same units whatever the pacing or the transport. Every
injected fault, every kick and every lost sample is written to the :class:`Truth`.

Slot ``k`` is the k-th sampling instant since power-up (``k·δ0_true`` s); a boot
interrupts sampling for ``boot_time`` and restarts the wire index at 0 (a new *epoch*).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from firmware_protocol import DeviceInfo, InfoFlags, SampleBlock, SampleStatus

from .physics import Physics
from .scenario import FRAME_FAULTS, Scenario
from .truth import Truth

__all__ = ["Unit", "Device", "LOST", "INT32_MAX"]

INT32_MAX = 2**31 - 1

#: Truth codes for a sample slot (Truth.status).
LOST = {
    "sent": 0,
    "corrupted": 1,  # bit flip / dropped bytes: the frame reached the host damaged
    "dropped": 2,  # drop_frame: the frame never left the device
    "booting": 3,  # not sampled: the device was rebooting
    "disconnected": 4,  # sampled while the link was down
    "stalled": 5,  # stall with lose = true
    "no_host": 6,  # written while no host had the port open (set by the sender)
    "not_sent": 7,  # generated but the run ended first
    "in_flight": 8,  # written, but still in the pty's buffer when a disconnect closed it
}


@dataclass
class Unit:
    """One transmission: frames for the link, or a control action (``control`` set)."""

    deadline: float  # s of device-true time since power-up
    frames: list = field(default_factory=list)
    slot0: int = -1  # first sample slot carried (-1: none)
    n: int = 0
    epoch: int = 0
    faults: list = field(default_factory=list)  # (kind, seed, event id)
    control: str = ""  # "" | "disconnect" | "reconnect" | "end"
    info: bool = False


class _Schedule:
    """When a fault fires: scheduled times and/or a Poisson rate (drawn lazily)."""

    def __init__(self, spec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.times = list(spec.at)
        self._i = 0
        self._rng = rng
        self._next_random = rng.exponential(1.0 / spec.rate) if spec.rate > 0 else math.inf

    def due(self, t: float) -> int:
        """How many firing times are ≤ t (and consumes them)."""
        k = 0
        while self._i < len(self.times) and self.times[self._i] <= t:
            self._i += 1
            k += 1
        while self._next_random <= t:
            k += 1
            self._next_random += self._rng.exponential(1.0 / self.spec.rate)
        return k


class Device:
    """The emulated sensor for one scenario.

    ``max_per_unit`` is how many samples one transmission can carry (serial 256, CAN FD
    14, classic CAN 1); blocks are ``min(samples_per_frame, max_per_unit)`` samples.
    ``tail_guard`` s before the end no frame fault fires, so every loss is observable.
    """

    def __init__(
        self,
        scenario: Scenario,
        max_per_unit: int = 256,
        truth: Truth | None = None,
        block: int | None = None,
        tail_guard: float = 0.3,
    ) -> None:
        self.scenario = scenario
        cfg = scenario.config
        self.inst = cfg.instrument
        self.per = max(1, min(scenario.device.samples_per_frame, max_per_unit))
        self.truth = truth if truth is not None else Truth(scenario)
        self.rng = np.random.default_rng([scenario.seed, 1])  # faults: own stream
        self.physics = Physics(scenario, np.random.default_rng([scenario.seed, 0]))
        self.dt = self.physics.delta0_true
        # physics blocks hold whole frames, so frames are cut only by a status change
        self.block = block or self.per * max(1, math.ceil(0.05 / self.dt / self.per))
        self.tail_guard = tail_guard
        self.lsb = self.inst.angle_lsb
        self.serial = scenario.device_serial
        self.interval_ns = int(round(self.inst.delta0 * 1e9))
        self.lsb_frad = int(round(self.lsb * 1e15))
        self.schedules = {
            f.kind: _Schedule(f, np.random.default_rng([scenario.seed, 3, k]))
            for k, f in enumerate(scenario.faults)
        }
        self.frame_faults = [f for f in scenario.faults if f.kind in FRAME_FAULTS]
        self.epoch = 0
        self.index = 0  # wire index of the next sample

    # -- frames --------------------------------------------------------------------------
    def device_info(self, flags: int = 0, next_index: int | None = None) -> DeviceInfo:
        return DeviceInfo(
            self.serial,
            self.interval_ns,
            self.lsb_frad,
            1,
            flags,
            (self.index if next_index is None else next_index) & 0xFFFF_FFFF,
        )

    def _counts(self, angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = np.round(angle / self.lsb) if self.scenario.noise.quantize else angle / self.lsb
        sat = np.abs(c) > INT32_MAX
        return np.clip(c, -INT32_MAX, INT32_MAX).astype(np.int64), sat

    # -- the unit stream -----------------------------------------------------------------
    def units(self) -> Iterator[Unit]:
        sc = self.scenario
        dt = self.dt
        # an unbounded run (duration inf: `emulate --duration 0`) goes on until stopped
        end_slot = (
            int(math.floor(sc.duration / dt + 1e-9)) if math.isfinite(sc.duration) else math.inf
        )
        guard_t = sc.duration - self.tail_guard
        info_period = sc.device.info_period
        sched = self.schedules
        next_info = 0.0
        boot_until = 0.0  # sampling resumes at this time after a reboot
        pending_boot_info = True
        stall_until = -1.0
        stall_lose = False
        down_until = -1.0  # link down (disconnect) until
        reboot_after_down = False
        slot = 0
        truth = self.truth
        ts_on = sc.device.timestamps
        while slot < end_slot:
            nblk = min(self.block, end_slot - slot)
            pb = self.physics.block(nblk)
            counts, sat = self._counts(pb.angle)
            truth.add_block(pb, counts)
            k = 0
            while k < nblk:
                s = slot + k
                t = pb.t[k]
                # -- time-based faults due by now -----------------------------------
                for kind in ("reboot", "stall", "disconnect", "garbage"):
                    sch = sched.get(kind)
                    if sch is None or t < dt:
                        continue
                    for _ in range(sch.due(t)):
                        ev = truth.event(kind, s, t, self.epoch, self.index)
                        if kind == "reboot":
                            self._reboot(s, t)
                            boot_until = t + sc.device.boot_time
                            pending_boot_info = True
                        elif kind == "stall":
                            stall_until = t + sch.spec.option("duration")
                            stall_lose = sch.spec.option("lose")
                            truth.set_event(ev, duration=sch.spec.option("duration"))
                        elif kind == "disconnect":
                            d = sch.spec.option("duration")
                            down_until = t + d
                            reboot_after_down = sch.spec.option("reboot")
                            truth.set_event(ev, duration=d)
                            yield Unit(t, control="disconnect", epoch=self.epoch)
                        else:
                            lo, hi = sch.spec.option("min_bytes"), sch.spec.option("max_bytes")
                            nbytes = int(self.rng.integers(lo, hi + 1))
                            truth.set_event(ev, nbytes=nbytes)
                            yield Unit(
                                max(t, stall_until),
                                faults=[("garbage", int(self.rng.integers(2**31)), ev, nbytes)],
                                epoch=self.epoch,
                            )
                if down_until >= 0 and t >= down_until:
                    yield Unit(down_until, control="reconnect", epoch=self.epoch)
                    down_until = -1.0
                    if reboot_after_down:
                        self._reboot(s, t)
                        truth.event("reboot", s, t, self.epoch, 0, detail="after disconnect")
                        boot_until = t + sc.device.boot_time
                        pending_boot_info = True
                        reboot_after_down = False
                if t < boot_until:
                    truth.mark(s, 1, "booting")
                    k += 1
                    continue
                if pending_boot_info:
                    pending_boot_info = False
                    next_info = t + info_period
                    yield self._info_unit(t, InfoFlags.BOOT, down_until, stall_until)
                elif t >= next_info:
                    next_info += info_period
                    if next_info <= t:
                        next_info = t + info_period
                    yield self._info_unit(t, 0, down_until, stall_until)
                # -- one sample frame: up to `per` samples of equal status ----------
                n = min(self.per, nblk - k)
                st = sat[k]
                m = 1
                while m < n and sat[k + m] == st:
                    m += 1
                n = m
                # a boot, stall or disconnect boundary, or an info due, ends the frame early
                status = SampleStatus.VALID | (SampleStatus.SATURATED if st else 0)
                t_last = pb.t[k + n - 1]
                time_us = None
                if ts_on:
                    time_us = int(round((self.index * self.interval_ns) / 1000)) & 0xFFFF_FFFF
                block = SampleBlock(
                    self.index & 0xFFFF_FFFF,
                    tuple(int(c) for c in counts[k : k + n]),
                    int(status),
                    time_us,
                )
                truth.set_wire(s, n, self.epoch, self.index)
                unit = Unit(t_last, [block], s, n, self.epoch)
                self.index += n
                k += n
                if down_until >= 0:  # sampled while the link is down: lost
                    truth.mark(s, n, "disconnected")
                    continue
                if stall_until > t_last:
                    if stall_lose:
                        truth.mark(s, n, "stalled")
                        continue
                    unit.deadline = stall_until
                elif stall_until >= 0:
                    stall_until = -1.0
                if t_last < guard_t:
                    self._frame_faults(unit)
                yield unit
            slot += nblk
        truth.set_kicks(self.physics.kicks)
        yield Unit(sc.duration, control="end", epoch=self.epoch)

    def _info_unit(self, t: float, flags: int, down_until: float, stall_until: float) -> Unit:
        u = Unit(max(t, stall_until), [self.device_info(flags)], epoch=self.epoch, info=True)
        if down_until >= 0:
            u.frames = []  # link down: nobody hears it
        return u

    def _reboot(self, slot: int, t: float) -> None:
        self.epoch += 1
        self.index = 0

    def _frame_faults(self, unit: Unit) -> None:
        rng = self.rng
        for spec in self.frame_faults:
            kind = spec.kind
            fire = self.schedules[kind].due(unit.deadline)
            if spec.probability and rng.random() < spec.probability:
                fire += 1
            if not fire:
                continue
            ev = self.truth.event(
                kind, unit.slot0, unit.deadline, unit.epoch, unit.frames[0].first_index, n=unit.n
            )
            unit.faults.append((kind, int(rng.integers(2**31)), ev, 0))
            if kind == "drop_frame":
                self.truth.mark(unit.slot0, unit.n, "dropped")
            elif kind in ("bit_flip", "dropped_bytes"):
                self.truth.mark(unit.slot0, unit.n, "corrupted")
