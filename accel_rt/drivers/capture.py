"""Lossless capture of the raw input, written off the hot path, with size-based rotation.

Serial capture file format (``.artcap``; little-endian)::

    header   16 bytes  b"ACCELRT-CAP\\x00" + uint16 version (2) + uint16 reserved (0)
    record   repeated: float64 host receive time (Unix seconds, time.time())
                       uint32  n, number of bytes
                       n bytes exactly as read from the port
    event    (version 2) float64 host time, uint32 0x80000000 | m, then m bytes:
                       uint8 code (1: link lost, 2: link restored) + UTF-8 text (the
                       error that ended the link, for code 1)

Events record what the bytes cannot show: the runtime lost the port and reopened it (the
window restarted there), so a replay restarts at the same place. Version 1 files (no
events) are read as well.

Records are appended in arrival order; concatenating the payloads of all files of a
rotation sequence gives the byte stream as received. Rotation: when a file would pass
``max_bytes`` the next one is opened as ``NAME.1.EXT``, ``NAME.2.EXT``, … (the first file
keeps the given name); each file starts with the header. ``read_capture(path)`` iterates
``(time, bytes)`` over one file.

CAN capture: python-can writers chosen by suffix (``.blf``, ``.asc``, ``.log``, ``.csv``,
``.trc``, ``.mf4``); ``.db`` is refused (python-can's SqliteWriter drops frames on stop).
With ``max_bytes``, python-can's SizedRotatingLogger rotates (``.blf``/``.asc``/``.log``).

Both run a writer thread fed by an unbounded queue: the reader only enqueues, so a slow
disk never delays the pipeline and the estimator falling behind never loses capture.
"""

from __future__ import annotations

import queue
import struct
import threading
from pathlib import Path

__all__ = ["SerialCapture", "CanCapture", "read_capture", "CAPTURE_MAGIC", "open_capture",
           "LINK_LOST", "LINK_RESTORED", "EVENT_FLAG"]

CAPTURE_MAGIC = b"ACCELRT-CAP\x00"
CAPTURE_VERSION = 2
_HEADER = CAPTURE_MAGIC + struct.pack("<HH", CAPTURE_VERSION, 0)
_REC = struct.Struct("<dI")
_STOP = object()
EVENT_FLAG = 0x8000_0000
LINK_LOST, LINK_RESTORED = 1, 2


class _Event:
    __slots__ = ("code", "text")

    def __init__(self, code: int, text: str) -> None:
        self.code, self.text = code, text


def _rotated(path: Path, n: int) -> Path:
    return path if n == 0 else path.with_name(f"{path.stem}.{n}{path.suffix}")


class _Writer:
    def __init__(self) -> None:
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.records = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=self._loop, name="capture", daemon=True)
        self._thread.start()

    def put(self, t: float, chunk) -> None:
        self._q.put((t, chunk))

    def put_event(self, t: float, code: int, text: str = "") -> None:
        """A link event (LINK_LOST, LINK_RESTORED), in order with the data."""
        self._q.put((t, _Event(code, text)))

    def _loop(self) -> None:
        q = self._q
        while True:
            item = q.get()
            batch = [item]
            try:
                while len(batch) < 4096:
                    batch.append(q.get_nowait())
            except queue.Empty:
                pass
            stop = False
            for it in batch:
                if it is _STOP:
                    stop = True
                    continue
                try:
                    self._write(*it)
                    self.records += 1
                except Exception as exc:  # noqa: BLE001 - report, keep draining
                    self.error = str(exc)
            if stop:
                self._close()
                return

    def close(self) -> None:
        """Write everything queued, then close (blocks until done)."""
        self._q.put(_STOP)
        self._thread.join()

    @property
    def backlog(self) -> int:
        return self._q.qsize()


class SerialCapture(_Writer):
    """Raw serial bytes with host receive times (format above)."""

    def __init__(self, path, max_bytes: int | None = None) -> None:
        self.path = Path(path)
        self.max_bytes = max_bytes
        self.files = [self.path]
        self.bytes = 0
        self._n = 0
        self._size = 0
        try:
            self._f = open(self.path, "wb")  # noqa: SIM115
        except OSError as exc:
            raise ValueError(f"cannot write capture {self.path}: {exc.strerror}") from None
        self._f.write(_HEADER)
        self._size = len(_HEADER)
        super().__init__()

    def _write(self, t: float, chunk) -> None:
        if type(chunk) is _Event:
            body = bytes((chunk.code,)) + chunk.text.encode("utf-8", "replace")[:4000]
            rec = _REC.pack(t, EVENT_FLAG | len(body))
            self._f.write(rec)
            self._f.write(body)
            self._size += len(rec) + len(body)
            return
        rec = _REC.pack(t, len(chunk))
        if self.max_bytes and self._size + len(rec) + len(chunk) > self.max_bytes \
                and self._size > len(_HEADER):
            self._f.close()
            self._n += 1
            p = _rotated(self.path, self._n)
            self.files.append(p)
            self._f = open(p, "wb")  # noqa: SIM115
            self._f.write(_HEADER)
            self._size = len(_HEADER)
        self._f.write(rec)
        self._f.write(chunk)
        self._size += len(rec) + len(chunk)
        self.bytes += len(chunk)

    def _close(self) -> None:
        self._f.close()


def read_capture(path):
    """Iterate (host_time, bytes) over the data records of one serial capture file."""
    with open(path, "rb") as f:
        head = f.read(len(_HEADER))
        if head[:len(CAPTURE_MAGIC)] != CAPTURE_MAGIC:
            raise ValueError(f"{path}: not an accel-rt serial capture")
        while True:
            rec = f.read(_REC.size)
            if len(rec) < _REC.size:
                return
            t, n = _REC.unpack(rec)
            data = f.read(n & ~EVENT_FLAG)
            if len(data) < n & ~EVENT_FLAG:
                return
            if not n & EVENT_FLAG:
                yield t, data


class CanCapture(_Writer):
    """python-can messages to a python-can writer chosen by the file suffix."""

    def __init__(self, path, max_bytes: int | None = None) -> None:
        import can

        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix == ".db":
            raise ValueError(f"{path}: .db capture is not supported (python-can's SQLite "
                             "writer drops frames on stop); use .blf, .asc or .log")
        try:
            if max_bytes:
                self._log = can.SizedRotatingLogger(str(self.path), max_bytes=max_bytes)
            else:
                self._log = can.Logger(str(self.path))
        except (ValueError, OSError) as exc:
            raise ValueError(f"cannot write CAN capture {path}: {exc}") from None
        self.messages = 0
        super().__init__()

    def put(self, t: float, chunk) -> None:  # chunk: list of can.Message
        self._q.put((t, chunk))

    def _write(self, t: float, msgs) -> None:
        if type(msgs) is _Event:
            return  # a python-can log has no record for it (docs/REPLAY.md)
        for m in msgs:
            self._log.on_message_received(m)
        self.messages += len(msgs)

    def _close(self) -> None:
        self._log.stop()

    @property
    def files(self) -> list:
        return [self.path]


def open_capture(path, kind: str, max_bytes: int | None = None):
    """SerialCapture for serial sources, CanCapture for CAN/DBC sources."""
    if kind == "serial":
        return SerialCapture(path, max_bytes)
    return CanCapture(path, max_bytes)
