"""The one registry of input files: which reader reads a file, by content and suffix.

    input_formats()                 {suffix: InputFormat}: every format known
    identify(path, kinds, default)  the InputFormat of one file, or one sentence
    open_replay_input(path, …)      path in, ReplayInput out (replay, calibrate, a fleet
                                    replay's workers: a plain function of picklable args)
    expand_inputs(paths)            files as given; a directory gives its recordings
    ReplayInput, InputBase          what the replay engine needs from an input

Formats (``kind``):

* ``CAPTURE`` — accel-rt serial captures (``accel-rt run --capture``, versions 1–3,
  rotated sets and concatenated pieces): recognised by their header, whatever the name;
  ``.artcap`` without it is refused.
* ``CAN_LOG`` — every log python-can reads: ``can.io.MESSAGE_READERS`` at call time
  (.asc .blf .csv .db .log .mf4 .trc in python-can 4.6, and reader plugins registered
  with it), ``.gz`` of the ones read from a stream (text logs and .blf).
* ``SAMPLES`` — tables of angle samples (calibrate): CSV/TXT/TSV/DAT text, NPZ, NPY. A
  ``.csv`` is a python-can log when its first line is python-can's CSV header
  (``timestamp,arbitration_id,…``), else a table of samples.
* ``SERIAL_STREAM`` — raw bytes read from the port (calibrate's reading of a file of any
  other suffix: ``identify(path, default=SERIAL_STREAM)``).

A file of a kind the caller does not read, or of an unknown suffix, is one sentence naming
the file and the kinds known (:class:`ReplayInputError`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from ..drivers.capture import CAPTURE_MAGIC, recording_members, rotation_set
from .logs import ReplayInputError

if TYPE_CHECKING:
    from collections.abc import Iterator

    import numpy as np

__all__ = [
    "CAPTURE",
    "CAN_LOG",
    "SAMPLES",
    "SERIAL_STREAM",
    "REPLAY_KINDS",
    "InputFormat",
    "input_formats",
    "identify",
    "open_replay_input",
    "expand_inputs",
    "DbcSignal",
    "ReplayInput",
    "InputBase",
    "ReplayInputError",
    "NOT_RECORDINGS",
]

CAPTURE = "capture"
CAN_LOG = "can_log"
SAMPLES = "samples"
SERIAL_STREAM = "serial_stream"
#: What replay reads.
REPLAY_KINDS = frozenset({CAPTURE, CAN_LOG})
#: Files a directory of recordings may hold beside them (not replayed).
NOT_RECORDINGS = (".md", ".txt", ".toml", ".dbc")

_SAMPLE_SUFFIXES = {
    ".csv": "CSV table",
    ".txt": "text table",
    ".tsv": "text table",
    ".dat": "text table",
    ".npz": "NumPy archive",
    ".npy": "NumPy array",
}
#: python-can readers that need the real file (no gzip stream): asammdf seeks, SQLite
#: opens the path.
_NO_GZIP = frozenset({".mf4", ".db"})
_CSV_HEADER = "arbitration_id"


@dataclass(frozen=True)
class InputFormat:
    """One format: its ``kind``, the ``suffix`` (``.artcap`` for captures, whatever the
    name), a ``description``, python-can's reader class (``can_reader``, CAN logs), whether
    it is a text log (read line by line: a cut last line is withheld), whether its ``.gz``
    is readable (``gzip``), and ``compressed`` when :func:`identify` found it gzipped."""

    kind: str
    suffix: str
    description: str
    can_reader: type | None = None
    text: bool = False
    gzip: bool = False
    compressed: bool = False


def _can_formats() -> dict[str, InputFormat]:
    import can
    from can.io.generic import BinaryIOMessageReader, TextIOMessageReader

    out = {}
    for suffix, reader in can.io.MESSAGE_READERS.items():
        text = issubclass(reader, TextIOMessageReader)
        stream = text or issubclass(reader, BinaryIOMessageReader)
        out[suffix] = InputFormat(
            CAN_LOG,
            suffix,
            f"python-can {suffix[1:].upper()} log",
            reader,
            text=text,
            gzip=stream and suffix not in _NO_GZIP,
        )
    return out


def input_formats() -> dict[str, InputFormat]:
    """Every format known, by suffix (python-can's readers as registered now)."""
    formats = {".artcap": InputFormat(CAPTURE, ".artcap", "accel-rt serial capture")}
    formats.update({s: InputFormat(SAMPLES, s, d) for s, d in _SAMPLE_SUFFIXES.items()})
    formats.update(_can_formats())  # .csv: python-can's; a table of samples by its content
    return formats


def _kinds_text(kinds) -> str:
    formats = input_formats()
    parts = []
    if CAPTURE in kinds:
        parts.append("accel-rt captures (.artcap)")
    if CAN_LOG in kinds:
        logs = sorted(s for s, f in formats.items() if f.kind == CAN_LOG)
        parts.append(f"python-can logs: {', '.join(logs)}, optionally .gz")
    if SAMPLES in kinds:
        parts.append(f"sample tables ({', '.join(_SAMPLE_SUFFIXES)})")
    if SERIAL_STREAM in kinds:
        parts.append("raw serial byte streams")
    return " and ".join(parts) if len(parts) < 3 else ", ".join(parts[:-1]) + " and " + parts[-1]


def _head(path: Path, n: int) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read(n)
    except OSError as exc:
        raise ReplayInputError(f"{path}: cannot read ({exc.strerror})") from None


def _csv_is_can_log(path: Path, gz: bool) -> bool:
    """A .csv whose first line names python-can's ``arbitration_id`` column (else: a
    table of samples). An unreadable file goes to python-can's reader, which says why."""
    import gzip

    try:
        with gzip.open(path, "rb") if gz else open(path, "rb") as f:
            line = f.readline(4096)
    except (OSError, EOFError):
        return True
    return _CSV_HEADER.encode() in line


def identify(
    path, kinds=REPLAY_KINDS, default: str | None = None, reader: str = "replay"
) -> InputFormat:
    """The format of ``path`` among ``kinds`` (content first, then suffix); a file of no
    known suffix is of kind ``default`` if given. Raises :class:`ReplayInputError` (one
    sentence: the file, and what ``reader`` reads) for a missing file, a directory, a
    damaged capture header, a kind not in ``kinds`` or an unknown suffix."""
    path = Path(path)
    if not path.exists():
        raise ReplayInputError(f"{path}: no such file")
    if path.is_dir():
        raise ReplayInputError(f"{path}: is a directory")
    kinds = frozenset(kinds)
    formats = input_formats()
    name = path.name.lower()
    if _head(path, len(CAPTURE_MAGIC)) == CAPTURE_MAGIC:
        fmt = formats[".artcap"]
    elif name.endswith(".artcap"):
        raise ReplayInputError(f"{path.name}: not an accel-rt serial capture (bad header)")
    else:
        gz = name.endswith(".gz")
        suffix = Path(name[:-3] if gz else name).suffix
        fmt = formats.get(suffix)
        if suffix == ".csv" and SAMPLES in kinds and not _csv_is_can_log(path, gz):
            fmt = InputFormat(SAMPLES, ".csv", _SAMPLE_SUFFIXES[".csv"])
        if fmt is None or (gz and not fmt.gzip and fmt.kind == CAN_LOG):
            if fmt is not None:
                raise ReplayInputError(
                    f"{path.name}: python-can cannot read a gzip-compressed {suffix} file"
                )
            if default is not None:
                return InputFormat(default, Path(name).suffix, "file of an unknown suffix")
            raise ReplayInputError(
                f"{path.name}: unknown log format {Path(name).suffix or '(no suffix)'!r} "
                f"({reader} reads {_kinds_text(kinds)})"
            )
        if gz:
            if fmt.kind != CAN_LOG:
                raise ReplayInputError(
                    f"{path.name}: a gzip-compressed {suffix} file is not "
                    f"read ({reader} reads {_kinds_text(kinds)})"
                )
            fmt = replace(fmt, compressed=True)
    if fmt.kind not in kinds:
        raise ReplayInputError(
            f"{path.name}: a {fmt.description}, which {reader} does not read "
            f"({reader} reads {_kinds_text(kinds)})"
        )
    return fmt


@dataclass(frozen=True)
class DbcSignal:
    """A third-party angle signal in CAN logs, described by a DBC (``--dbc …``)."""

    dbc: str
    message: str
    angle: str
    counter: str | None = None
    unit: str | None = None
    max_abs_angle: float | None = None  # None: DbcSource's default


def open_replay_input(path, layout=None, dbc: DbcSignal | None = None) -> ReplayInput:
    """The reader of one recording (``path`` and the rest of its rotated set): a
    :class:`ReplayInput`. ``layout`` — the CanLayout of our frames in CAN logs (the
    protocol's default if None); ``dbc`` — read that signal instead of our frames."""
    path = Path(path)
    fmt = identify(path)
    pieces, notes = rotation_set(path)
    if dbc is not None:
        from .sources import DbcLogInput

        if fmt.kind != CAN_LOG:
            raise ReplayInputError(f"{path.name}: --dbc reads CAN logs, not a serial capture")
        if not (dbc.message and dbc.angle):
            raise ReplayInputError("--dbc needs --dbc-message and --dbc-angle")
        return DbcLogInput(
            path,
            dbc.dbc,
            dbc.message,
            dbc.angle,
            dbc.counter,
            dbc.unit,
            pieces=pieces,
            notes=notes,
            max_abs_angle=dbc.max_abs_angle,
        )
    if fmt.kind == CAPTURE:
        from .capture_input import SerialCaptureInput

        return SerialCaptureInput(path, pieces, notes)
    from firmware_protocol import CanLayout

    from .sources import CanLogInput

    return CanLogInput(
        path, layout if layout is not None else CanLayout(), pieces=pieces, notes=notes
    )


def expand_inputs(paths) -> list[Path]:
    """Files as given; a directory gives its recordings (sorted, non-recursive): the
    pieces of a rotated recording are one input, named by the piece that starts it."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            kids = sorted(
                q.name
                for q in p.iterdir()
                if q.is_file()
                and not q.name.startswith(".")
                and q.suffix.lower() not in NOT_RECORDINGS
            )
            if not kids:
                raise ReplayInputError(f"{p}: the directory holds no log files")
            out += [p / name for name in recording_members(kids)]
        else:
            out.append(p)
    return out


# -- what the replay engine needs from an input -------------------------------------------


@runtime_checkable
class ReplayInput(Protocol):
    """One recording as the replay engine reads it.

    ``batches()`` — the fast path: ``(times, items)`` with ``items`` what a live source's
    ``decode`` returns (SampleBlock, DeviceInfo, Samples, DecodeError) plus the
    recording's own events (``LinkEvent`` lost/restored, ``SkipRead``), ``times[k]`` the
    receive time of item k; ``stimes`` then maps an item number of the current batch to
    per-sample times (a merged run of CAN messages). ``chunks()`` — the exact path:
    ``(kind, t, payload)`` per live read (``"data"``, ``"skip"``, ``"lost"``,
    ``"restored"``, ``"flush"``, ``"context"``), decoded by ``decode_live`` or, for a
    byte stream, by ``live_decoder()``. Counters: ``skipped`` (not ours / damaged, by
    reason), ``decoder_stats()``, ``frames_read``; ``defects`` (one sentence each: the
    input is truncated or damaged, a piece is missing)."""

    kind: str  # "serial", "can", "dbc"
    index_bits: int
    path: Path
    paths: list
    defects: list
    skipped: Counter
    stimes: dict
    records_skipped: int
    link_events: int

    def batches(self) -> Iterator[tuple[np.ndarray, list]]: ...

    def chunks(self) -> Iterator[tuple]: ...

    def decode_live(self, chunk) -> list: ...

    def live_decoder(self): ...

    def decoder_stats(self) -> dict: ...

    def timing_arrays(self) -> tuple | None: ...

    @property
    def frames_read(self) -> int: ...

    @property
    def flushes_recorded(self) -> bool: ...


class InputBase:
    """No-op defaults of the optional :class:`ReplayInput` capabilities."""

    kind = "?"
    index_bits = 32
    records_skipped = 0  # reads the live run did not estimate (captures)
    link_events = 0  # link losses and reconnects recorded (captures)

    def __init__(self, path, pieces=None, notes=()) -> None:
        self.path = Path(path)
        self.paths = [Path(p) for p in (pieces or [path])]
        # truncation, unusable timestamps, missing pieces (one sentence each)
        self.defects: list[str] = list(notes)
        self.skipped: Counter = Counter()
        self.stimes: dict = {}  # item number → per-sample receive times (merged runs)

    def decode_live(self, chunk) -> list:
        """The live decoding of one read (inputs of messages)."""
        raise NotImplementedError(f"{type(self).__name__} has no message decoding")

    def live_decoder(self):
        """A live byte-stream decoder for the exact path (None: use ``decode_live``)."""
        return None

    def timing_arrays(self) -> tuple | None:
        """(times, first index, counts) of the sample frames, when the input keeps them
        (None: the engine times what it is fed)."""
        return None

    @property
    def frames_read(self) -> int:
        return 0

    @property
    def flushes_recorded(self) -> bool:
        """True when the input records where the live run flushed its decoder."""
        return False

    #: what ``progress()`` counts (a progress bar's unit)
    progress_unit = " msg"

    def progress(self) -> tuple[int, int | None]:
        """(read so far, total or None when unknown until read), in ``progress_unit``
        (a log's messages: their number is unknown until it is read)."""
        return 0, None
