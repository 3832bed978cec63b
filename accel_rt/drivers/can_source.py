"""CAN source: any python-can interface, hardware-filtered to the protocol's sensor ids.

``python-can``'s own command-line conventions (``-i/-c/-b/--fd/--bus-kwargs``) come from
``can.cli`` (see ``accel_rt.commands.run``). Receive errors never end the loop: they
raise ``LinkError`` and the runtime reopens the bus with backoff (python-can's Notifier
thread would die instead).
"""

from __future__ import annotations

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

from .serial_source import LinkError

__all__ = ["CanSource", "protocol_filters"]

_SENSOR_IDS = [m for m in CAN_MESSAGES if m.sender == "SENSOR"]


def protocol_filters(layout: CanLayout) -> list[dict]:
    """python-can ``can_filters`` passing only the sensor's messages of ``layout``."""
    mask = 0x1FFFFFFF if layout.extended_id else 0x7FF
    return [{"can_id": layout.arbitration_id(m), "can_mask": mask,
             "extended": layout.extended_id} for m in _SENSOR_IDS]


class CanSource:
    """Receives CAN messages; ``decode`` turns them into frames (16-bit sample indices).

    ``bus_factory()`` creates the bus (called again on reconnect); ``filters`` default to
    the protocol's sensor ids; ``max_batch`` messages are drained per read.
    """

    index_bits = 16
    kind = "can"

    def __init__(self, bus_factory, layout: CanLayout = DEFAULT_LAYOUT, fd: bool = False,
                 filters: list[dict] | None = None, timeout: float = 0.02,
                 max_batch: int = 4096, describe: str = "CAN bus") -> None:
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

    def open(self) -> None:
        try:
            self.bus = self.bus_factory()
            if self.filters:
                self.bus.set_filters(self.filters)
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
        try:
            msg = bus.recv(self.timeout)
            if msg is None:
                return []
            out = [msg]
            while len(out) < self.max_batch:
                msg = bus.recv(0.0)
                if msg is None:
                    break
                out.append(msg)
            return out
        except Exception as exc:  # noqa: BLE001 - any receive failure: reconnect, never die
            self.receive_errors += 1
            raise LinkError(f"{self.describe} receive failed: {exc}") from None

    def decode(self, messages) -> list:
        out = []
        feed = self.decoder.feed
        for m in messages:
            if m.is_error_frame:
                self.receive_errors += 1
            out += feed(m)
        return out

    def flush_decoder(self) -> list:
        return []

    def reset_decoder(self) -> None:
        self.decoder.reset()

    def send_frame(self, frame) -> None:
        bus = self.bus
        if bus is None:
            raise LinkError("bus closed")
        for msg in self.encoder.encode_messages(frame):
            try:
                bus.send(msg, timeout=0.1)
            except Exception as exc:  # noqa: BLE001
                raise LinkError(f"{self.describe} send failed: {exc}") from None

    def request_info(self) -> None:
        try:
            self.send_frame(Request())
        except LinkError:
            pass

    def link_stats(self) -> dict:
        s = self.decoder.stats
        return {"frames_ok": s.frames_ok, "crc_failures": s.bad_crc,
                "resyncs": s.counter_jumps + s.incomplete}

    def decoder_stats(self) -> dict:
        d = self.decoder.stats.as_dict()
        d["receive_errors"] = self.receive_errors
        return d
