"""The one reader of python-can logs, for replay and calibrate.

``iter_log(path, chunk, defects)`` yields lists of ``can.Message`` from python-can's own
reader for the suffix (.asc .blf .log .trc .csv .mf4 .db, and .gz of the text ones) and
treats a truncated or damaged file the same way whatever the format: it keeps every
message read, stops where the file stops being readable and appends one sentence to
``defects`` — ``"FILE is truncated after M messages (reason)"``. A file unreadable from
its very start raises :class:`ReplayInputError`.

What python-can's readers do at a cut, and what is done about it here:

* text logs (.asc .log .trc .csv) are read line by line; a cut inside the last line is
  parsed as a garbage message, raises (``ValueError``, ``binascii.Error``, ``KeyError``)
  or is skipped, depending on the format and the cut. A text file that does not end
  with a newline is handed to the reader without its incomplete last line (so the
  messages are exactly the complete lines') and reported "at byte N". A cut exactly at a
  line boundary cannot be told from a complete file (these formats have no length or
  count; the .asc footer ``End TriggerBlock`` is missing from real files too).
* gzip (.asc.gz …): Python's gzip stream raises ``EOFError`` at a cut and drops the
  text decompressed just before it; here the stream is decompressed directly (zlib),
  every complete line is kept and the cut reported.
* .blf: python-can's reader stops silently at a cut-off container (its objects are
  parsed as far as they are complete); the container chain is walked here (16-byte
  object headers) and the file header's file size compared with the file's.
* .db: SQLite reads a cut file as zero pages (rows with no timestamp, or "database disk
  image is malformed" part-way); the page count of the SQLite header is compared with
  the file size.

Timestamps: a message whose timestamp is not a finite number in [0, 7.3e9 s] (year
2200) gets the previous good one and is counted (``LogChunks.bad_timestamps``); one
sentence per file goes to ``defects``. The check is per chunk (min, max and sum of the
chunk's timestamps); only a chunk with something out of range is walked.
"""

from __future__ import annotations

import gc
import gzip
import io
import locale
import struct
import zlib
from itertools import islice
from operator import attrgetter
from pathlib import Path

__all__ = [
    "ReplayInputError",
    "open_log",
    "iter_log",
    "LogChunks",
    "MessageColumns",
    "MAX_TIMESTAMP",
]

#: Timestamps beyond this (year 2200, Unix seconds) are not a receive time.
MAX_TIMESTAMP = 7.3e9
_TS = attrgetter("timestamp")
_BLOCK = 1 << 16


class ReplayInputError(ValueError):
    """The input cannot be replayed (one sentence, for the user)."""


def _reason(exc: BaseException) -> str:
    text = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return text.rstrip(".")


def _base_suffix(path: Path) -> tuple[str, bool]:
    name = path.name.lower()
    gz = name.endswith(".gz")
    return Path(name[:-3] if gz else name).suffix, gz


def _kind(path: Path) -> str:
    return _base_suffix(path)[0].lstrip(".").upper() or "log"


# -- streams that stop at the last complete line ---------------------------------------


class _Prefix(io.RawIOBase):
    """The first ``limit`` bytes of a file."""

    def __init__(self, path: Path, limit: int) -> None:
        self._f = open(path, "rb")  # noqa: SIM115 - closed with the stream
        self._left = limit

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        if self._left <= 0:
            return 0
        n = self._f.readinto(memoryview(b)[: min(len(b), self._left)])
        self._left -= n
        return n

    def close(self) -> None:
        self._f.close()
        super().close()


