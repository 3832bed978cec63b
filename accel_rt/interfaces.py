"""The run-time seams: what a sample source, an output sink and an emulator transport are.

Each contract is a ``typing.Protocol`` (for type checkers and readers) and a small base
class giving every *optional* capability a default that does nothing, so the code using
them calls the declared methods and never probes with ``hasattr``. A class either derives
from the base (and overrides what it has) or implements the whole protocol itself.

``Source`` — where ``accel_rt.stream.Runtime`` gets its input (``accel_rt.drivers``:
``SerialSource``, ``CanSource``, ``DbcSource``; replay's file adapter).

    required  ``index_bits`` (32 serial, 16 CAN), ``kind`` ("serial", "can", "dbc"),
              ``open()``, ``close()`` (never raises), ``read()`` → bytes or a list of
              messages (raises ``LinkError`` when the link fails: the runtime reopens it),
              ``decode(chunk)`` → the frames and decode-error events of one read,
              ``link_stats()`` → ``{"frames_ok", "crc_failures", "resyncs"}`` (the Health
              frame's link counters), ``decoder_stats()`` → dict.
    optional  (``SourceBase``'s defaults in brackets)
              ``describe`` — the link as sentences name it ["the source"];
              ``bytes_in`` — what was received so far (bytes; CAN: our messages), or None
              when the source does not count it: then no stall is ever said [None];
              ``flush_decoder()`` → the events of a frame cut off by a silence [``[]``];
              ``decoder_buffered()`` → bytes of a frame begun, not complete; the runtime
              flushes after a silence only when it is > 0 [0];
              ``reset_decoder()`` — after a reconnect [nothing];
              ``request_info()`` — ask the device for its DeviceInfo (at start, after a
              reconnect, while the pipeline waits for one) [nothing];
              ``stall_text(kind, amount, seconds)`` — the stall sentence (``kind``
              "garbage": ``amount`` units arrived and none decoded; "silent": nothing for
              ``amount`` s) [the byte-stream sentence naming ``describe``].

``Sink`` — where the runtime sends each batch of Output frames and each Health frame
(``accel_rt.drivers.sinks``: CSV, JSON lines, serial/CAN publishers, the status line).

    required  ``publish(frames, estimates, t_host)`` (``t_host``: per estimate, the Unix
              receive time of the read that carried its newest sample),
              ``health(frame, info)`` (``info``: ``Runtime.info()``), ``close()``. A sink
              may raise: the runtime counts it (``sink_errors``) and goes on.
    optional  (``SinkBase``'s defaults in brackets)
              ``name`` — how a failure sentence names it ["": the class name];
              ``errors`` — publish failures it counted itself (a bus/port publisher never
              raises), summed in ``publish_errors`` [0];
              ``on_error`` — set by the runtime to a callable(sentence) the sink calls (any
              thread) when it starts failing or recovers [None];
              ``stats()`` → its record in ``outputs_written`` (``{"output": "csv" |
              "jsonl" | "publish", …}``), or None to be left out [None].

``Capture`` — the raw capture the runtime's reader thread writes (``SerialCapture``,
``CanCapture`` in ``accel_rt.drivers.capture``; no optional parts).

``Transport`` — where the emulated device's serial bytes or CAN messages go
(``accel_rt.emulator.transports``: ``SerialPty``, ``SlcanPty``, ``CanBusTransport``,
``MemorySerial``, ``MemoryCan``).

    required  ``kind`` ("serial" or "can"), ``max_per_unit`` (samples per transmission),
              ``path`` (what the host opens, or a description of the link),
              ``send(wire, block)`` → delivered? (``wire``: bytes, or a list of
              ``CanFrame``), ``service(timeout)`` → the host's requests (waits up to
              ``timeout`` s for host input), ``host_attached()``,
              ``wait_for_host(timeout)`` → attached?, ``disconnect()`` → bytes in flight
              that died with the link (or None), ``reconnect()``, ``close()``.
    optional  (``TransportBase``'s defaults in brackets)
              ``fd`` — CAN FD sample messages, or None for the scenario's
              ``protocol.can_fd`` [None]; ``layout`` — the ``CanLayout``, or None for the
              scenario's [None]; ``wire_size(wire)`` → what ``disconnect()``'s count
              counts for one transmission (bytes on a byte stream) [``len(wire)``];
              ``drain(timeout)`` — at the end of a run, let the host read what is still
              queued for it (up to ``timeout`` s) [nothing].
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

__all__ = [
    "Source",
    "SourceBase",
    "Sink",
    "SinkBase",
    "Capture",
    "Transport",
    "TransportBase",
    "byte_stream_stall_text",
]


def byte_stream_stall_text(port: str, kind: str, amount: float, seconds: float) -> str:
    """The stall sentence of a byte stream (serial): ``kind`` "garbage" (``amount``
    bytes arrived in ``seconds`` s, none decoded) or "silent" (nothing for ``amount`` s)."""
    if kind == "garbage":
        return (
            f"bytes arrive on {port} but none decodes as accel-rt frames "
            f"({int(amount)} bytes in {seconds:.0f} s): wrong baud rate or protocol?"
        )
    return f"nothing received on {port} for {amount:.0f} s"


@runtime_checkable
class Source(Protocol):
    """A sample source (see the module docstring for the optional parts)."""

    index_bits: int
    kind: str
    describe: str
    bytes_in: int | None

    def open(self) -> None: ...
    def close(self) -> None: ...
    def read(self) -> Any: ...
    def decode(self, chunk) -> list: ...
    def link_stats(self) -> dict: ...
    def decoder_stats(self) -> dict: ...
    def flush_decoder(self) -> list: ...
    def decoder_buffered(self) -> int: ...
    def reset_decoder(self) -> None: ...
    def request_info(self) -> None: ...
    def stall_text(self, kind: str, amount: float, seconds: float) -> str: ...


class SourceBase:
    """The optional parts of ``Source``, doing nothing (a source without a stream
    decoder, a request channel or a receive count)."""

    describe = "the source"
    bytes_in: int | None = None

    def flush_decoder(self) -> list:
        return []

    def decoder_buffered(self) -> int:
        return 0

    def reset_decoder(self) -> None:
        pass

    def request_info(self) -> None:
        pass

    def stall_text(self, kind: str, amount: float, seconds: float) -> str:
        return byte_stream_stall_text(self.describe, kind, amount, seconds)


@runtime_checkable
class Sink(Protocol):
    """An output sink (see the module docstring for the optional parts)."""

    name: str
    errors: int
    on_error: Any

    def publish(self, frames, estimates, t_host) -> None: ...
    def health(self, frame, info: dict) -> None: ...
    def close(self) -> None: ...
    def stats(self) -> dict | None: ...


class SinkBase:
    """The optional parts of ``Sink``, doing nothing; ``publish``, ``health`` and
    ``close`` do nothing either (override what the sink uses)."""

    name = ""
    errors = 0
    on_error = None

    def publish(self, frames, estimates, t_host) -> None:
        pass

    def health(self, frame, info: dict) -> None:
        pass

    def close(self) -> None:
        pass

    def stats(self) -> dict | None:
        return None


@runtime_checkable
class Capture(Protocol):
    """The raw capture the runtime writes: every read (``put``) and the events a replay
    needs (``put_event``: LINK_LOST, LINK_RESTORED, SKIPPED, FLUSH), counters for the
    status and the summary."""

    path: Any
    files: list
    records: int
    bytes: int
    records_lost: int
    bytes_lost: int
    write_errors: int
    error: str | None
    on_error: Any

    def put(self, t: float, chunk) -> None: ...
    def put_event(self, t: float, code: int, text=...) -> None: ...
    def close(self) -> None: ...
    def counts(self) -> dict: ...
    @property
    def backlog(self) -> int: ...


@runtime_checkable
class Transport(Protocol):
    """An emulator transport (see the module docstring for the optional parts)."""

    kind: str
    max_per_unit: int
    path: str
    fd: bool | None
    layout: Any

    def send(self, wire, block: bool = False) -> bool: ...
    def service(self, timeout: float) -> list: ...
    def host_attached(self) -> bool: ...
    def wait_for_host(self, timeout: float) -> bool: ...
    def disconnect(self) -> int | None: ...
    def reconnect(self) -> None: ...
    def close(self) -> None: ...
    def wire_size(self, wire) -> int: ...
    def drain(self, timeout: float) -> None: ...


class TransportBase:
    """The optional parts of ``Transport``, doing nothing."""

    fd: bool | None = None
    layout: Any = None

    def wire_size(self, wire) -> int:
        return len(wire)

    def drain(self, timeout: float) -> None:
        pass
