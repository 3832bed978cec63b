"""slcan with buffered I/O: python-can's ``slcanBus``, reading and writing in blocks.

python-can 4.6.1's ``slcan`` interface reads the port one byte per ``read()`` call and
``flush()``es (``tcdrain``) after every message it sends; at 1 kHz that cost, not the
estimator, set the latency and CPU share of ``accel-rt run -i slcan`` (issue 15).
:class:`BufferedSlcanBus` subclasses ``slcanBus`` and overrides only its I/O:

* ``_read`` takes everything waiting on the port in one ``read()`` and splits it into
  lines, returning them one by one on later calls without touching the port; the timeout
  semantics are the stock ones (``None`` waits for a line, ``t > 0`` returns None once ``t``
  s passed without a complete line, the wait granular to the port's ``timeout``), except
  that ``0`` does not block at all (the stock bus still blocks once for up to the port's
  timeout, 1 ms by default, in a ``read(1)`` — the end of every drained burst);
* :meth:`BufferedSlcanBus.send_batch` writes a batch of messages with one ``write`` and
  one ``flush``, sleeping while the port cannot take them (pyserial's ``write`` would
  spin on the refused writes until its timeout); ``send`` (one message, one drain), the
  command lines (open ``O``/``L``, close ``C``, bit rate ``S``/``Y``/``s``, ``V``, ``N``)
  and their bytes are the stock ones: the stock methods format them, only where the bytes
  go differs.

Everything else is inherited: parsing (classic, remote, FD, BRS lines), acknowledgement
and error (``\\a``) lines skipped, ``get_version``/``get_serial_number``, ``flush``,
``shutdown``, ``fileno``. One difference, deliberate: a line that is not ASCII raises the
stock ``CanOperationError`` ("Could not read from serial device") once and is dropped; the
stock bus keeps it in its buffer and fails on every later line until it is reopened.

It is a python-can interface plugin: the ``can.interface`` entry point ``slcan_buffered``
(pyproject.toml) makes ``can.Bus(interface="slcan_buffered", channel=…)`` work in any
program once accel-rt is installed. accel-rt itself resolves the name in code
(:func:`open_can_bus`, used by ``accel-rt run`` and the demo): ``-i slcan`` means this bus
while python-can's own reads byte by byte, and ``slcan_buffered`` always means it.

Version check — drop this module when it fires: the read fix is python-can PR #2028
(hardbyte/python-can e3d2655c, merged 2026-02-21), on main after v4.6.1 next to changelog
fragments that add features and remove Python 3.9 support, so the first release carrying it
is a minor or major one: 4.7.0 or later (there is no 4.6 maintenance branch for a 4.6.2 to
come from; a 4.6.x that had it would merely keep this bus). From python-can 4.7.0 on,
:data:`STOCK_SLCAN_READS_BUFFERED` is True and ``-i slcan`` opens the stock ``slcanBus``
(``send_messages`` then falls back to one ``send`` per message: PR #2028 did not touch
the per-message drain). Measure before dropping it (``tools/bench_latency.py --transport
slcan slcan-pr2028``): PR #2028's read still waits up to the port timeout (1 ms) in a
``read(1)`` before it returns a line already in its buffer, and in every ``recv(0)`` that
finds nothing.
"""

from __future__ import annotations

import re
import select
from collections import deque
from collections.abc import Iterable

import can
import serial
from can.exceptions import error_check
from can.interfaces.slcan import slcanBus

__all__ = [
    "BufferedSlcanBus",
    "STOCK_SLCAN_READS_BUFFERED",
    "FIRST_FIXED_RELEASE",
    "open_can_bus",
    "send_messages",
    "slcan_bus_class",
]

#: The first python-can release expected to carry PR #2028's buffered read (see above).
FIRST_FIXED_RELEASE = (4, 7, 0)


def _release(version: str) -> tuple[int, int, int]:
    """``"4.6.1"``, ``"4.7.0rc1"``, ``"4.6.2.dev3+g1234"`` → (major, minor, patch)."""
    m = re.match(r"(\d+)\.(\d+)(?:\.(\d+))?", version)
    if m is None:
        return (0, 0, 0)
    return (int(m[1]), int(m[2]), int(m[3] or 0))


#: True when the installed python-can's own ``slcan`` reads in blocks: ``-i slcan`` then
#: opens the stock bus.
STOCK_SLCAN_READS_BUFFERED = _release(can.__version__) >= FIRST_FIXED_RELEASE

# one slcan line: everything up to and including a CR (OK/frame) or a BEL (error)
_LINE = re.compile(rb"[^\r\a]*[\r\a]")