class _Gunzip(io.RawIOBase):
    """A gzip file's text, decompressed with zlib: at a cut of the compressed data (no
    end-of-stream marker) the text after its last newline is withheld and ``cut`` says
    where (instead of ``EOFError`` and the loss of the last decompressed block)."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "rb")  # noqa: SIM115 - closed with the stream
        self._z = zlib.decompressobj(16 + zlib.MAX_WBITS)
        self._out = b""  # text ready to hand out (ends with a newline)
        self._tail = b""  # text after the last newline, held back
        self._done = False
        self.text_bytes = 0  # text handed out so far
        self.cut = None

    def readable(self) -> bool:
        return True

    def _fill(self) -> None:
        while not self._out and not self._done:
            raw = self._f.read(_BLOCK)
            if not raw:
                self._done = True
                if self._z.eof:
                    self._out, self._tail = self._tail, b""
                else:
                    at = self.text_bytes
                    self.cut = "the compressed data ends early" + (
                        f"; an incomplete line at byte {at} of the text" if self._tail else ""
                    )
                return
            data = self._z.decompress(raw)
            while self._z.eof and self._z.unused_data:  # a further gzip member
                rest = self._z.unused_data
                self._z = zlib.decompressobj(16 + zlib.MAX_WBITS)
                data += self._z.decompress(rest)
            data = self._tail + data
            k = data.rfind(b"\n") + 1
            self._out, self._tail = data[:k], data[k:]

    def readinto(self, b) -> int:
        self._fill()
        n = min(len(b), len(self._out))
        b[:n] = self._out[:n]
        self._out = self._out[n:]
        self.text_bytes += n
        return n

    def close(self) -> None:
        self._f.close()
        super().close()


def _text(raw) -> io.TextIOWrapper:
    # the encoding python-can's text readers open files with
    return io.TextIOWrapper(
        io.BufferedReader(raw, _BLOCK), encoding=locale.getpreferredencoding(False)
    )


def _last_newline(path: Path, size: int) -> int:
    """Offset just after the file's last b"\\n" (0 if none)."""
    with open(path, "rb") as f:
        end = size
        while end > 0:
            start = max(0, end - _BLOCK)
            f.seek(start)
            k = f.read(end - start).rfind(b"\n")
            if k >= 0:
                return start + k + 1
            end = start
    return 0


# -- what the binary formats' headers say ------------------------------------------------


