"""Publishers and human sinks: output/health frames on serial or CAN, CSV, JSON lines,
and a live status line.

Every sink is an ``accel_rt.interfaces.Sink``: ``publish(frames, estimates, t_host)``,
``health(frame, info)``, ``close()``, and the optional parts (``name``, ``errors``,
``on_error``, ``stats()``) from ``SinkBase`` where a sink has no use for them. Failures of
a bus publisher are counted (``errors``), never raised into the pipeline; a file sink's
are in its ``stats()``.
"""

from __future__ import annotations

import errno
import json
import math
import os
import stat
import sys
from pathlib import Path

import numpy as np

from firmware_protocol import HealthState, encode_serial

from ..interfaces import SinkBase
from .serial_source import LinkError

__all__ = [
    "SerialPublisher",
    "CanPublisher",
    "CsvSink",
    "JsonLinesSink",
    "StatusLine",
    "format_status",
]


class _Sink(SinkBase):
    frames = 0  # frames (rows) published


class _Publisher(_Sink):
    """Send failures are counted (``errors``) and the first one, and each different one,
    said through ``on_error``; ``own``: the port/bus is the publisher's own (not the
    source's, whose failures are the link's), so its failure is an output failure."""

    name = "publish"
    own = False
    frames_lost = 0
    error = None
    on_error = None
    _last = None

    def _failed(self, exc) -> None:
        self.errors += 1
        sentence = f"cannot publish on {self.name}: {_reason(exc)}"
        if sentence != self._last:
            self._last = sentence
            if self.own:
                self.error = sentence
                if self.on_error is not None:
                    try:
                        self.on_error(sentence)
                    except Exception:  # noqa: BLE001
                        pass

    def _ok(self) -> None:
        self._last = None

    @property
    def failed(self) -> bool:
        return bool(self.own and self.errors)

    def stats(self) -> dict:
        return {
            "output": "publish",
            "file": self.name,
            "frames": self.frames,
            "frames_lost": self.errors,
            "own": self.own,
            "error": self.error,
        }


class SerialPublisher(_Publisher):
    """Output and Health frames as serial frames on a port (``write(bytes)`` object:
    a SerialSource to answer on the same port, named by its ``describe``, or a port of
    its own, with ``name``)."""

    def __init__(self, port, owns: bool = False, name: str | None = None) -> None:
        self.port = port
        self.owns = self.own = owns
        self.name = name or f"serial:{port.describe}"
        self.errors = 0
        self.frames = 0

    def _write(self, data: bytes) -> bool:
        try:
            self.port.write(data)
        except (LinkError, OSError, Exception) as exc:  # noqa: BLE001 - count, keep running
            self._failed(exc)
            return False
        self._ok()
        return True

    def publish(self, frames, est, t_host) -> None:
        if frames:
            if self._write(b"".join(encode_serial(f) for f in frames)):
                self.frames += len(frames)
            else:
                self.frames_lost += len(frames)

    def health(self, frame, info) -> None:
        self._write(encode_serial(frame))

    def close(self) -> None:
        if self.owns:
            try:
                self.port.close()
            except Exception:  # noqa: BLE001
                pass


class CanPublisher(_Publisher):
    """Output and Health frames as CAN messages (``send_frame(frame)`` object: a
    CanSource to answer on the same bus, or ``CanBusWriter`` for another bus)."""

    def __init__(self, sender, own: bool = False, name: str = "can") -> None:
        self.sender = sender
        self.own = own
        self.name = name
        self.errors = 0
        self.frames = 0

    def publish(self, frames, est, t_host) -> None:
        for f in frames:
            try:
                self.sender.send_frame(f)
                self.frames += 1
            except Exception as exc:  # noqa: BLE001
                self.frames_lost += 1
                self._failed(exc)
            else:
                self._ok()

    def health(self, frame, info) -> None:
        try:
            self.sender.send_frame(frame)
        except Exception as exc:  # noqa: BLE001
            self._failed(exc)