class BufferedSlcanBus(slcanBus):
    """python-can's ``slcanBus`` with block reads and batched writes (module docstring).

    Same constructor, same behaviour; :meth:`send_batch` sends several messages with one
    drain.
    """

    _pending: list | None = None  # lines of the batch being formatted (send_batch)

    def __init__(self, *args, **kwargs) -> None:
        self._lines: deque[bytes] = deque()  # complete lines read, not yet returned
        super().__init__(*args, **kwargs)

    # ---------------------------------------------------------------- read

    def _read(self, timeout: float | None) -> str | None:
        lines = self._lines
        if lines:
            with error_check("Could not read from serial device"):
                return lines.popleft().decode()
        port = self.serialPortOrig
        deadline = serial.Timeout(timeout)
        with error_check("Could not read from serial device"):
            waiting = port.in_waiting
            if not waiting and deadline.expired():
                return None  # timeout 0: nothing waiting, no blocking read
            while True:
                # what is waiting, at once; if nothing, wait for one byte (up to the port's
                # timeout, the stock bus's granularity) and take the rest on the next turn
                chunk = port.read(waiting or 1)
                if chunk and self._split(chunk):
                    return lines.popleft().decode()
                if deadline.expired():
                    return None
                waiting = port.in_waiting

    def _split(self, chunk: bytes) -> bool:
        """Append ``chunk`` to the partial line; move the complete lines to ``_lines``."""
        buf = self._buffer
        buf += chunk
        end = max(buf.rfind(self._OK), buf.rfind(self._ERROR)) + 1
        if not end:
            return False
        self._lines.extend(_LINE.findall(buf, 0, end))
        del buf[:end]
        return True

    def flush(self) -> None:
        self._lines.clear()
        super().flush()

    # ---------------------------------------------------------------- write

    def _write(self, string: str) -> None:
        pending = self._pending
        if pending is None:
            super()._write(string)  # one line, written and drained
        else:
            pending.append(string.encode() + self.LINE_TERMINATOR)

    def send_batch(self, msgs: Iterable[can.Message], timeout: float | None = None) -> None:
        """Send ``msgs`` in order with one write and one drain: the bytes of that many
        ``send(msg, timeout)`` calls. If one cannot be formatted, those before it are
        sent and the error raised."""
        self._pending = pending = []
        try:
            for msg in msgs:
                super().send(msg, timeout)  # the stock line, collected by _write
        finally:
            self._pending = None
            if pending:
                port = self.serialPortOrig
                with error_check("Could not write to serial device"):
                    _wait_writable(port)
                    port.write(b"".join(pending))
                    port.flush()


def _wait_writable(port) -> None:
    """Wait (sleeping) until ``port`` takes bytes, up to its write timeout; raise pyserial's
    ``SerialTimeoutException`` as its ``write`` would. pyserial's posix ``write`` retries a
    write refused with EAGAIN at once, in a loop: on a full output queue (the far side not
    reading) it burns a core until the timeout."""
    wait = port.write_timeout
    if wait == 0:
        return  # non-blocking: pyserial writes what fits and returns
    try:
        fd = port.fileno()
    except Exception:  # noqa: BLE001 - a URL port without a descriptor: pyserial's own way
        return
    if not select.select([], [fd], [], wait)[1]:
        raise serial.SerialTimeoutException("Write timeout")


def slcan_bus_class() -> type[slcanBus]:
    """The bus class ``slcan`` means here: the stock one once it reads in blocks."""
    return slcanBus if STOCK_SLCAN_READS_BUFFERED else BufferedSlcanBus


def open_can_bus(
    channel=None,
    interface: str | None = None,
    config_context=None,
    ignore_config: bool = False,
    **kwargs,
) -> can.BusABC:
    """``can.Bus(...)``, the same arguments and configuration files, with ``slcan`` on
    :func:`slcan_bus_class` and ``slcan_buffered`` on :class:`BufferedSlcanBus` (found
    without the installed entry point)."""
    if interface is not None:
        kwargs["interface"] = interface
    if channel is not None:
        kwargs["channel"] = channel
    buffered = kwargs.get("interface") == "slcan_buffered"
    if buffered:
        kwargs["interface"] = "slcan"  # a name python-can's config check knows
    if not ignore_config:
        kwargs = can.util.load_config(config=kwargs, context=config_context)
    if kwargs.get("interface") != "slcan":
        return can.Bus(ignore_config=True, **kwargs)
    cls = BufferedSlcanBus if buffered else slcan_bus_class()
    del kwargs["interface"]
    channel = kwargs.pop("channel", None)
    return cls(**kwargs) if channel is None else cls(channel, **kwargs)


def send_messages(bus, msgs, timeout: float | None = None) -> None:
    """Send ``msgs`` on ``bus`` in order: in one batch (one drain) when the bus can."""
    batch = getattr(bus, "send_batch", None)
    if batch is not None:
        batch(msgs, timeout)
    else:
        for m in msgs:
            bus.send(m, timeout)
