"""Where the device's bytes and CAN messages go: a pty, slcan on a pty, a python-can bus.

Every transport is an ``accel_rt.interfaces.Transport``, used by
:class:`~accel_rt.emulator.Emulator`: ``kind`` ("serial" or "can"), ``max_per_unit``
(samples per transmission), ``path``, ``send(wire, block)`` → delivered?,
``service(timeout)`` → host requests (waits for host input up to ``timeout`` s),
``host_attached()``, ``wait_for_host(timeout)``, ``disconnect()``, ``reconnect()``,
``close()``; and the optional parts from ``TransportBase``: ``fd``, ``layout``,
``wire_size(wire)`` (slcan: the ASCII line bytes), ``drain(timeout)`` (the ptys: let the
host read the tail).

Pseudo-terminals: ``os.openpty()``; the emulator keeps the master and closes its copy of
the slave, so the master sees ``POLLHUP`` exactly while no host has the slave open (bytes
written then would pile up in the tty and reach the next opener stale: they are dropped
instead, as a UART's bytes are when nobody listens). A *disconnect* closes the master (the
host's reads fail at once, like a USB unplug) and a *reconnect* opens a new pty; its path
differs, so give ``link=PATH``: the emulator keeps a symlink at PATH pointing at the
current slave, and the host reopens PATH.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import select
import struct
import termios
import time
import tty
from pathlib import Path

from firmware_protocol import (
    CAN_FD_SAMPLES,
    MAX_SERIAL_SAMPLES,
    CanDecoder,
    CanFrame,
    CanLayout,
    Request,
    SerialDecoder,
    from_can_message,
    to_can_message,
)

from ..interfaces import TransportBase

__all__ = [
    "SerialPty",
    "SlcanPty",
    "CanBusTransport",
    "MemorySerial",
    "MemoryCan",
    "FD_LENGTHS",
    "fd_dlc",
    "slcan_line",
    "parse_slcan_frame",
]

#: CAN FD payload lengths and their DLC codes.
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def fd_dlc(length: int) -> int:
    return FD_LENGTHS.index(length)


def slcan_line(f: CanFrame) -> bytes:
    """The Lawicel/slcan ASCII line of a CAN message (with ``\\r``).

    Classic ``t``/``T``; FD with bit-rate switch ``b``/``B`` (FD without BRS would be
    ``d``/``D``: python-can 4.6 parses all four, DLC as one hex digit).
    """
    data = f.data.hex().upper()
    if f.is_fd:
        head = f"B{f.arbitration_id:08X}" if f.is_extended_id else f"b{f.arbitration_id:03X}"
        return f"{head}{fd_dlc(len(f.data)):X}{data}\r".encode()
    head = f"T{f.arbitration_id:08X}" if f.is_extended_id else f"t{f.arbitration_id:03X}"
    return f"{head}{len(f.data)}{data}\r".encode()


def parse_slcan_frame(line: str) -> CanFrame | None:
    """A t/T/d/D/b/B line (without ``\\r``) as a CanFrame; None if malformed."""
    try:
        c = line[0]
        ext = c in "TDB"
        fd = c in "dDbB"
        w = 8 if ext else 3
        can_id = int(line[1 : 1 + w], 16)
        code = int(line[1 + w], 16)
        n = FD_LENGTHS[code] if fd else code
        if not fd and n > 8:
            return None
        hexdata = line[2 + w :]
        if len(hexdata) != 2 * n:
            return None
        return CanFrame(can_id, bytes.fromhex(hexdata), fd, ext)
    except (ValueError, IndexError):
        return None


def raw_pty() -> tuple[int, int, str]:
    """A new pseudo-terminal in raw mode (no echo, no CR/LF translation before the opener
    sets its own mode): ``(master_fd, slave_fd, slave_path)``."""
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)


class _Pty:
    """A pty master with an optional stable symlink; tracks whether a host is attached."""

    def __init__(self, link: str | Path | None = None, settle: float = 0.0) -> None:
        self.link = Path(link) if link else None
        self.settle = settle
        self.master = -1
        self.path = ""
        self._backlog = bytearray()
        self.overflow_bytes = 0
        self._open_since: float | None = None
        self._open()

    def _open(self) -> None:
        master, slave, self.path = raw_pty()
        os.close(slave)
        os.set_blocking(master, False)
        self.master = master
        self._open_since = None
        self._poll = select.poll()
        self._poll.register(master, select.POLLIN | select.POLLHUP)
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.path)
            tmp.replace(self.link)  # atomic: the host never sees a missing link

    @property
    def host_path(self) -> str:
        """What the host opens: the link if any, else the slave's /dev/pts path."""
        return str(self.link) if self.link is not None else self.path

    def fileno(self) -> int:
        return self.master

    def slave_open(self) -> bool:
        if self.master < 0:
            return False
        if any(ev & select.POLLHUP for _, ev in self._poll.poll(0)):
            self._open_since = None
            return False
        now = time.monotonic()
        if self._open_since is None:
            self._open_since = now
        return now - self._open_since >= self.settle

    def read_input(self, timeout: float) -> bytes:
        """Bytes from the host, waiting up to timeout s (sleeps if no host is attached)."""
        if self.master < 0:
            time.sleep(max(0.0, timeout))
            return b""
        events = self._poll.poll(max(0.0, timeout) * 1000.0)
        if not events:
            return b""
        ev = events[0][1]
        if ev & select.POLLIN:
            try:
                return os.read(self.master, 65536)
            except (BlockingIOError, OSError):
                return b""
        if ev & select.POLLHUP:  # nobody attached: poll would return at once
            time.sleep(max(0.0, timeout))
        return b""

    def write(self, data: bytes, block: bool) -> bool:
        """Write (or queue) bytes for the host; False when no host is attached."""
        if not self.slave_open():
            self._backlog.clear()
            return False
        self._backlog += data
        self.flush(block)
        if len(self._backlog) > 1 << 20:  # the host stopped reading: a UART overruns
            self.overflow_bytes += len(self._backlog)
            self._backlog.clear()
        return True

    def flush(self, block: bool = False, timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while self._backlog:
            try:
                n = os.write(self.master, self._backlog)
                del self._backlog[:n]
            except BlockingIOError:
                if not block or time.monotonic() > deadline or not self.slave_open():
                    return
                select.select([], [self.master], [], 0.01)
            except OSError:
                self._backlog.clear()
                return

    def pending_bytes(self) -> int:
        """Bytes written but not yet read by the host (our backlog + the tty's queue).

        Bytes just written sit in the pty's flip buffer for a moment before the slave's
        queue counts them: wait 5 ms first."""
        time.sleep(0.005)
        n = len(self._backlog)
        if self.master >= 0 and self.path:
            try:
                fd = os.open(self.path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
            except OSError:
                return n
            try:
                buf = fcntl.ioctl(fd, termios.FIONREAD, struct.pack("i", 0))
                n += struct.unpack("i", buf)[0]
            except OSError:
                pass
            finally:
                os.close(fd)
        return n

    def close_master(self) -> None:
        if self.master >= 0:
            os.close(self.master)
            self.master = -1
        self._backlog.clear()

    def reopen(self) -> None:
        self.close_master()
        self._open()

    def close(self) -> None:
        self.close_master()
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                if self.link.is_symlink():
                    self.link.unlink()

    def wait_slave(self, timeout: float, until=None) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if until is not None and until():
                return True
            if until is None and self.slave_open():
                return True
            time.sleep(0.005)
        return False


class _OnPty(TransportBase):
    """What the pty transports share: ``self.pty`` (a :class:`_Pty`) and its paths."""

    pty: _Pty

    @property
    def path(self) -> str:
        return self.pty.host_path

    @property
    def device_path(self) -> str:
        return self.pty.path

    def disconnect(self) -> int:
        pending = self.pty.pending_bytes()
        self.pty.close_master()
        return pending

    def close(self) -> None:
        self.pty.close()

    def drain(self, timeout: float) -> None:
        """Let the host read what is queued for it: our backlog written out, then wait
        (up to ``timeout`` s) until the tty's queue is seen empty twice, 20 ms apart."""
        pty = self.pty
        pty.flush(block=True, timeout=timeout)
        t_drain = time.monotonic() + timeout
        quiet = 0
        while quiet < 2 and pty.slave_open() and time.monotonic() < t_drain:
            time.sleep(0.02)
            quiet = quiet + 1 if pty.pending_bytes() == 0 else 0


class SerialPty(_OnPty):
    """The device's serial port as a pseudo-terminal (the host opens ``host_path``).

    The host writes Request frames into it; ``service`` decodes them.
    """

    kind = "serial"
    max_per_unit = MAX_SERIAL_SAMPLES

    def __init__(self, link: str | Path | None = None) -> None:
        # A host counts as attached 50 ms after it opened the slave: pyserial's open()
        # ends by flushing its input queue, which would eat the first frames.
        self.pty = _Pty(link, settle=0.05)
        self._decoder = SerialDecoder()

    def host_attached(self) -> bool:
        return self.pty.slave_open()

    def wait_for_host(self, timeout: float) -> bool:
        return self.pty.wait_slave(timeout)

    def send(self, wire: bytes, block: bool = False) -> bool:
        return self.pty.write(wire, block)

    def service(self, timeout: float) -> list:
        self.pty.flush()
        data = self.pty.read_input(timeout)
        if not data:
            return []
        return [f for f in self._decoder.feed(data) if isinstance(f, Request)]

    def reconnect(self) -> None:
        self.pty.reopen()
        self._decoder = SerialDecoder()


class SlcanPty(_OnPty):
    """A Lawicel/slcan USB-CAN adapter on a pty, with the device on its CAN bus.

    Answers the command set python-can's ``slcan`` interface sends — ``C`` (close),
    ``S0``–``S8`` (bit rate), ``Y2``/``Y5`` (FD data rate), the empty command, ``O``
    (open; accepted again when already open, as python-can 4.6 sends it twice), ``L``
    (listen-only open), ``V``/``v`` (version), ``N`` (serial number), ``F`` (status), ``Z``
    (timestamps) — with ``\\r``, or ``\\a`` for an unknown or malformed command. Frames are
    only put on the line while the channel is open, as a real adapter does. Frames sent by
    the host (``t``/``T``/``d``/``D``/``b``/``B``) are acknowledged (``z``/``Z``) and
    decoded: a Request makes the device answer with its DeviceInfo.
    """

    kind = "can"

    def __init__(
        self, link: str | Path | None = None, fd: bool = False, layout: CanLayout | None = None
    ) -> None:
        self.fd = fd
        self.max_per_unit = CAN_FD_SAMPLES if fd else 1
        self.pty = _Pty(link)
        self.layout = layout or CanLayout()
        self._decoder = CanDecoder(self.layout)
        self.is_open = False
        self.listen_only = False
        self.bitrate_code = None
        self.data_bitrate_code = None
        self.commands: list[str] = []  # every command line received, in order
        self.host_frames: list[CanFrame] = []
        self._line = bytearray()
        self._stash: list = []

    def host_attached(self) -> bool:
        return self.is_open and self.pty.slave_open()

    def wait_for_host(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._stash += self.service(0.005)  # a Request sent right after opening
            if self.host_attached():
                return True
        return False

    def send(self, wire: list[CanFrame], block: bool = False) -> bool:
        if not self.is_open:
            return False
        return self.pty.write(self.wire_bytes(wire), block)

    @staticmethod
    def wire_bytes(wire: list[CanFrame]) -> bytes:
        return b"".join(slcan_line(f) for f in wire)

    def wire_size(self, wire: list[CanFrame]) -> int:
        """Bytes on the pty: what ``disconnect()``'s count of bytes in flight counts."""
        return len(self.wire_bytes(wire))

    def _reply(self, data: bytes) -> None:
        if self.pty.slave_open():
            self.pty.write(data, False)

    def _command(self, line: str) -> list:
        self.commands.append(line)
        ok, err = b"\r", b"\a"
        c = line[:1]
        out: list = []
        if line == "":
            self._reply(ok)
        elif c == "C" and len(line) == 1:
            self.is_open = False
            self._reply(ok)
        elif c in ("O", "L") and len(line) == 1:
            self.is_open = True  # python-can sends O twice: accept it when already open
            self.listen_only = c == "L"
            self._reply(ok)
        elif c == "S" and len(line) == 2 and line[1] in "012345678":
            self.bitrate_code = line
            self._reply(err if self.is_open else ok)
        elif c == "Y" and len(line) == 2 and line[1] in "0123456789":
            self.data_bitrate_code = line
            self._reply(err if self.is_open else ok)
        elif c == "s" and len(line) == 5:
            self.bitrate_code = line
            self._reply(err if self.is_open else ok)
        elif c in ("V", "v") and len(line) == 1:
            self._reply(b"V1013\r" if c == "V" else b"v0100\r")
        elif c == "N" and len(line) == 1:
            self._reply(b"NAEMU\r")
        elif c == "F" and len(line) == 1:
            self._reply(b"F00\r")
        elif c == "Z" and len(line) == 2 and line[1] in "01":
            self._reply(ok)
        elif c in ("t", "T", "d", "D", "b", "B", "r", "R"):
            frame = parse_slcan_frame(line) if c not in "rR" else None
            if not self.is_open or self.listen_only or (frame is None and c not in "rR"):
                self._reply(err)
            else:
                self._reply(b"Z\r" if c in "TDB" else b"z\r")
                if frame is not None:
                    self.host_frames.append(frame)
                    out = [
                        f
                        for f in self._decoder.feed_frame(
                            frame.arbitration_id, frame.data, frame.is_extended_id
                        )
                        if isinstance(f, Request)
                    ]
        else:
            self._reply(err)
        return out

    def service(self, timeout: float) -> list:
        out, self._stash = self._stash, []
        self.pty.flush()
        data = self.pty.read_input(0.0 if out else timeout)
        for b in data:
            if b == 0x0D:
                out += self._command(self._line.decode("ascii", "replace"))
                self._line.clear()
            elif b == 0x0A and not self._line:
                continue  # a stray LF after CR
            else:
                self._line.append(b)
                if len(self._line) > 200:
                    self._line.clear()
                    self._reply(b"\a")
        return out

    def disconnect(self) -> int:
        pending = super().disconnect()
        self.is_open = False  # the adapter lost power with the USB cable
        return pending

    def reconnect(self) -> None:
        self.pty.reopen()
        self._line.clear()
        self._decoder = CanDecoder(self.layout)


class _InProcessLink(TransportBase):
    """A link with nothing to open: disconnect/reconnect only flip ``down``."""

    down = False

    def disconnect(self) -> None:
        self.down = True

    def reconnect(self) -> None:
        self.down = False

    def close(self) -> None:
        pass


class CanBusTransport(_InProcessLink):
    """Any python-can bus object (e.g. ``can.Bus(interface="udp_multicast",
    channel="239.74.163.2")``, which other processes can open, or ``virtual``, which only
    this process can). Messages with the ids the device itself sends are not decoded when
    they come back (``udp_multicast`` delivers a bus's own messages to it)."""

    kind = "can"

    def __init__(self, bus, fd: bool = False, layout: CanLayout | None = None) -> None:
        self.bus = bus
        self.fd = fd
        self.max_per_unit = CAN_FD_SAMPLES if fd else 1
        self.layout = layout or CanLayout()
        self._decoder = CanDecoder(self.layout)
        self.down = False
        self.path = f"python-can bus {getattr(bus, 'channel_info', bus)!s}"
        self._own_ids: set[tuple[int, bool]] = set()

    def host_attached(self) -> bool:
        return not self.down

    def wait_for_host(self, timeout: float) -> bool:
        return True

    def send(self, wire: list[CanFrame], block: bool = False) -> bool:
        if self.down:
            return False
        for f in wire:
            self._own_ids.add((f.arbitration_id, f.is_extended_id))
            self.bus.send(to_can_message(f))
        return True

    def service(self, timeout: float) -> list:
        out = []
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            msg = self.bus.recv(timeout=max(0.0, deadline - time.monotonic()))
            if msg is None:
                return out
            f = from_can_message(msg)
            if (f.arbitration_id, f.is_extended_id) in self._own_ids:
                continue  # our own message, looped back by the bus
            out += [
                x
                for x in self._decoder.feed_frame(f.arbitration_id, f.data, f.is_extended_id)
                if isinstance(x, Request)
            ]
            if out:
                return out


class MemorySerial(_InProcessLink):
    """Collects the serial byte stream in memory (``data``), for tests and benchmarks."""

    kind = "serial"
    max_per_unit = MAX_SERIAL_SAMPLES
    path = "<memory>"

    def __init__(self) -> None:
        self.data = bytearray()
        self.down = False
        self.chunks: list[tuple[float, int]] = []  # (monotonic, bytes so far)

    def host_attached(self) -> bool:
        return not self.down

    def wait_for_host(self, timeout: float) -> bool:
        return True

    def send(self, wire: bytes, block: bool = False) -> bool:
        if self.down:
            return False
        self.data += wire
        return True

    def service(self, timeout: float) -> list:
        if timeout > 0:
            time.sleep(timeout)
        return []


class MemoryCan(MemorySerial):
    """Collects CAN messages in memory (``frames``)."""

    kind = "can"

    def __init__(self, fd: bool = False) -> None:
        super().__init__()
        self.fd = fd
        self.max_per_unit = CAN_FD_SAMPLES if fd else 1
        self.frames: list[CanFrame] = []

    def send(self, wire: list[CanFrame], block: bool = False) -> bool:
        if self.down:
            return False
        self.frames += wire
        return True