#: The output schema: the live --csv and the replay CSV/Parquet columns, in this order
#: (equal to ``accel_rt.replay.engine.COLUMNS``; tests/test_output_schema.py checks it).
#: ``time``: Unix time of the host receive (``time.time()`` of the read that carried the
#: window's newest sample, the capture record's time); floats in shortest round-trip text.
COLUMNS = (
    "sample_index",
    "time",
    "alpha_h",
    "alpha_0h",
    "acceleration",
    "sigma_acceleration",
    "amplitude",
    "phase",
    "flags",
    "missing",
    "delta_alpha_h",
    "chi2",
    "mismatch",
)
_INT_COLS = frozenset(("sample_index", "flags", "missing", "mismatch"))
_NONFINITE = frozenset(("nan", "inf", "-inf"))


def output_columns(est, flags, t) -> dict:
    """The schema's columns for one batch of estimates (``flags``: per estimate, the Output
    frame's flags; ``t``: per estimate, the Unix receive time). ``phase`` is
    ``arctan2(alpha_s, alpha_c)``, as replay computes it."""
    return {
        "sample_index": est.index,
        "time": np.asarray(t, float),
        "alpha_h": est.alpha_h,
        "alpha_0h": est.alpha_0h,
        "acceleration": est.acceleration,
        "sigma_acceleration": est.sigma_acceleration,
        "amplitude": est.amplitude,
        "phase": np.arctan2(est.alpha_s, est.alpha_c),
        "flags": flags,
        "missing": est.missing,
        "delta_alpha_h": est.delta_alpha_h,
        "chi2": est.chi2,
        "mismatch": est.mismatch,
    }


def _text(col, name: str) -> list:
    """The column as text: Python's repr of each value (shortest round-trip for floats,
    ``nan``/``inf`` as Python writes them), the same with or without optional packages."""
    a = np.asarray(col)
    if name in _INT_COLS:
        return list(map(str, a.astype(np.int64).tolist()))
    return list(map(repr, a.astype(float).tolist()))


def csv_text(cols: dict, lo: int = 0, hi: int | None = None) -> str:
    """Rows ``lo:hi`` of the columns as CSV text (no header), each row ending in a newline."""
    texts = [_text(np.asarray(cols[k])[lo:hi], k) for k in COLUMNS]
    if not texts[0]:
        return ""
    return "\n".join(map(",".join, zip(*texts, strict=True))) + "\n"


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.compute as pc
    except ImportError:
        return None
    return pa, pc


def _arrow_text(pa, pc, a: np.ndarray, name: str):
    """The column as a pyarrow string array with exactly the text of ``_text``: pyarrow's
    cast (the same shortest round-trip digits), its notation rewritten to Python's
    (1e-6 ≤ |x| < 1e-4: positional there, ``e-0N`` exponents below), and Python's repr
    wherever the two might differ otherwise (integral values, ≥ 1e16, non-finite, any
    other notation mismatch: rare)."""
    if name in _INT_COLS:
        return pc.cast(pa.array(a.astype(np.int64)), pa.string())
    a = a.astype(float)
    s = pc.cast(pa.array(a), pa.string())
    m = np.abs(a)
    neg = np.signbit(a)
    small = (m < 1e-4) & (m > 0)
    for lo, hi, zeros, exp in ((1e-5, 1e-4, 4, "e-05"), (1e-6, 1e-5, 5, "e-06")):
        for sign in (False, True):
            g = (m >= lo) & (m < hi) & (neg == sign)
            if not g.any():
                continue
            sub = pc.filter(s, pa.array(g))  # "[-]0.0000DDD…": the digits D…
            digits = pc.utf8_slice_codeunits(sub, 2 + zeros + sign)
            head = pc.utf8_slice_codeunits(digits, 0, 1)
            rest = pc.utf8_slice_codeunits(digits, 1)
            txt = pc.binary_join_element_wise("-" if sign else "", head, ".", rest, exp, "")
            s = pc.replace_with_mask(s, pa.array(g), pc.replace_substring(txt, ".e", "e"))
    g = (m >= 1e-9) & (m < 1e-6)  # "D.DDe-7" → "D.DDe-07"
    if g.any():
        sub = pc.replace_substring(pc.filter(s, pa.array(g)), "e-", "e-0")
        s = pc.replace_with_mask(s, pa.array(g), sub)
    # Python: scientific below 1e-4 and from 1e16; pyarrow switches on the digit count
    sci = np.asarray(pc.match_substring(s, "e"), bool)
    odd = ~np.isfinite(a) | (m >= 1e16) | (a == np.floor(a)) | (sci != small)
    if odd.any():
        idx = np.flatnonzero(odd)
        fix = pa.array(list(map(repr, a[idx].tolist())), pa.string())
        s = pc.replace_with_mask(s, pa.array(odd), fix)
    return s


