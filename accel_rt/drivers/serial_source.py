"""Serial source: any pyserial URL (device path, ``spy://``, ``socket://``, ``rfc2217://``)."""

from __future__ import annotations

import os
import select

import serial

from firmware_protocol import Request, SerialDecoder, encode_serial

from ..interfaces import SourceBase

__all__ = ["SerialSource", "LinkError"]


#: pyserial's POSIX port class (None elsewhere: every port through pyserial's calls)
try:
    from serial.serialposix import Serial as _POSIX_SERIAL
except ImportError:  # pragma: no cover - not POSIX
    _POSIX_SERIAL = None
#: the most one read takes (a pty or a USB serial buffer holds a few KiB)
_READ_MAX = 1 << 16


class LinkError(Exception):
    """The transport failed (port gone, bus error); the runtime reconnects."""


class SerialSource(SourceBase):
    """Reads whatever is waiting (``read(in_waiting or 1)``, short timeout; a local port:
    one select and ``os.read`` of what is waiting): the pipeline
    is never blocked waiting for a full frame. ``decode(chunk)`` returns the frames and
    decode-error events of one chunk (SerialDecoder, 32-bit sample indices). A
    ``accel_rt.interfaces.Source`` with every optional part."""

    index_bits = 32
    kind = "serial"

    def __init__(self, url: str, baudrate: int = 921600, timeout: float = 0.02) -> None:
        self.url = url
        self.baudrate = baudrate
        self.timeout = timeout
        self.port = None
        self._fd = None  # a local POSIX port's fd, read and written directly
        self.decoder = SerialDecoder()
        self.bytes_in = 0  # bytes read since start (the runtime's stall check)
        self.describe = url  # the port, as stall and error sentences name it

    def open(self) -> None:
        try:
            self.port = serial.serial_for_url(
                self.url, baudrate=self.baudrate, timeout=self.timeout, write_timeout=1.0
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open serial port {self.url}: {_reason(exc)}") from None
        # a local port (pyserial's POSIX Serial: a non-blocking fd) is read and written
        # with one select + os.read per wake-up and one os.write per frame batch, instead
        # of pyserial's in_waiting ioctl, select and read per call (two of each per frame
        # at 1 kHz of frames: the reader thread's CPU); URLs (spy://, socket://, …) and
        # other platforms go through pyserial
        fd = getattr(self.port, "fd", None)
        self._fd = fd if _POSIX_SERIAL is not None and type(self.port) is _POSIX_SERIAL else None

    def close(self) -> None:
        port, self.port = self.port, None
        self._fd = None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001 - closing a dead port may fail any way
                pass

    def read(self) -> bytes:
        port = self.port
        if port is None:
            raise LinkError("port closed")
        fd = self._fd
        if fd is not None:
            try:
                if not select.select((fd,), (), (), self.timeout)[0]:
                    return b""
                data = os.read(fd, _READ_MAX)  # whatever is waiting, one call
            except BlockingIOError:  # woken for nothing (pyserial ignores it too)
                return b""
            except (OSError, ValueError, TypeError) as exc:
                raise LinkError(f"serial port {self.url} lost: {_reason(exc)}") from None
            if not data:  # readable but nothing: pyserial's "device disconnected"
                raise LinkError(
                    f"serial port {self.url} lost: device reports readiness to read but "
                    "returned no data"
                )
            self.bytes_in += len(data)
            return data
        try:
            n = port.in_waiting
            data = port.read(n or 1)
            if not n and data:
                # woke on the first byte of a frame: take the rest that came with it, so
                # one frame is one chunk (one hand-off, one decode), not two
                n = port.in_waiting
                if n:
                    data += port.read(n)
            self.bytes_in += len(data)
            return data
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            raise LinkError(f"serial port {self.url} lost: {_reason(exc)}") from None

    def decode(self, chunk: bytes) -> list:
        return list(self.decoder.feed(chunk))

    def flush_decoder(self) -> list:
        """After a silence: a frame cut off by it is dropped (counted as truncated)."""
        return list(self.decoder.flush())

    def reset_decoder(self) -> None:
        self.decoder.reset()

    def decoder_buffered(self) -> int:
        """Bytes the decoder holds (a frame begun, not complete)."""
        return self.decoder.buffered

    def write(self, data: bytes) -> None:
        port = self.port
        if port is None:
            raise LinkError("port closed")
        try:
            fd = self._fd
            if fd is not None:
                try:
                    n = os.write(fd, data)  # a non-blocking fd: all of it, nearly always
                except BlockingIOError:
                    n = 0
                if n == len(data):
                    return
                data = data[n:]  # the port's buffer is full: pyserial waits for room
            port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"serial write to {self.url} failed: {_reason(exc)}") from None

    def request_info(self) -> None:
        try:
            self.write(encode_serial(Request()))
        except LinkError:
            pass

    def link_stats(self) -> dict:
        s = self.decoder.stats
        return {
            "frames_ok": s.frames_ok,
            "crc_failures": s.bad_crc + s.bad_header,
            "resyncs": s.resyncs,
        }

    def decoder_stats(self) -> dict:
        return self.decoder.stats.as_dict()


def _reason(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return text.rstrip(".")
