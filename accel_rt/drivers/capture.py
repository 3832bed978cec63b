"""Lossless capture of the raw input, written off the hot path, with size-based rotation,
and the one reader of serial captures (versions 1, 2 and 3).

Serial capture file (``.artcap``, little-endian), version 3::

    header   16 bytes  b"ACCELRT-CAP\\x00" + uint16 version (3) + uint16 reserved (0)
    record   repeated, 32 + n bytes:
             4   marker b"\\xa5RC\\x5a"
             1   kind (DATA 0, LINK_LOST 1, LINK_RESTORED 2, CONTEXT 3, SKIPPED 4,
                 FLUSH 5, PIECE 6)
             1   reserved (0)
             2   reserved (0)
             8   float64 host time (Unix seconds of the receive, time.time())
             8   uint64 seq: a DATA record's number in the recording (0, 1, …, continued
                 across the pieces of a rotation); for the other kinds the seq of the
                 next DATA record
             4   uint32 n, payload length
             n   payload
             4   uint32 CRC-32 (ISO-HDLC, zlib.crc32) over the 28 header bytes + payload

    payloads: DATA — the bytes exactly as read from the port; LINK_LOST — UTF-8 text of
    the error that ended the link; LINK_RESTORED — empty; CONTEXT — the latest DeviceInfo
    frame seen before this piece began (serial frame bytes), so that a piece replays
    alone; SKIPPED — uint64 first, uint64 last: the DATA records the live run captured but
    did not estimate (it was more than --max-lag behind); FLUSH — uint64 s: the live run
    dropped a frame cut off by silence (SPEC §7) right after DATA record s; PIECE —
    uint32 piece number, then the UTF-8 name of the recording's first file.

Reading: ``scan_capture`` indexes every record once (the one parser of the layout);
``CaptureScan.data_records``/``data_stream`` read the data records through that index
(``read_capture``, the replay's capture input) and ``event_value`` decodes an event's
payload (the inverse of the writer's packing). The reader resynchronises after a damaged
record by searching the next marker whose record has a good CRC, counting the bytes it
skipped. Version 2 (record = float64 time, uint32 n with bit 31 set for an event, n bytes)
and version 1 (no events) are still read; after a bad length a plausibility scan finds the
next record.

Rotation: when a file would pass ``max_bytes`` the next piece is opened as
``NAME.000001.EXT``, ``NAME.000002.EXT``, … (the first keeps the given name, so a
directory listing sorts the pieces in recording order). Each piece starts with the header,
a PIECE record and, once the sensor announced itself, a CONTEXT record. Concatenated
pieces (``cat``) are one valid capture: a header mid-stream starts the next piece.

CAN capture: python-can writers chosen by suffix (``.blf``, ``.asc``, ``.log``, ``.csv``,
``.trc``; ``.mf4`` with asammdf); ``.db`` is refused (python-can's SqliteWriter drops
frames on stop). With ``max_bytes`` the pieces are named as above (``NAME.000001.blf``…);
each starts with the latest DeviceInfo messages (their original timestamps), which a
replay of the whole set recognises and skips.

Both run a writer thread fed by an unbounded queue: the reader only enqueues, so a slow
disk never delays the pipeline and the estimator falling behind never loses capture. The
writer wakes at most every 10 ms and writes what gathered in one call (at 1000 reads/s,
one write per read cost a tenth of the host's CPU in wake-ups and system calls). A
failed write (full disk, I/O error, vanished directory) never stops the run: it is said
at once through ``on_error`` (a callable taking one sentence), counted (``records_lost``,
``bytes_lost``, ``write_errors``) and retried with the next batch. ``records`` and
``bytes`` count what the file holds (records handed completely to the OS).
"""

from __future__ import annotations

import math
import os
import queue
import re
import struct
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = [
    "SerialCapture",
    "CanCapture",
    "read_capture",
    "CAPTURE_MAGIC",
    "open_capture",
    "LINK_LOST",
    "LINK_RESTORED",
    "CONTEXT",
    "SKIPPED",
    "FLUSH",
    "PIECE",
    "DATA",
    "EVENT_FLAG",
    "CaptureScan",
    "CaptureEvent",
    "scan_capture",
    "CaptureError",
    "event_value",
    "piece_path",
    "rotation_set",
    "recording_members",
    "piece_number",
    "CAPTURE_VERSION",
    "plausible_time",
]