def csv_bytes(cols: dict, lo: int = 0, hi: int | None = None) -> bytes:
    """``csv_text(cols, lo, hi)`` encoded, through pyarrow's vectorized casts when it is
    installed (the same bytes; only faster for long blocks)."""
    n = len(np.asarray(cols[COLUMNS[0]])[lo:hi])
    ar = _pyarrow() if n >= 4096 else None
    if ar is None:
        return csv_text(cols, lo, hi).encode("utf-8")
    pa, pc = ar
    texts = [_arrow_text(pa, pc, np.asarray(cols[k])[lo:hi], k) for k in COLUMNS]
    last = pc.binary_join_element_wise(texts[-1], pa.scalar(""), "\n")  # "x\n"
    rows = pc.binary_join_element_wise(*texts[:-1], last, ",")
    off = np.frombuffer(rows.buffers()[1], np.int32, n + 1, rows.offset * 4)
    return rows.buffers()[2].to_pybytes()[off[0] : off[-1]]


def csv_header() -> str:
    return ",".join(COLUMNS) + "\n"


class _BlockFile:
    """A text file written in blocks with ``os.write``: the caller's rows are buffered and
    written about every 64 KiB and at each ``flush()``. A failed write (full disk, EFBIG,
    I/O error) loses only the rows of that block — the file is cut back to its last whole
    row — and is counted; later blocks are tried again. Never raises after the start."""

    BLOCK = 1 << 16

    def __init__(self, path, what: str, header: str | None) -> None:
        self.path = Path(path)
        self.name = str(path)
        self.what = what
        self.rows = 0  # output rows the file holds
        self.rows_lost = 0
        self.other = 0  # other lines (header, health records) the file holds
        self.other_lost = 0
        self.bytes = 0
        self.write_errors = 0
        self.error: str | None = None  # the latest failure, one sentence
        self.on_error = None  # callable(sentence), told at once of a new failure
        self._failing = False
        self._pend: list = []  # (text, lines, is_rows)
        self._pend_len = 0
        self._header = header
        self._deleted = False
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise ValueError(f"cannot write {path}: {_reason(exc)}") from None
        try:
            self._regular = stat.S_ISREG(os.fstat(self._fd).st_mode)
        except OSError:
            self._regular = False
        if header:
            self.add(header, 1, False)
            if not self.flush() and self.error is not None:
                self._close_fd()
                raise ValueError(self.error)

    def add(self, text: str, lines: int, is_rows: bool = True) -> None:
        if not text:
            return
        self._pend.append((text, lines, is_rows))
        self._pend_len += len(text)
        if self._pend_len >= self.BLOCK:
            self.flush()

    def flush(self) -> bool:
        """Write what is buffered as one block; False if that failed."""
        if not self._pend or self._fd is None:
            if self._fd is None and self._pend:
                self._lose(self._pend)
                self._pend, self._pend_len = [], 0
            return True
        if self._regular and self._gone():
            self._lose(self._pend)
            self._pend, self._pend_len = [], 0
            return False
        pend, self._pend, self._pend_len = self._pend, [], 0
        data = "".join(t for t, _, _ in pend).encode("utf-8")
        done = 0
        err = None
        mv = memoryview(data)
        while done < len(data):
            try:
                k = os.write(self._fd, mv[done:])
            except OSError as exc:
                err = exc
                break
            if k <= 0:
                err = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                break
            done += k
        if err is None:
            self.bytes += len(data)
            for _, n, is_rows in pend:
                self._count(n, is_rows)
            if self._failing:
                self._failing = False
                self._tell(f"{self.name}: writing again ({self.rows_lost} rows lost so far)")
            return True
        # keep the whole lines written, cut the file back to the last one
        keep = data.rfind(b"\n", 0, done) + 1 if done else 0
        if done > keep:
            if self._regular:
                try:
                    os.ftruncate(self._fd, self.bytes + keep)
                    os.lseek(self._fd, self.bytes + keep, os.SEEK_SET)
                except OSError:
                    keep = done  # cannot cut: the partial line stays (counted as lost)
            else:
                keep = done
        self.bytes += keep
        at = 0
        for text, n, is_rows in pend:
            b = len(text.encode("utf-8")) if not text.isascii() else len(text)
            if at + b <= keep:
                self._count(n, is_rows)
            elif at >= keep:
                self._count(0, is_rows, lost=n)
            else:
                whole = data.count(b"\n", at, keep)
                self._count(whole, is_rows, lost=n - whole)
            at += b
        self.write_errors += 1
        sentence = f"cannot write {self.name}: {_reason(err)}"
        new = not self._failing or sentence != self.error
        self.error = sentence
        self._failing = True
        if new:
            self._tell(sentence)
        return False

    def _gone(self) -> bool:
        """The file was deleted under us (its directory removed, say): what it held is
        lost; said once, then a new file at the path is tried (with the header)."""
        try:
            if os.fstat(self._fd).st_nlink > 0:
                return False
        except OSError:
            return False
        if not self._deleted:
            self._deleted = True
            self.rows_lost += self.rows
            self.other_lost += self.other
            self.rows = self.other = self.bytes = 0
            self.write_errors += 1
            self.error = f"cannot write {self.name}: the file was deleted while being written"
            self._failing = True
            self._tell(self.error)
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError:
            return True
        os.close(self._fd)
        self._fd, self._deleted = fd, False
        if self._header:
            self._pend.insert(0, (self._header, 1, False))
        return False

    def _count(self, n: int, is_rows: bool, lost: int = 0) -> None:
        if is_rows:
            self.rows += n
            self.rows_lost += lost
        else:
            self.other += n
            self.other_lost += lost

    def _lose(self, pend) -> None:
        for _, n, is_rows in pend:
            self._count(0, is_rows, lost=n)

    def _tell(self, sentence: str) -> None:
        if self.on_error is not None:
            try:
                self.on_error(sentence)
            except Exception:  # noqa: BLE001
                pass

    def _close_fd(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.close(fd)
            except OSError as exc:
                self.write_errors += 1
                self.error = f"cannot write {self.name}: {_reason(exc)}"
                self._tell(self.error)

    def close(self) -> None:
        """Write what is buffered and close; never raises."""
        try:
            self.flush()
        except Exception as exc:  # noqa: BLE001 - the last line of defence
            self.write_errors += 1
            self.error = f"cannot write {self.name}: {exc}"
            self._lose(self._pend)
            self._pend = []
        self._close_fd()

    def stats(self) -> dict:
        return {
            "output": self.what,
            "file": self.name,
            "rows": self.rows,
            "rows_lost": self.rows_lost,
            "bytes": self.bytes,
            "write_errors": self.write_errors,
            "error": self.error,
        }


def _reason(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


class _FileSink(_Sink):
    """CSV / JSON lines: counts, the failure sentence and ``on_error`` of its file."""

    file: _BlockFile

    @property
    def name(self) -> str:
        return self.file.name

    @property
    def rows(self) -> int:
        return self.file.rows

    @property
    def rows_lost(self) -> int:
        return self.file.rows_lost

    @property
    def write_errors(self) -> int:
        return self.file.write_errors

    @property
    def error(self):
        return self.file.error

    @property
    def on_error(self):
        return self.file.on_error

    @on_error.setter
    def on_error(self, fn) -> None:
        self.file.on_error = fn

    @property
    def failed(self) -> bool:
        return bool(self.file.write_errors or self.file.rows_lost)

    def stats(self) -> dict:
        return self.file.stats()

    def health(self, frame, info) -> None:
        self.file.flush()  # on disk (or its failure said) within a health period

    def close(self) -> None:
        self.file.close()


class CsvSink(_FileSink):
    """One row per estimate, the columns of ``COLUMNS`` (the replay CSV's), floats in
    shortest round-trip text: the CSV of a live run equals its capture's replay CSV."""

    COLUMNS = COLUMNS

    def __init__(self, path) -> None:
        self.file = _BlockFile(path, "csv", csv_header())
        self.frames = 0

    def publish(self, frames, est, t_host) -> None:
        n = len(est)
        if not n:
            return
        flags = [f.flags for f in frames]
        self.file.add(csv_text(output_columns(est, flags, t_host)), n)
        self.frames += n


class JsonLinesSink(_FileSink):
    """One JSON object per estimate (``{"type": "output", …}``: the CSV's columns by name,
    then the Output frame's ``sequence``; non-finite floats as null) and per health
    report (``{"type": "health", …}``: the health frame's state and the runtime info)."""

    def __init__(self, path) -> None:
        self.file = _BlockFile(path, "jsonl", None)
        self.frames = 0
        self._keys = [json.dumps(k) + ": " for k in COLUMNS]

    def publish(self, frames, est, t_host) -> None:
        n = len(est)
        if not n:
            return
        flags = [f.flags for f in frames]
        cols = output_columns(est, flags, t_host)
        texts = [
            [("null" if v in _NONFINITE else v) for v in _text(cols[k], k)]
            if k not in _INT_COLS
            else _text(cols[k], k)
            for k in COLUMNS
        ]
        keys = self._keys
        seq = [str(f.sequence) for f in frames]
        lines = [
            '{"type": "output", '
            + ", ".join(map(str.__add__, keys, vals))
            + ', "sequence": '
            + q
            + "}"
            for *vals, q in zip(*texts, seq, strict=True)
        ]
        self.file.add("\n".join(lines) + "\n", n)
        self.frames += n

    def health(self, frame, info) -> None:
        rec = {"type": "health", "state": HealthState(frame.state).name}
        rec.update({k: _finite(v) for k, v in info.items()})
        self.file.add(json.dumps(rec, default=_plain) + "\n", 1, False)
        self.file.flush()


def _finite(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _plain(v):
    if isinstance(v, np.integer | np.floating):
        return _finite(v.item())
    return str(v)


def format_status(state, info: dict, last_acc: float | None) -> str:
    acc = "—" if last_acc is None or not np.isfinite(last_acc) else f"{last_acc:.6f} m/s²"
    rate = info.get("rate_hz")
    jit = info.get("jitter_rms_s")
    rate_s = "—" if rate is None or not math.isfinite(rate) else f"{rate:.0f} Hz"
    jit_s = "—" if jit is None or not math.isfinite(jit) else f"{jit * 1e6:.0f} µs"
    return (
        f"{HealthState(state).name:<10} a={acc}  in={rate_s} jitter={jit_s}  "
        f"gaps={info.get('gaps', 0)} lost={info.get('samples_lost', 0)} "
        f"dup={info.get('duplicates', 0)} crc={info.get('crc_failures', 0)} "
        f"restarts={info.get('restarts', 0)} mismatch={info.get('windows_mismatch', 0)} "
        f"out={info.get('outputs', 0)}"
        + (f" behind={info['samples_behind']}" if info.get("samples_behind") else "")
        + (f"  STALL: {info['stall']}" if info.get("stall") else "")
        + (
            f"  OUTPUT FAILED ({info.get('output_errors', 0)}): {info['output_error']}"
            if info.get("output_error")
            else ""
        )
    )


class StatusLine(_Sink):
    """A live one-line status on a TTY (rewritten in place), at most ``rate`` Hz."""

    def __init__(self, stream=None, force: bool = False) -> None:
        self.stream = stream or sys.stderr
        self.enabled = force or self.stream.isatty()
        self.last_acc = None
        self.width = 0

    def publish(self, frames, est, t_host) -> None:
        if len(est):
            self.last_acc = float(est.acceleration[-1])

    def health(self, frame, info) -> None:
        if not self.enabled:
            return
        line = format_status(frame.state, info, self.last_acc)
        pad = max(0, self.width - len(line))
        self.width = len(line)
        self.stream.write("\r" + line + " " * pad)
        self.stream.flush()

    def interrupt(self) -> None:
        """End the line shown (before another message goes to the same stream)."""
        if self.enabled and self.width:
            self.stream.write("\n")
            self.stream.flush()
            self.width = 0

    def close(self) -> None:
        self.interrupt()
