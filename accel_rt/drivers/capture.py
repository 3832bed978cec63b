"""Lossless capture of the raw input, written off the hot path, with size-based rotation.

Serial capture file format (``.artcap``; little-endian)::

    header   16 bytes  b"ACCELRT-CAP\\x00" + uint16 version (1) + uint16 reserved (0)
    record   repeated: float64 host receive time (Unix seconds, time.time())
                       uint32  n, number of bytes
                       n bytes exactly as read from the port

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

__all__ = ["SerialCapture", "CanCapture", "read_capture", "CAPTURE_MAGIC", "open_capture"]

CAPTURE_MAGIC = b"ACCELRT-CAP\x00"
_HEADER = CAPTURE_MAGIC + struct.pack("<HH", 1, 0)
_REC = struct.Struct("<dI")
_STOP = object()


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

    def _write(self, t: float, chunk: bytes) -> None:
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
    """Iterate (host_time, bytes) over one serial capture file."""
    with open(path, "rb") as f:
        head = f.read(len(_HEADER))
        if head[:len(CAPTURE_MAGIC)] != CAPTURE_MAGIC:
            raise ValueError(f"{path}: not an accel-rt serial capture")
        while True:
            rec = f.read(_REC.size)
            if len(rec) < _REC.size:
                return
            t, n = _REC.unpack(rec)
            data = f.read(n)
            if len(data) < n:
                return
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