CAPTURE_MAGIC = b"ACCELRT-CAP\x00"
CAPTURE_VERSION = 3
HEADER_LEN = 16
_HEADER = CAPTURE_MAGIC + struct.pack("<HH", CAPTURE_VERSION, 0)
MARKER = b"\xa5RC\x5a"
_V3 = struct.Struct("<4sBBHdQI")  # 28 bytes
_CRC = struct.Struct("<I")
_V2 = struct.Struct("<dI")
_U64x2 = struct.Struct("<QQ")
_U64 = struct.Struct("<Q")
_PIECE = struct.Struct("<I")
_STOP = object()
EVENT_FLAG = 0x8000_0000
DATA, LINK_LOST, LINK_RESTORED, CONTEXT, SKIPPED, FLUSH, PIECE = range(7)
_KINDS = 7
#: Larger records are taken as damage (one read of a port is far smaller).
MAX_RECORD = 1 << 24
#: Host times outside [0, this] (year 2200) are defects of their record.
MAX_TIME = 7.3e9
#: A v1/v2 record whose time is farther than this from its predecessor's is implausible.
_NEAR = 86400.0


class CaptureError(ValueError):
    """The file is not a capture this reader can read (one sentence)."""


def plausible_time(t: float) -> bool:
    return math.isfinite(t) and 0.0 <= t <= MAX_TIME


def piece_path(path: Path, n: int) -> Path:
    """The n-th piece of a rotation (0: the name given)."""
    path = Path(path)
    return path if n == 0 else path.with_name(f"{path.stem}.{n:06d}{path.suffix}")


_PIECE_RE = re.compile(r"^(?P<stem>.+)\.(?P<n>\d{1,9})(?P<ext>\.[^.]+)$")
# python-can's SizedRotatingLogger default: STEM_YYYY-mm-ddTHHMMSS_#NNN.EXT (+ STEM.EXT last)
_PYCAN_RE = re.compile(r"^(?P<stem>[^.]+)_\d{4}-\d{2}-\d{2}T\d{6}_#(?P<n>\d+)(?P<ext>\..+)$")


def piece_number(path: Path) -> int | None:
    """The rotation piece number a file name carries (``NAME.000003.EXT`` → 3,
    python-can's ``NAME_<time>_#003.EXT`` → 3), None for a plain name."""
    name = Path(path).name
    m = _PIECE_RE.match(name) or _PYCAN_RE.match(name)
    return int(m["n"]) if m else None


def _listing(path: Path) -> list[str]:
    try:
        return [p.name for p in path.parent.iterdir() if p.is_file()]
    except OSError:
        return []


def rotation_set(first: Path, siblings=None) -> tuple[list[Path], list[str]]:
    """The pieces of the recording that ``first`` starts, in order, and one sentence per
    missing middle piece (``siblings``: the directory's file names, listed if None).

    ``NAME.EXT`` is followed by ``NAME.000001.EXT``, … (our rotation); a piece
    ``NAME.000004.EXT`` given while ``NAME.EXT`` exists is that piece alone, without
    ``NAME.EXT`` the pieces from it on; python-can's own rotation (``NAME_<time>_#NNN.EXT``
    pieces, ``NAME.EXT`` written last) is recognised from any of its names."""
    first = Path(first)
    names = _listing(first) if siblings is None else list(siblings)
    m = _PIECE_RE.match(first.name)
    if m:
        base = first.with_name(m["stem"] + m["ext"])
        if base.name in names:
            return [first], []
        stem, ext, lo = m["stem"], m["ext"], int(m["n"])
        pieces, notes = (
            [],
            [
                f"{base.name}, the first piece of the recording, is missing; "
                f"replaying from {first.name}"
            ],
        )
    else:
        pc = _pycan_set(first, names)
        if pc is not None:
            return pc, []
        stem, ext, lo = first.stem, first.suffix, 1
        pieces, notes = [first], []
    nums = {}
    for name in names:
        q = _PIECE_RE.match(name)
        if q and q["stem"] == stem and q["ext"] == ext and int(q["n"]) >= lo:
            nums[int(q["n"])] = first.with_name(name)
    for n in range(lo, max(nums, default=0) + 1):
        if n in nums:
            pieces.append(nums[n])
        else:
            notes.append(
                f"{piece_path(first.with_name(stem + ext), n).name} is missing from "
                f"the recording {stem + ext} (its data are a gap)"
            )
    return pieces, notes