def _blf_cut(path: Path) -> str | None:
    """Where a BLF file stops being whole: a container (object) cut off, or a file
    shorter than its header says."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(144)
            if len(head) < 40 or head[:4] != b"LOGG":
                return None
            (hsize,) = struct.unpack_from("<L", head, 4)
            (file_size,) = struct.unpack_from("<Q", head, 16)
            pos = hsize
            while pos < size:
                f.seek(pos)
                obj = f.read(16)
                if len(obj) < 16:
                    return f"an object header cut off at byte {pos} of {size}"
                sig, _, _, obj_size = struct.unpack_from("<4sHHL", obj)
                if sig != b"LOBJ" or obj_size < 16:
                    return None  # damaged, not cut: the reader says so if it matters
                if pos + obj_size > size:
                    return f"a container cut off at byte {pos} of {size}"
                pos += obj_size + obj_size % 4
            if file_size > size:  # written by python-can's stop(): the whole length
                return f"{size} of {file_size} bytes"
    except (OSError, struct.error):
        return None
    return None


def _sqlite_cut(path: Path) -> str | None:
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            h = f.read(100)
    except OSError:
        return None
    if len(h) < 100 or h[:16] != b"SQLite format 3\x00":
        return None
    page = int.from_bytes(h[16:18], "big")
    page = 65536 if page == 1 else page
    pages = int.from_bytes(h[28:32], "big")
    if pages and h[24:28] == h[92:96] and page * pages > size:
        return f"{size} of {page * pages} bytes"
    return None


# -- the reader ---------------------------------------------------------------------------


def _open(path: Path, columns: bool = False):
    """(python-can reader, check) where ``check()`` after reading says how the file was
    cut (or None). The reader class is the input registry's for the suffix
    (``can.io.MESSAGE_READERS``); ``columns``: a plain .blf read by python-can's
    ``BLFReader`` is read by its subclass ``BlfColumnsReader`` (its containers of classic CAN
    messages as :class:`MessageColumns`, anything else by python-can's own parsing)."""
    from .inputs import input_formats

    path = Path(path)
    suffix, gz = _base_suffix(path)
    fmt = input_formats().get(suffix)
    if fmt is None or fmt.can_reader is None:
        raise ReplayInputError(
            f"{path.name}: not a python-can log (no reader for {suffix or 'a file without suffix'})"
        )
    reader_cls = fmt.can_reader
    check = lambda: None  # noqa: E731
    try:
        if gz:
            with gzip.open(path, "rb") as f:
                f.read(1)  # a damaged gzip fails here, not deep inside the reader
            if fmt.text:
                raw = _Gunzip(path)
                return reader_cls(_text(raw)), lambda: raw.cut
            return reader_cls(gzip.open(path, "rb")), check  # closed by the reader's stop()
        if fmt.text:
            size = path.stat().st_size
            end = _last_newline(path, size) if size else 0
            if end < size:  # the last line is incomplete: the reader gets the others
                reader = reader_cls(_text(_Prefix(path, end)))
                return reader, lambda: f"an incomplete last line at byte {end} of {size}"
        if columns and suffix == ".blf" and reader_cls is _blf_reader():
            reader = _blf_columns()(str(path))
        else:
            reader = reader_cls(str(path))
    except (OSError, EOFError, gzip.BadGzipFile, zlib.error) as exc:
        raise ReplayInputError(f"{path.name}: cannot read ({_reason(exc)})") from None
    except ImportError as exc:
        raise ReplayInputError(
            f"{path.name}: python-can needs an optional package for this format ({exc.name or exc})"
        ) from None
    except Exception as exc:  # noqa: BLE001 - python-can raises many kinds on bad headers
        raise ReplayInputError(
            f"{path.name}: not a readable {path.suffix} log ({_reason(exc)})"
        ) from None
    if suffix == ".blf":
        check = lambda: _blf_cut(path)  # noqa: E731
    elif suffix == ".db":
        check = lambda: _sqlite_cut(path)  # noqa: E731
    return reader, check


# -- .blf in columns ----------------------------------------------------------------------

_BLF_READER = None


def _blf_reader():
    global _BLF_READER
    if _BLF_READER is None:
        from can.io.blf import BLFReader

        _BLF_READER = BLFReader
    return _BLF_READER


_EXT_BIT = 0x80000000


class MessageColumns:
    """``n`` classic CAN data messages of a .blf as arrays, the values python-can's
    ``BLFReader`` gives them (its ``CAN_MESSAGE``/``CAN_MESSAGE2`` parsing, field for
    field: ``tests/test_replay_blf_columns.py``) without a ``can.Message`` each:
    ``timestamp`` (float64, s), ``arbitration_id`` (int64), ``is_extended_id``,
    ``is_remote_frame``, ``is_rx`` (bool), ``dlc`` (int64), ``data_len`` (the length of
    ``data``: ``min(dlc, 8)``), ``rows`` (n × 8 uint8: the 8 data bytes of each object,
    meaningful up to ``data_len``), ``channel`` (int64). No error frames, no FD.
    ``message(k)`` builds message k as python-can would."""

    __slots__ = (
        "timestamp",
        "arbitration_id",
        "is_extended_id",
        "is_remote_frame",
        "is_rx",
        "dlc",
        "data_len",
        "rows",
        "channel",
    )

    def __len__(self) -> int:
        return self.timestamp.size

    @classmethod
    def from_records(cls, rec, start_timestamp: float) -> MessageColumns | None:
        """Columns of ``rec`` (n × 48 uint8: BLF objects with a version-1 header and a
        CAN_MSG body), or None when a timestamp cannot be converted exactly as python-can
        converts it (``float(Decimal(t) * factor)`` equals ``t / 10**k`` in binary floating
        point, both correctly rounded, while ``t`` < 2**53)."""
        import numpy as np

        c = cls()
        raw = rec[:, 24:32].copy().view("<u8").reshape(-1)
        if raw.size and raw.max() >= (1 << 53):
            return None
        tflags = rec[:, 16:20].copy().view("<u4").reshape(-1)
        # python-can: TIME_TEN_MICS when the header's flags are 1, else nanoseconds
        div = np.where(tflags == 1, 1e5, 1e9)
        c.timestamp = raw.astype(np.float64) / div + start_timestamp
        can_id = rec[:, 36:40].copy().view("<u4").reshape(-1).astype(np.int64)
        c.arbitration_id = can_id & 0x1FFFFFFF
        c.is_extended_id = (can_id & _EXT_BIT) != 0
        mflags = rec[:, 34]
        c.is_remote_frame = (mflags & 0x80) != 0
        c.is_rx = (mflags & 0x01) == 0
        c.dlc = rec[:, 35].astype(np.int64)
        c.data_len = np.minimum(c.dlc, 8)
        c.rows = np.ascontiguousarray(rec[:, 40:48])
        c.channel = rec[:, 32:34].copy().view("<u2").reshape(-1).astype(np.int64) - 1
        return c

    def take(self, k) -> MessageColumns:
        """The messages at ``k`` (a slice or an index array) as columns."""
        c = MessageColumns()
        for name in self.__slots__:
            setattr(c, name, getattr(self, name)[k])
        return c

    def message(self, k: int):
        """Message ``k`` as the ``can.Message`` python-can's BLFReader yields."""
        from can import Message

        n = int(self.data_len[k])
        return Message(
            timestamp=float(self.timestamp[k]),
            arbitration_id=int(self.arbitration_id[k]),
            is_extended_id=bool(self.is_extended_id[k]),
            is_remote_frame=bool(self.is_remote_frame[k]),
            is_rx=bool(self.is_rx[k]),
            dlc=int(self.dlc[k]),
            data=self.rows[k, :n].tobytes(),
            channel=int(self.channel[k]),
        )

    def messages(self) -> list:
        return [self.message(k) for k in range(len(self))]


def _is_blf_can_records(rec) -> bool:
    """Every row a whole 48-byte BLF object: signature, version-1 header, the object's
    size 48 and a classic CAN message type (CAN_MESSAGE 1, CAN_MESSAGE2 86)."""
    if not rec.size:
        return True
    words = rec[:, :16].copy().view("<u4")  # LOBJ, size|version, obj_size, type
    typ = words[:, 3]
    return bool(
        (words[:, 0] == 0x4A424F4C).all()  # b"LOBJ"
        and (rec[:, 6] == 1).all()
        and (rec[:, 7] == 0).all()
        and (words[:, 2] == 48).all()
        and ((typ == 1) | (typ == 86)).all()
    )


def _blf_tail_ok(rest: bytes) -> bool:
    """python-can's parse of a container stops at ``rest`` (the bytes after its whole
    48-byte objects) and keeps them for the next container: fewer than 4 bytes, or the
    start of an object that does not fit (header cut, or its size beyond them)."""
    if len(rest) < 4:
        return True
    if rest[:4] != b"LOBJ":
        return False
    return len(rest) < 16 or int.from_bytes(rest[8:12], "little") > len(rest)


_BLF_COLUMNS = None


def _blf_columns():
    """:class:`BlfColumnsReader`'s class, defined at first use (python-can is imported
    only by what reads a log)."""
    global _BLF_COLUMNS
    if _BLF_COLUMNS is None:
        _BLF_COLUMNS = _define_blf_columns()
    return _BLF_COLUMNS


def _define_blf_columns():
    import numpy as np
    from can.io import blf

    class BlfColumnsReader(blf.BLFReader):
        """python-can's ``BLFReader`` (its header parsing, container chain and
        decompression), yielding a container's messages at a time: a container of
        classic CAN messages only (the objects python-can's own writer and CANoe write
        for classic CAN) as one :class:`MessageColumns`, any other as the list of
        ``can.Message`` that python-can's own ``_parse_container`` gives (where that
        raises: the messages before it, then the exception)."""

        yields_blocks = True

        def __iter__(self):
            f = self.file
            head = blf.OBJ_HEADER_BASE_STRUCT
            cont = blf.LOG_CONTAINER_STRUCT
            start = self.start_timestamp
            while True:
                data = f.read(head.size)
                if not data:
                    break
                signature, _, _, obj_size, obj_type = head.unpack(data)
                if signature != b"LOBJ":
                    raise blf.BLFParseError()
                obj_data = f.read(obj_size - head.size)
                f.read(obj_size % 4)
                if obj_type != blf.LOG_CONTAINER:
                    continue
                method, _ = cont.unpack_from(obj_data)
                payload = obj_data[cont.size :]
                if method == blf.NO_COMPRESSION:
                    data = payload
                elif method == blf.ZLIB_DEFLATE:
                    data = zlib.decompressobj().decompress(payload)
                else:
                    blf.LOG.warning("Unknown compression method (%d)", method)
                    continue
                whole = self._tail + data if self._tail else data
                n = len(whole) // 48
                rec = np.frombuffer(whole, np.uint8, n * 48).reshape(n, 48)
                cols = None
                if _blf_tail_ok(whole[n * 48 :]) and _is_blf_can_records(rec):
                    cols = MessageColumns.from_records(rec, start)
                if cols is not None:
                    self._tail = whole[n * 48 :]
                    if n:
                        yield cols
                    continue
                # anything else: python-can's own parsing of this container
                msgs: list = []
                try:
                    msgs.extend(self._parse_container(data))
                except Exception:
                    if msgs:
                        yield msgs
                    raise
                if msgs:
                    yield msgs
            self.stop()

    return BlfColumnsReader


def open_log(path):
    """python-can's reader for the file (``can.LogReader``; a text log without its
    incomplete last line), file errors turned into one ReplayInputError sentence."""
    return _open(Path(path))[0]


class LogChunks:
    """Iterator over lists of up to ``chunk`` messages (see the module docstring).

    ``messages`` read so far, ``bad_timestamps`` (count, ``first_bad_timestamp`` the
    1-based number of the first), ``truncated`` (the sentence, or None), ``defects``
    (the list given, or a new one)."""

    def __init__(
        self, path, chunk: int = 1024, defects: list | None = None, columns: bool = False
    ) -> None:
        self.path = Path(path)
        self.chunk = chunk
        self.columns = columns
        self.defects = defects if defects is not None else []
        self.messages = 0
        self.bad_timestamps = 0
        self.first_bad_timestamp = None
        self.truncated = None
        self._good = None  # the last usable timestamp
        self._gen = self._run()

    def __iter__(self):
        return self

    def __next__(self) -> list:
        return next(self._gen)

    def close(self) -> None:
        self._gen.close()

    def _cut(self, reason: str) -> None:
        if self.messages == 0:
            raise ReplayInputError(f"{self.path} is truncated before its first message ({reason})")
        self.truncated = f"{self.path} is truncated after {self.messages} messages ({reason})"
        self.defects.append(self.truncated)

    def _run(self):
        reader, check = _open(self.path, self.columns)
        chunk = self.chunk
        # a .blf in columns yields a container at a time (MessageColumns or a list)
        blocks = getattr(reader, "yields_blocks", False)
        # The cyclic garbage collector is paused meanwhile: messages are acyclic, and its
        # passes over the chunk held in memory otherwise cost a tenth of the reading time.
        was = gc.isenabled()
        gc.disable()
        try:
            it = iter(reader)
            while True:
                buf: list = []
                failed = None
                try:
                    if blocks:
                        buf = next(it)
                    else:
                        buf.extend(islice(it, chunk))  # keeps what was read if it raises
                except StopIteration:
                    break
                except Exception as exc:  # noqa: BLE001 - struct.error, BLFParseError, …
                    failed = exc
                if buf:
                    self._times(buf)
                    self.messages += len(buf)
                    yield buf
                if failed is not None:
                    if self.messages == 0:
                        raise ReplayInputError(
                            f"{self.path.name}: not a readable "
                            f"{_kind(self.path)} file "
                            f"({_reason(failed)})"
                        ) from None
                    self._cut(
                        f"the {_kind(self.path)} reader fails there: "
                        f"{type(failed).__name__}: {_reason(failed)}"
                    )
                    return
                if not blocks and len(buf) < chunk:
                    break
            reason = check()
            if reason:
                self._cut(reason)
        finally:
            if was:
                gc.enable()
            stop = getattr(reader, "stop", None)
            if stop is not None:
                try:
                    stop()
                except Exception:  # noqa: BLE001
                    pass
            if self.bad_timestamps:
                self.defects.append(
                    f"{self.path}: {self.bad_timestamps} messages with unusable timestamps "
                    f"(first at message {self.first_bad_timestamp}; not finite, negative or "
                    "after 2200: given the previous message's time)"
                )

    def _times(self, buf) -> None:
        if type(buf) is MessageColumns:
            ts = buf.timestamp
            lo, hi = ts.min(), ts.max()  # NaN in either: not in range below
            if lo >= 0.0 and hi <= MAX_TIMESTAMP:
                self._good = float(ts[-1])
                return
            fixed = self._fix(ts.tolist())
            for k, t in fixed:
                ts[k] = t
            return
        ts = list(map(_TS, buf))
        try:
            s = sum(ts)
            if min(ts) >= 0.0 and max(ts) <= MAX_TIMESTAMP and s - s == 0.0:
                self._good = ts[-1]
                return
        except TypeError:  # None (a cut SQLite file), or not a number at all
            pass
        for k, t in self._fix(ts):
            buf[k].timestamp = t

    def _fix(self, ts: list) -> list:
        """[(k, timestamp given)] for the unusable timestamps of ``ts`` (counted)."""
        fixed = []
        good = self._good
        for k, t in enumerate(ts):
            if isinstance(t, (int, float)) and 0.0 <= t <= MAX_TIMESTAMP:
                good = t
                continue
            if good is None:  # nothing before it: the next good one, else 0
                good = next(
                    (
                        u
                        for u in ts[k + 1 :]
                        if isinstance(u, (int, float)) and 0.0 <= u <= MAX_TIMESTAMP
                    ),
                    0.0,
                )
            fixed.append((k, good))
            self.bad_timestamps += 1
            if self.first_bad_timestamp is None:
                self.first_bad_timestamp = self.messages + k + 1
        self._good = good
        return fixed


def iter_log(
    path, chunk: int = 1024, defects: list | None = None, *, columns: bool = False
) -> LogChunks:
    """Lists of up to ``chunk`` messages; truncation and unusable timestamps are
    sentences appended to ``defects`` (see the module docstring). ``columns``: a .blf
    gives a container at a time, classic CAN messages as :class:`MessageColumns` (no
    ``can.Message`` each; the bulk replay), anything else as lists."""
    return LogChunks(path, chunk, defects, columns)
