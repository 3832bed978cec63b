"""CAN source: any python-can interface, hardware-filtered to the protocol's sensor ids.

``python-can``'s own command-line conventions (``-i/-c/-b/--fd/--bus-kwargs``) come from
``can.cli`` (see ``accel_rt.commands.run``). Receive errors never end the loop: they
raise ``LinkError`` and the runtime reopens the bus with backoff (python-can's Notifier
thread would die instead).
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import can

from firmware_protocol import (
    CAN_MESSAGES,
    DEFAULT_LAYOUT,
    CanDecoder,
    CanEncoder,
    CanLayout,
    Request,
)

from ..interfaces import SourceBase
from .serial_source import LinkError
from .slcan import send_messages

__all__ = ["CanSource", "protocol_filters"]

_SENSOR_IDS = [m for m in CAN_MESSAGES if m.sender == "SENSOR"]


def protocol_filters(layout: CanLayout) -> list[dict]:
    """python-can ``can_filters`` passing only the sensor's messages of ``layout``."""
    mask = 0x1FFFFFFF if layout.extended_id else 0x7FF
    return [
        {"can_id": layout.arbitration_id(m), "can_mask": mask, "extended": layout.extended_id}
        for m in _SENSOR_IDS
    ]


class CanSource(SourceBase):
    """Receives CAN messages; ``decode`` turns them into frames (16-bit sample indices).
    A ``accel_rt.interfaces.Source``: no stream decoder to flush (a CAN message is whole).

    ``bus_factory()`` creates the bus (called again on reconnect); ``filters`` default to
    the protocol's sensor ids; ``max_batch`` messages are drained per read.
    """

    index_bits = 16
    kind = "can"

    def __init__(
        self,
        bus_factory,
        layout: CanLayout = DEFAULT_LAYOUT,
        fd: bool = False,
        filters: list[dict] | None = None,
        timeout: float = 0.02,
        max_batch: int = 4096,
        describe: str = "CAN bus",
    ) -> None:
        self.bus_factory = bus_factory
        self.layout = layout
        self.fd = fd
        self.filters = protocol_filters(layout) if filters is None else filters
        self.timeout = timeout
        self.max_batch = max_batch
        self.bus: Any = None
        self.decoder = CanDecoder(layout)
        self.encoder = CanEncoder(layout, fd)
        self.describe = describe
        self.receive_errors = 0
        self.bytes_in = 0  # our messages received (the runtime's stall check counts them)
        self.ids_seen: Counter = Counter()  # foreign ids received (software filtering)
        self._soft: list | None = None  # the filters we apply ourselves, if any

    def open(self) -> None:
        try:
            self.bus = self.bus_factory()
            self._soft = None
            if self.filters:
                if _software_filtering(self.bus):
                    # python-can would drop the foreign ids unseen inside recv(): filter
                    # here instead (the same rule, the same cost) and count them
                    self._soft = self.filters
                    self.bus.set_filters(None)
                else:
                    self.bus.set_filters(self.filters)  # in the kernel or the adapter
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            self.bus = None
            raise LinkError(f"cannot open {self.describe}: {exc}") from None

    def close(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:  # noqa: BLE001
                pass

    def read(self) -> list:
        bus = self.bus
        if bus is None:
            raise LinkError("bus closed")
        soft = self._soft
        try:
            msg = bus.recv(self.timeout)
            if msg is None:
                return []
            out = []
            seen = 0
            while True:
                seen += 1
                if soft is None or self._ours(msg, soft):
                    out.append(msg)
                if seen >= self.max_batch:
                    break
                msg = bus.recv(0.0)
                if msg is None:
                    break
            self.bytes_in += len(out)
            return out
        except Exception as exc:  # noqa: BLE001 - any receive failure: reconnect, never die
            self.receive_errors += 1
            raise LinkError(f"{self.describe} receive failed: {exc}") from None

    def _ours(self, msg, filters) -> bool:
        """python-can's filter rule (``BusABC._matches_filters``); a foreign id counted."""
        mid = msg.arbitration_id
        for f in filters:
            if "extended" in f and f["extended"] != msg.is_extended_id:
                continue
            if (f["can_id"] ^ mid) & f["can_mask"] == 0:
                return True
        if mid in self.ids_seen or len(self.ids_seen) < 256:
            self.ids_seen[mid] += 1
        return False

    def stall_text(self, kind: str, amount: float, seconds: float) -> str:
        """The runtime's stall sentence: our ids arrive but none decodes, or none of our
        ids arrive (with the foreign ids seen, when the filtering is ours to see them)."""
        ids = _id_ranges(f["can_id"] for f in self.filters) if self.filters else "any id"
        if kind == "garbage":
            return (
                f"frames with ids {ids} arrive on {self.describe} but none decodes as "
                f"accel-rt frames ({int(amount)} messages in {seconds:.0f} s): wrong "
                "CAN layout (base id, extended ids, FD) or protocol?"
            )
        if self._soft is None and self.filters:
            seen = "other ids are filtered out by the interface, not seen"
        elif self.ids_seen:
            top = sorted(self.ids_seen)[:12]
            more = ", …" if len(self.ids_seen) > len(top) else ""
            seen = "ids seen: " + ", ".join(f"0x{i:X}" for i in top) + more
        else:
            seen = "no other ids either"
        return f"no frames with ids {ids} on {self.describe} for {seconds:.0f} s ({seen})"

    def decode(self, messages) -> list:
        out = []
        feed = self.decoder.feed
        for m in messages:
            if m.is_error_frame:
                self.receive_errors += 1
            out += feed(m)
        return out

    def reset_decoder(self) -> None:
        self.decoder.reset()

    def send_frame(self, frame) -> None:
        bus = self.bus
        if bus is None:
            raise LinkError("bus closed")
        msgs = self.encoder.encode_messages(frame)
        try:  # the frame's messages with one drain where the bus can (slcan)
            send_messages(bus, msgs, timeout=0.1)
        except Exception as exc:  # noqa: BLE001
            raise LinkError(f"{self.describe} send failed: {exc}") from None

    def request_info(self) -> None:
        try:
            self.send_frame(Request())
        except LinkError:
            pass

    def link_stats(self) -> dict:
        s = self.decoder.stats
        return {
            "frames_ok": s.frames_ok,
            "crc_failures": s.bad_crc,
            "resyncs": s.counter_jumps + s.incomplete,
        }

    def decoder_stats(self) -> dict:
        d = self.decoder.stats.as_dict()
        d["receive_errors"] = self.receive_errors
        return d


def _software_filtering(bus) -> bool:
    """python-can applies this bus's filters in ``recv`` (virtual, slcan, …), not in the
    kernel or the adapter (socketcan, …): it has no ``_apply_filters`` of its own.

    ``BusABC._apply_filters`` is python-can's documented hook for interfaces that filter
    in the kernel or the hardware ("Extending the BusABC class", Internal API:
    https://python-can.readthedocs.io/en/stable/internal-api.html); python-can offers no
    public way to ask whether a bus overrides it, so we compare with the base's."""
    return (
        isinstance(bus, can.BusABC)
        and getattr(type(bus), "_apply_filters", None) is can.BusABC._apply_filters
    )


def _id_ranges(ids) -> str:
    """0x100–0x101, 0x105–0x107: sorted ids, consecutive runs joined."""
    ids = sorted(set(ids))
    parts = []
    i = 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        parts.append(f"0x{ids[i]:X}" if i == j else f"0x{ids[i]:X}–0x{ids[j]:X}")
        i = j + 1
    return ", ".join(parts)