def _pycan_set(path: Path, names) -> list[Path] | None:
    """python-can's default rotation: ``STEM_<time>_#NNN.EXT`` pieces in order, then
    ``STEM.EXT`` (the piece being written last); None if ``path`` is not part of one."""
    m = _PYCAN_RE.match(path.name)
    if m:
        stem, ext = m["stem"], m["ext"]
    else:
        stem, ext = path.name.split(".")[0], "".join(path.suffixes[-2:])
    found = []
    for name in names:
        q = _PYCAN_RE.match(name)
        if q and q["stem"] == stem and q["ext"] == ext:
            found.append((int(q["n"]), path.with_name(name)))
    if not found:
        return None
    base = path.with_name(stem + ext)
    return [p for _, p in sorted(found)] + ([base] if base.name in names else [])


def recording_members(names) -> dict[str, list[str]]:
    """Group a directory's file names into recordings: {the name that starts it: every
    member's name, in order}; a name in no group is its own recording."""
    names = sorted(names)
    taken: set = set()
    groups: dict = {}
    for name in names:
        if name in taken:
            continue
        m = _PIECE_RE.match(name)
        if m and (m["stem"] + m["ext"]) in names:
            continue  # a piece of a base listed too: grouped under it
        pieces, _ = rotation_set(Path(name), names)
        members = [p.name for p in pieces]
        groups[name] = members
        taken.update(members)
    return groups


# -- writing ---------------------------------------------------------------------------


def _errtext(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


#: how long the capture's writer lets reads gather before writing them (s)
_GATHER_S = 0.01


class _Writer:
    """The writer thread and its counters (see the module docstring)."""

    what = "capture"

    def __init__(self) -> None:
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.records = 0  # data records the file(s) hold
        self.events = 0  # event records the file(s) hold
        self.bytes = 0  # payload bytes of those data records
        self.records_lost = 0
        self.bytes_lost = 0
        self.write_errors = 0
        self.error: str | None = None  # the latest failure, one sentence
        self.on_error = None  # callable(sentence), called from the writer thread
        self._failing = False
        self._thread = threading.Thread(target=self._loop, name="capture", daemon=True)
        self._thread.start()

    def put(self, t: float, chunk) -> None:
        self._q.put((DATA, t, chunk))

    def put_event(self, t: float, code: int, text="") -> None:
        """An event record (LINK_LOST, LINK_RESTORED, SKIPPED, FLUSH), in order with the
        data put so far by the same thread."""
        self._q.put((code, t, text))

    def _loop(self) -> None:
        q = self._q
        while True:
            batch = [q.get()]
            if batch[0] is not _STOP:
                # let the reads of the next few ms gather: one write (and one wake-up of
                # this thread) per ~10 ms rather than per read, 1000 a second at 10 kHz
                # of 10-sample frames; the queue holds them meanwhile, as before
                time.sleep(_GATHER_S)
            try:
                while len(batch) < 4096:
                    batch.append(q.get_nowait())
            except queue.Empty:
                pass
            stop = batch[-1] is _STOP or _STOP in batch
            items = [it for it in batch if it is not _STOP]
            if items:
                try:
                    self._write_batch(items)
                except Exception as exc:  # noqa: BLE001 - never let the thread die
                    self._failed(f"{type(exc).__name__}: {exc}")
            if stop:
                try:
                    self._close()
                except Exception as exc:  # noqa: BLE001
                    self._failed(f"closing failed ({_errtext(exc)})")
                return

    def _failed(self, reason: str) -> None:
        self.write_errors += 1
        sentence = f"cannot write {self.what} {self.current}: {reason}"
        first = not self._failing or sentence != self.error
        self.error = sentence
        self._failing = True
        if first and self.on_error is not None:
            try:
                self.on_error(sentence)
            except Exception:  # noqa: BLE001
                pass

    def _recovered(self) -> None:
        if self._failing:
            self._failing = False
            if self.on_error is not None:
                try:
                    self.on_error(
                        f"{self.what} {self.current}: writing again "
                        f"({self.records_lost} records lost so far)"
                    )
                except Exception:  # noqa: BLE001
                    pass

    def close(self) -> None:
        """Write everything queued, then close (blocks until done)."""
        self._q.put(_STOP)
        self._thread.join()

    @property
    def backlog(self) -> int:
        return self._q.qsize()

    def counts(self) -> dict:
        return {
            "capture_records": self.records,
            "capture_bytes": self.bytes,
            "capture_records_lost": self.records_lost,
            "capture_bytes_lost": self.bytes_lost,
            "capture_write_errors": self.write_errors,
            "capture_files": len(self.files),
        }


def _info_frame(buf) -> bytes | None:
    """The last complete DeviceInfo serial frame in ``buf`` (a cheap find, then the
    frame CRCs checked), or None."""
    from firmware_protocol import SerialDecoder
    from firmware_protocol.frames import DeviceInfo

    pat = b"\xa5\x5a\x01"
    at = buf.rfind(pat)
    while at >= 0:
        if at + 8 <= len(buf):
            n = int.from_bytes(buf[at + 4 : at + 6], "little")
            end = at + 12 + n
            if n <= 1036 and end <= len(buf):
                frame = bytes(buf[at:end])
                dec = SerialDecoder()
                if any(type(f) is DeviceInfo for f in dec.feed(frame)):
                    return frame
        at = buf.rfind(pat, 0, at)
    return None


class SerialCapture(_Writer):
    """Raw serial bytes with host receive times (format above)."""

    def __init__(self, path, max_bytes: int | None = None) -> None:
        self.path = Path(path)
        self.max_bytes = max_bytes
        self.files: list = []
        self.current = self.path
        self._n = 0
        self._seq = 0
        self._size = 0
        self._piece_data = 0
        self._info: bytes | None = None
        self._tail = b""
        self._fd = None
        try:
            self._open(self.path)
        except OSError as exc:
            raise ValueError(f"cannot write capture {self.path}: {_errtext(exc)}") from None
        super().__init__()

    # the records --------------------------------------------------------------------
    @staticmethod
    def _record(kind: int, t: float, seq: int, payload) -> bytes:
        head = _V3.pack(MARKER, kind, 0, 0, t, seq, len(payload))
        return b"".join((head, payload, _CRC.pack(zlib.crc32(payload, zlib.crc32(head)))))

    def _open(self, p: Path) -> None:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        if p not in self.files:
            self.files.append(p)
        start = [
            _HEADER,
            self._record(
                PIECE,
                0.0,
                self._seq,
                _PIECE.pack(self._n) + self.path.name.encode("utf-8", "replace"),
            ),
        ]
        if self._info is not None:
            start.append(self._record(CONTEXT, 0.0, self._seq, self._info))
        head = b"".join(start)
        try:
            _write_all(fd, head)
        except OSError:
            os.close(fd)
            raise
        self._fd = fd
        self.current = p
        self._size = len(head)
        self._piece_data = 0

    def _rotate(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        self._n += 1
        self.current = piece_path(self.path, self._n)
        self._open(self.current)

    def _write_batch(self, items) -> None:
        parts: list = []
        ends: list = []  # (end offset in the blob, kind, payload bytes)
        size = 0
        rec = self._record
        for kind, t, payload in items:
            if kind == DATA:
                self._seq += 1
                self._scan_info(payload)
                r = rec(DATA, t, self._seq - 1, payload)
                if (
                    self.max_bytes
                    and self._piece_data
                    and self._size + size + len(r) > self.max_bytes
                ):
                    self._flush_parts(parts, ends)
                    parts, ends, size = [], [], 0
                    try:
                        self._rotate()
                    except OSError as exc:
                        self._fd = None
                        self._failed(_errtext(exc))
                nb = len(payload)
            else:
                if kind == LINK_LOST:
                    body = str(payload or "").encode("utf-8", "replace")[:4000]
                elif kind == SKIPPED:
                    body = _U64x2.pack(*payload)
                elif kind == FLUSH:
                    body = _U64.pack(payload)
                else:
                    body = b""
                r = rec(kind, t, self._seq, body)
                nb = -1
            parts.append(r)
            size += len(r)
            ends.append((size, nb))
            if kind == DATA:
                self._piece_data += 1
        self._flush_parts(parts, ends)

    def _flush_parts(self, parts, ends) -> None:
        if not parts:
            return
        blob = b"".join(parts)
        written = 0
        err = None
        if self._fd is None:  # the piece could not be opened: try again
            try:
                self._open(self.current)
            except OSError as exc:
                err = exc
        if err is None:
            try:
                written = _write_all(self._fd, blob)
            except _Partial as p:
                written, err = p.written, p.exc
        if err is not None and self._fd is not None and written:
            # a record cut by the failure: cut the file back to its last whole record, so
            # it holds only what is counted (and reads clean)
            whole = max([e for e, _ in ends if e <= written], default=0)
            if whole < written:
                try:
                    os.ftruncate(self._fd, self._size + whole)
                    os.lseek(self._fd, self._size + whole, os.SEEK_SET)
                    written = whole
                except OSError:
                    pass
        self._size += written
        for end, nb in ends:
            ok = end <= written
            if nb >= 0:
                if ok:
                    self.records += 1
                    self.bytes += nb
                else:
                    self.records_lost += 1
                    self.bytes_lost += nb
            elif ok:
                self.events += 1
        if err is not None:
            self._failed(_errtext(err))
        else:
            self._recovered()

    def _scan_info(self, chunk) -> None:
        # the latest DeviceInfo, for the CONTEXT record of the next piece
        if b"\xa5\x5a\x01" in chunk or (
            self._tail and b"\xa5\x5a\x01" in self._tail + bytes(chunk[:64])
        ):
            f = _info_frame(self._tail + bytes(chunk))
            if f is not None:
                self._info = f
        self._tail = bytes(chunk[-64:])

    def _close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class _Partial(OSError):
    def __init__(self, written: int, exc: OSError) -> None:
        super().__init__(exc.errno, exc.strerror)
        self.written, self.exc = written, exc


def _write_all(fd: int, blob: bytes) -> int:
    mv = memoryview(blob)
    done = 0
    while done < len(blob):
        try:
            k = os.write(fd, mv[done:])
        except OSError as exc:
            raise _Partial(done, exc) from None
        if k <= 0:
            raise _Partial(done, OSError(28, "No space left on device"))
        done += k
    return done


class CanCapture(_Writer):
    """python-can messages to a python-can writer chosen by the file suffix."""

    what = "CAN capture"

    def __init__(self, path, max_bytes: int | None = None, info_ids=()) -> None:
        import can

        self._can = can
        self.path = Path(path)
        self.current = self.path
        suffix = self.path.suffix.lower()
        if suffix == ".db":
            raise ValueError(
                f"{path}: .db capture is not supported (python-can's SQLite "
                "writer drops frames on stop); use .blf, .asc or .log"
            )
        self.max_bytes = max_bytes
        self.files = [self.path]
        self._n = 0
        self._info_ids = frozenset(info_ids)
        self._info: dict = {}  # arbitration id → the latest DeviceInfo message of that id
        self._pending = 0  # messages handed to the writer since its last good flush
        self._broken = False
        try:
            self._log = can.Logger(str(self.path))
        except (ValueError, OSError) as exc:
            raise ValueError(f"cannot write CAN capture {path}: {_errtext(exc)}") from None
        if max_bytes and not hasattr(self._log, "file_size"):
            self._log.stop()
            raise ValueError(
                f"{path}: python-can's {suffix} writer cannot rotate (it does "
                "not report its size); use .blf, .asc, .log, .csv or .trc"
            )
        self.messages = 0
        super().__init__()

    def put(self, t: float, chunk) -> None:  # chunk: list of can.Message
        self._q.put((DATA, t, chunk))

    def _write_batch(self, items) -> None:
        for kind, _t, msgs in items:
            if kind != DATA:
                continue  # a python-can log has no record for it (docs/REPLAY.md)
            n = len(msgs)
            before = self.records
            if self._broken:
                self.records_lost += n
                continue
            try:
                ids = self._info_ids
                # a read can hold thousands of messages: the size is checked every 256
                for a in range(0, n, 256):
                    if self.max_bytes and self._log.file_size() >= self.max_bytes:
                        self._rotate()
                    part = msgs[a : a + 256]
                    for m in part:
                        self._log.on_message_received(m)
                        if m.arbitration_id in ids:  # in the order last received
                            self._info.pop(m.arbitration_id, None)
                            self._info[m.arbitration_id] = m
                    self.records += len(part)
                    self.messages += len(part)
            except Exception as exc:  # noqa: BLE001 - OSError, struct.error, …
                # python-can's writers buffer: what they held is lost with the file's tail
                # (counted at close, from what the files hold)
                self._broken = True
                self.records_lost += n - (self.records - before)
                self._failed(_errtext(exc))

    def _rotate(self) -> None:
        self._log.stop()
        self._n += 1
        p = piece_path(self.path, self._n)
        self.files.append(p)
        self.current = p
        self._log = self._can.Logger(str(p))
        for m in self._info.values():  # the sensor's identity, so the piece replays alone
            self._log.on_message_received(m)

    def _close(self) -> None:
        if self._broken:
            try:
                self._log.stop()
            except Exception:  # noqa: BLE001 - the file is already known bad
                pass
            self._recount()
            return
        try:
            self._log.stop()
        except Exception as exc:  # noqa: BLE001
            self._failed(f"closing failed ({_errtext(exc)})")
            self._recount()

    def _recount(self) -> None:
        """After a failure, count what the files really hold (python-can's writers lose
        their buffer with the error)."""
        from ..replay.logs import iter_log

        total = 0
        for p in self.files:
            try:
                for buf in iter_log(p, defects=[]):
                    total += len(buf)
            except Exception:  # noqa: BLE001 - unreadable: holds nothing usable
                pass
        lost = self.records - total
        if lost > 0:
            self.records -= lost
            self.records_lost += lost


def open_capture(path, kind: str, max_bytes: int | None = None, info_ids=(), layout=None):
    """SerialCapture for serial sources, CanCapture for CAN/DBC sources (``info_ids``, or
    those of the CanLayout ``layout``: the DeviceInfo message ids, carried into each
    rotation piece)."""
    if kind == "serial":
        return SerialCapture(path, max_bytes)
    if layout is not None and not info_ids:
        from firmware_protocol.can_codec import INFO_IDENTITY, INFO_SCALE, INFO_TIMING

        info_ids = [layout.arbitration_id(m) for m in (INFO_IDENTITY, INFO_TIMING, INFO_SCALE)]
    return CanCapture(path, max_bytes, info_ids)


# -- reading ---------------------------------------------------------------------------


def event_value(kind: int, payload: bytes):
    """What an event record's payload says (the inverse of the writer's packing):
    LINK_LOST/LINK_RESTORED the text, SKIPPED (first, last) data record numbers, FLUSH the
    data record number flushed after, PIECE (piece number, the recording's first file's
    name), CONTEXT the DeviceInfo frame bytes; None for a payload too short for its kind."""
    if kind in (LINK_LOST, LINK_RESTORED):
        return bytes(payload).decode("utf-8", "replace")
    if kind == SKIPPED:
        return _U64x2.unpack_from(payload) if len(payload) >= _U64x2.size else None
    if kind == FLUSH:
        return _U64.unpack_from(payload)[0] if len(payload) >= _U64.size else None
    if kind == PIECE:
        if len(payload) < _PIECE.size:
            return None
        return (
            _PIECE.unpack_from(payload)[0],
            bytes(payload[_PIECE.size :]).decode("utf-8", "replace"),
        )
    return bytes(payload)


class CaptureEvent(NamedTuple):
    """A record other than DATA: ``before`` data records precede it in its file."""

    before: int
    time: float
    kind: int
    payload: bytes

    @property
    def value(self):
        """The payload decoded (:func:`event_value`)."""
        return event_value(self.kind, self.payload)


@dataclass
class CaptureScan:
    """The records of one capture file (or of concatenated pieces): index arrays into
    the file's bytes, events, and the defects found. ``data_records`` and
    ``data_stream`` read the data records through the index (the bytes scanned)."""

    name: str
    versions: list = field(default_factory=list)
    times: list = field(default_factory=list)  # data records
    offs: list = field(default_factory=list)
    lens: list = field(default_factory=list)
    seqs: list = field(default_factory=list)  # None for v1/v2 records
    #: CaptureEvent (data records before it, time, kind, payload) for every other record
    events: list = field(default_factory=list)
    pieces: list = field(default_factory=list)  # (data records before it, piece number)
    skipped_bytes: int = 0
    damaged: int = 0  # places where a damaged stretch was skipped
    bad_timestamps: int = 0
    first_bad_timestamp: int | None = None
    truncated_at: int | None = None  # byte offset of a record cut off by the file's end
    unknown: int = 0  # records of a kind this reader does not know (skipped)
    size: int = 0

    def data_records(self, data, a: int = 0, b: int | None = None):
        """(host time, bytes as read) of data records a … b-1, in order."""
        mv = memoryview(data)
        b = len(self.offs) if b is None else b
        offs, lens, times = self.offs, self.lens, self.times
        for k in range(a, b):
            o = offs[k]
            yield times[k], bytes(mv[o : o + lens[k]])

    def data_stream(self, data, a: int, b: int) -> tuple[bytes, np.ndarray]:
        """The payloads of data records a … b-1 back to back, and where each ends in it."""
        mv = memoryview(data)
        lens = self.lens[a:b]
        stream = b"".join(mv[o : o + n] for o, n in zip(self.offs[a:b], lens, strict=True))
        return stream, np.cumsum(np.asarray(lens, dtype=np.int64))

    def skip(self, pos: int, to: int) -> None:
        """A damaged stretch [pos, to) skipped."""
        self.damaged += 1
        self.skipped_bytes += to - pos

    def stop_at(self, pos: int, end: int, cut: bool) -> int:
        """Nothing readable from pos to the end: a record the end cut off, or damage."""
        if cut:
            self.truncated_at = pos
        else:
            self.skip(pos, end)
        return end

    def defects(self) -> list[str]:
        out = []
        if self.damaged:
            out.append(
                f"{self.name}: {self.damaged} damaged stretch"
                f"{'es' if self.damaged > 1 else ''} skipped ({self.skipped_bytes} "
                "bytes); the records after each were recovered"
            )
        if self.bad_timestamps:
            out.append(
                f"{self.name}: {self.bad_timestamps} records with unusable "
                f"timestamps (first: record {self.first_bad_timestamp}); the "
                "previous record's time was used"
            )
        if self.truncated_at is not None:
            out.append(
                f"{self.name} is truncated at byte {self.truncated_at} (of "
                f"{self.size}) after {len(self.offs)} records"
            )
        return out


def scan_capture(data, name: str = "capture") -> CaptureScan:
    """Index every record of a serial capture held in ``data`` (bytes)."""
    L = len(data)
    if L < HEADER_LEN or data[: len(CAPTURE_MAGIC)] != CAPTURE_MAGIC:
        raise CaptureError(f"{name}: not an accel-rt serial capture (bad header)")
    s = CaptureScan(name, size=L)
    pos = 0
    while pos < L:
        if data[pos : pos + len(CAPTURE_MAGIC)] != CAPTURE_MAGIC or pos + HEADER_LEN > L:
            s.truncated_at = pos
            break
        version = struct.unpack_from("<H", data, pos + len(CAPTURE_MAGIC))[0]
        if version not in (1, 2, 3):
            if not s.versions:
                raise CaptureError(
                    f"{name}: capture format version {version} is not "
                    "supported (this accel-rt reads versions 1 to 3)"
                )
            s.damaged += 1
            nxt = data.find(CAPTURE_MAGIC, pos + 1)
            s.skipped_bytes += (L if nxt < 0 else nxt) - pos
            if nxt < 0:
                break
            pos = nxt
            continue
        s.versions.append(version)
        pos += HEADER_LEN
        pos = (_scan_v3 if version == 3 else _scan_v12)(data, pos, s, version)
    _fix_times(s)
    return s


def _header_at(data, pos: int) -> bool:
    return data.startswith(CAPTURE_MAGIC, pos)


def _v3_ok(data, pos: int, L: int):
    """(kind, t, seq, n, end) of a good v3 record at pos, else None."""
    if pos + 32 > L:
        return None
    mark, kind, _r1, _r2, t, seq, n = _V3.unpack_from(data, pos)
    if mark != MARKER or kind >= 64 or n > MAX_RECORD:
        return None
    end = pos + 32 + n
    if end > L:
        return None
    crc = _CRC.unpack_from(data, end - 4)[0]
    if zlib.crc32(memoryview(data)[pos : end - 4]) != crc:
        return None
    return kind, t, seq, n, end


def _scan_v3(data, pos: int, s: CaptureScan, version: int) -> int:
    L = len(data)
    mv = memoryview(data)
    while pos < L:
        rec = _v3_ok(data, pos, L)
        if rec is not None:
            kind, t, seq, n, end = rec
            body = pos + 28
            if kind == DATA:
                s.times.append(t)
                s.offs.append(body)
                s.lens.append(n)
                s.seqs.append(seq)
            elif kind < _KINDS:
                if kind == PIECE:
                    s.pieces.append(
                        (len(s.offs), _PIECE.unpack_from(data, body)[0] if n >= 4 else 0)
                    )
                s.events.append(CaptureEvent(len(s.offs), t, kind, bytes(mv[body : body + n])))
            else:
                s.unknown += 1
            pos = end
            continue
        if _header_at(data, pos):
            return pos  # the next piece of a concatenation
        # damage (or the cut end of the file): the next good record or header
        q, at, is_header = pos + 1, -1, False
        while True:
            a = data.find(MARKER, q)
            b = data.find(CAPTURE_MAGIC, q)
            if b >= 0 and (a < 0 or b < a):
                at, is_header = b, True
                break
            if a < 0:
                break
            if _v3_ok(data, a, L) is not None:
                at = a
                break
            q = a + 1
        if at < 0:  # nothing good after pos: a record cut off by the file's end, or damage
            return s.stop_at(pos, L, _cut_v3(data, pos, L))
        s.skip(pos, at)
        if is_header:
            return at
        pos = at
    return pos


def _cut_v3(data, pos: int, L: int) -> bool:
    """A record header (or its start) whose record the end of the file cut off."""
    tail = data[pos : pos + 4]
    if pos + 28 > L:
        return MARKER.startswith(tail)
    mark, kind, _r1, _r2, t, seq, n = _V3.unpack_from(data, pos)
    return mark == MARKER and n <= MAX_RECORD and pos + 32 + n > L


def _v12_struct(data, pos: int, L: int, version: int):
    """(t, n, is_event, end) if a record with a plausible length starts at pos."""
    if pos + 12 > L or data.startswith(CAPTURE_MAGIC, pos):
        return None
    t, n = _V2.unpack_from(data, pos)
    ev = bool(n & EVENT_FLAG) and version >= 2
    if ev:
        n &= ~EVENT_FLAG
        if n > 4001:
            return None
    elif n > MAX_RECORD:
        return None
    end = pos + 12 + n
    if end > L:
        return None
    return t, n, ev, end


def _time_near(t: float, t_ref) -> bool:
    if not plausible_time(t):
        return False
    return t_ref is None or abs(t - t_ref) <= _NEAR


def _v12_accept(data, pos: int, L: int, version: int, t_ref):
    """The record at pos if it starts a plausible chain: its length leads to the file's
    end, a header, or up to three more records of which one has a time near the ones
    before (a record with an unusable time is still a record)."""
    r = _v12_struct(data, pos, L, version)
    if r is None:
        return None
    ref = r[0] if _time_near(r[0], t_ref) else t_ref
    near = _time_near(r[0], t_ref)
    end = r[3]
    for _ in range(3):
        if end == L or _header_at(data, end):
            return r
        r2 = _v12_struct(data, end, L, version)
        if r2 is None:
            return None
        if _time_near(r2[0], ref):
            if near or _time_near(r2[0], t_ref):
                return r
            near = True
        end = r2[3]
    return r if near else None


def _scan_v12(data, pos: int, s: CaptureScan, version: int) -> int:
    L = len(data)
    t_ref = None
    while pos < L:
        if _header_at(data, pos):
            return pos
        r = _v12_accept(data, pos, L, version, t_ref)
        if r is not None:
            t, n, ev, end = r
            if ev:
                code = data[pos + 12] if n else 0
                kind = {1: LINK_LOST, 2: LINK_RESTORED}.get(code)
                if kind is None:
                    s.unknown += 1
                else:
                    s.events.append(CaptureEvent(len(s.offs), t, kind, bytes(data[pos + 13 : end])))
            else:
                s.times.append(t)
                s.offs.append(pos + 12)
                s.lens.append(n)
                s.seqs.append(None)
            if plausible_time(t):
                t_ref = t
            pos = end
            continue
        # a bad length (or the cut end): the next position that starts a plausible chain
        q = pos + 1
        while (
            q + 12 <= L
            and not _header_at(data, q)
            and _v12_accept(data, q, L, version, t_ref) is None
        ):
            q += 1
        if q + 12 > L:
            return s.stop_at(pos, L, _v12_cut(data, pos, L, version))
        s.skip(pos, q)
        pos = q
    return pos


def _v12_cut(data, pos: int, L: int, version: int) -> bool:
    """A record (or its header) that the end of the file cut off."""
    if pos + 12 > L:
        return True
    n = _V2.unpack_from(data, pos)[1] & ~(EVENT_FLAG if version >= 2 else 0)
    return n <= MAX_RECORD and pos + 12 + n > L


def _fix_times(s: CaptureScan) -> None:
    """Unusable host times (non-finite, negative, past 2200) become the previous good
    record's (the next one's at the start), counted."""
    if not s.times:
        return
    t = np.asarray(s.times, float)
    bad = ~(np.isfinite(t) & (t >= 0) & (t <= MAX_TIME))
    ev_bad = [
        k
        for k, e in enumerate(s.events)
        if not plausible_time(e[1]) and e[2] != PIECE and e[2] != CONTEXT
    ]
    if not bad.any() and not ev_bad:
        return
    s.bad_timestamps = int(np.count_nonzero(bad)) + len(ev_bad)
    if bad.any():
        s.first_bad_timestamp = int(np.flatnonzero(bad)[0])
        good = np.flatnonzero(~bad)
        if good.size == 0:
            t[:] = 0.0
        else:
            idx = np.maximum.accumulate(np.where(bad, 0, np.arange(t.size)))
            first = good[0]
            idx[:first] = first
            t = t[idx]
        s.times = t.tolist()
    for k in ev_bad:
        before, _t, kind, body = s.events[k]
        tt = s.times[min(before, len(s.times) - 1)] if s.times else 0.0
        s.events[k] = CaptureEvent(before, tt, kind, body)


def read_capture(path):
    """Iterate (host_time, bytes) over the data records of one serial capture file
    (any version; damaged stretches skipped)."""
    path = Path(path)
    data = path.read_bytes()
    yield from scan_capture(data, path.name).data_records(data)
