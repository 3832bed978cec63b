"""Replay input for accel-rt serial captures: one file, a rotated set, or concatenated
pieces, as one recording.

The records are indexed first (``accel_rt.drivers.capture.scan_capture``: every version,
damaged stretches skipped and counted), then read again piece by piece, so a long
recording takes the memory of one piece. What the capture says about the live run is
replayed as the live run did it: link losses and reconnects (the window restarts),
reads the live run captured but did not estimate (``SKIPPED``: ``Pipeline.skip`` per
read, as ``samples_behind``), and the decoder flushes after a silence (``FLUSH``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from firmware_protocol import DeviceInfo, SerialDecoder

from ..drivers.capture import (
    CONTEXT,
    FLUSH,
    LINK_LOST,
    LINK_RESTORED,
    SKIPPED,
    CaptureError,
    scan_capture,
)
from .decode import SerialBulkDecoder
from .inputs import InputBase
from .logs import ReplayInputError

__all__ = ["SerialCaptureInput", "CapturePiece", "LinkEvent", "SkipRead", "SEGMENT_BYTES"]

#: Serial captures are decoded in pieces of about this many bytes (~2 M samples: bounds
#: the memory a long capture takes).
SEGMENT_BYTES = 1 << 23


class LinkEvent:
    """The live runtime lost its port (``lost``, with the error) or reopened it
    (``restored``): recorded in the capture, replayed as the runtime's own handling (the
    window restarts at the reconnect). A missing piece of a rotated recording is replayed
    as ``restored`` too (the samples in it are unknown)."""

    __slots__ = ("kind", "text")

    def __init__(self, kind: str, text: str = "") -> None:
        self.kind, self.text = kind, text

    def __repr__(self) -> str:
        return f"LinkEvent({self.kind!r}, {self.text!r})"


class SkipRead:
    """The items of one read the live run did not estimate (``Pipeline.skip``)."""

    __slots__ = ("items",)

    def __init__(self, items) -> None:
        self.items = items


class CapturePiece:
    """One file's (or one rotated piece's) records in a capture: times, lengths, seqs,
    the events among them and where its data lies (``SerialCaptureInput.pieces``)."""

    __slots__ = (
        "path",
        "scan",
        "times",
        "lens",
        "seqs",
        "events",
        "number",
        "skip",
        "flush",
        "gap_before",
    )


class SerialCaptureInput(InputBase):
    """``accel-rt run --capture`` files: records of (host time, bytes as read) and the
    live run's events, over the pieces of one recording."""

    kind = "serial"
    index_bits = 32

    def __init__(self, path: Path, pieces=None, notes=()) -> None:
        super().__init__(path, pieces, notes)
        self.bulk = SerialBulkDecoder()
        self.live = None  # the live decoder of an exact replay (live_decoder())
        self.records = 0
        self.bytes = 0
        self.link_events = 0
        self.records_skipped = 0  # reads the live run did not estimate
        self._pieces: list[CapturePiece] | None = None
        self._context = None  # (time, DeviceInfo) when the recording starts mid-way

    progress_unit = "B"

    def progress(self) -> tuple[int, int]:
        """(record bytes read so far, their total from the index)."""
        total = sum(int(sum(pc.lens)) for pc in self.pieces() if pc is not None)
        return self.bytes, total

    # -- the index ---------------------------------------------------------------------
    @property
    def context(self):
        """(time, DeviceInfo) when the recording starts mid-way (read from its CONTEXT
        record), else None; known once ``pieces()`` has run."""
        return self._context

    def pieces(self) -> list[CapturePiece]:
        """The capture's record index, one :class:`CapturePiece` per file (None for a file
        with nothing usable), scanned once."""
        if self._pieces is not None:
            return self._pieces
        pieces = []
        skips: list = []
        flushes: set = set()
        prev_seq = None
        for i, p in enumerate(self.paths):
            try:
                data = p.read_bytes()
            except OSError as exc:
                if i == 0:
                    raise ReplayInputError(f"{p.name}: cannot read ({exc.strerror})") from None
                self.defects.append(
                    f"{p.name}: cannot read ({exc.strerror}); its records "
                    "are a gap in the recording"
                )
                pieces.append(None)
                continue
            try:
                s = scan_capture(data, p.name)
            except CaptureError as exc:
                if i == 0:
                    raise ReplayInputError(str(exc)) from None
                self.defects.append(f"{exc}; its records are a gap in the recording")
                pieces.append(None)
                continue
            self.defects += s.defects()
            if s.skipped_bytes:
                self.skipped["damaged_bytes"] += s.skipped_bytes
            if s.truncated_at is not None:
                self.skipped["truncated_record"] += 1
            if s.bad_timestamps:
                self.skipped["bad_timestamp"] += s.bad_timestamps
            if s.unknown:
                self.skipped["unknown_record"] += s.unknown
            pc = CapturePiece()
            pc.path = p
            pc.scan = s
            pc.times = np.asarray(s.times, float)
            pc.lens, pc.seqs = s.lens, s.seqs
            pc.number = s.pieces[0][1] if s.pieces else None
            pc.events = []
            for ev in s.events:
                before, t, kind = ev.before, ev.time, ev.kind
                value = ev.value
                if kind in (LINK_LOST, LINK_RESTORED):
                    pc.events.append(
                        (before, t, LinkEvent("lost" if kind == LINK_LOST else "restored", value))
                    )
                elif kind == SKIPPED and value is not None:
                    skips.append(value)
                elif kind == FLUSH and value is not None:
                    flushes.add(value)
                elif kind == CONTEXT and i == 0 and before == 0 and pc.number:
                    info = [f for f in SerialDecoder().feed(value) if type(f) is DeviceInfo]
                    if info:
                        self._context = (float(pc.times[0]) if len(pc.times) else t, info[-1])
            # a gap in the records' numbers: records lost by the writer, or a lost piece
            seqs = [q for q in s.seqs if q is not None]
            pc.gap_before = bool(pieces) and pieces[-1] is None
            if seqs:
                if prev_seq is not None and seqs[0] != prev_seq + 1 and i > 0:
                    self.skipped["records_missing"] += max(0, seqs[0] - prev_seq - 1)
                    pc.gap_before = True
                d = np.diff(np.asarray(seqs, np.int64))
                holes = int(np.sum(d[d > 1] - 1)) if d.size else 0
                if holes:
                    self.skipped["records_missing"] += holes
                    self.defects.append(
                        f"{p.name}: {holes} records missing (their numbers "
                        "are absent: the live run lost them or the file is "
                        "damaged)"
                    )
                prev_seq = seqs[-1]
            pieces.append(pc)
            self.link_events += sum(1 for e in pc.events if type(e[2]) is LinkEvent)
        for pc in pieces:
            if pc is None:
                continue
            n = len(pc.lens)
            pc.skip = np.zeros(n, bool)
            pc.flush = np.zeros(n, bool)
            if (skips or flushes) and n and pc.seqs[0] is not None:
                sq = np.asarray(pc.seqs, np.int64)
                for a, b in skips:
                    pc.skip |= (sq >= a) & (sq <= b)
                if flushes:
                    pc.flush = np.isin(sq, np.fromiter(flushes, np.int64, len(flushes)))
            self.records_skipped += int(np.count_nonzero(pc.skip))
        self._pieces = pieces
        return pieces

    def _ops(self, pc: CapturePiece):
        """The piece in order: ("event", t, LinkEvent) before record k, ("records", a, b,
        skipped) runs of records, ("flush", t) after a record."""
        n = len(pc.lens)
        ev = sorted(pc.events, key=lambda e: e[0])
        cuts = {0, n}
        for before, _t, _e in ev:
            cuts.add(min(before, n))
        if pc.skip.any():
            cuts.update((np.flatnonzero(np.diff(pc.skip.astype(np.int8))) + 1).tolist())
        fl = np.flatnonzero(pc.flush).tolist()
        cuts.update(k + 1 for k in fl)
        fl = set(fl)
        bounds = sorted(cuts)
        e_i = 0
        lens = pc.lens
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            while e_i < len(ev) and ev[e_i][0] <= a:
                yield "event", ev[e_i][1], ev[e_i][2]
                e_i += 1
            # pieces of about SEGMENT_BYTES (whole records)
            s0, size = a, 0
            for k in range(a, b):
                size += lens[k]
                if size >= SEGMENT_BYTES and k + 1 < b:
                    yield "records", s0, k + 1, bool(pc.skip[a])
                    s0, size = k + 1, 0
            yield "records", s0, b, bool(pc.skip[a])
            if b - 1 in fl:
                yield "flush", float(pc.times[b - 1])
        while e_i < len(ev):
            yield "event", ev[e_i][1], ev[e_i][2]
            e_i += 1

    def _walk(self):
        """(piece, its bytes) in order; a missing or unreadable piece as (None, t)."""
        last_t = 0.0
        for pc in self.pieces():
            if pc is None:
                yield None, last_t
                continue
            try:
                data = pc.path.read_bytes()
            except OSError as exc:
                self.defects.append(f"{pc.path.name}: cannot read ({exc.strerror})")
                yield None, last_t
                continue
            yield pc, data
            if len(pc.times):
                last_t = float(pc.times[-1])

    @property
    def flushes_recorded(self) -> bool:
        """True when the capture records the live run's silence flushes (version 3):
        replay then flushes exactly there, not where the recorded times suggest."""
        return any(pc is not None and pc.seqs and pc.seqs[0] is not None for pc in self.pieces())

    @property
    def missing_pieces(self) -> bool:
        return any(d for d in self.defects if "is missing from the recording" in d)

    # -- exact: what the live reader queued ---------------------------------------------
    def chunks(self):
        """What the live reader queued, in order: ("data", t, bytes) per record (or
        ("skip", t, bytes) for one the live run did not estimate), ("lost", t, text) /
        ("restored", t, None) per link event, ("flush", t, None) per silence flush, and
        ("context", t, DeviceInfo) first when the recording starts mid-way."""
        self.pieces()
        self.records = 0
        if self._context is not None:
            yield "context", self._context[0], self._context[1]
        for pc, data in self._walk():
            if pc is None:
                continue
            if pc.gap_before and len(pc.times):
                yield "restored", float(pc.times[0]), None
            for op in self._ops(pc):
                if op[0] == "event":
                    yield op[2].kind, op[1], op[2].text or None
                elif op[0] == "flush":
                    yield "flush", op[1], None
                else:
                    _, a, b, skipped = op
                    kind = "skip" if skipped else "data"
                    for t, record in pc.scan.data_records(data, a, b):
                        self.records += 1
                        self.bytes += len(record)
                        yield kind, t, record

    # -- fast: bulk decode ----------------------------------------------------------------
    def batches(self):
        """Bulk-decoded items per stretch between events; each event is a batch of its own
        ([t], [LinkEvent]); after a reconnect the decoder is reset, as live. Reads the
        live run skipped come as [SkipRead] per read."""
        self.pieces()
        self.records = 0
        if self._context is not None:
            yield np.array([self._context[0]]), [self._context[1]]
        t_end = 0.0
        for pc, data in self._walk():
            if pc is None:
                continue
            if pc.gap_before and len(pc.times):
                self.bulk.reset()  # as after a reconnect: what is missing is unknown
                yield np.array([pc.times[0]]), [LinkEvent("restored", "missing piece")]
            self.records += len(pc.lens)
            yield from self._piece_batches(pc, data)
            if len(pc.times):
                t_end = float(pc.times[-1])
        tail = self.bulk.flush()
        if tail:
            yield np.full(len(tail), t_end), tail

    def _piece_batches(self, pc: CapturePiece, data):
        """One piece's batches: its events (a reconnect resets the decoder), flushes and
        stretches of records, in order (``_event_batch`` says what an event yields)."""
        for op in self._ops(pc):
            if op[0] == "event":
                yield from self._event_batch(op[1], op[2])
            elif op[0] == "flush":
                tail = self.bulk.flush()
                if tail:
                    yield np.full(len(tail), op[1]), tail
            else:
                _, a, b, skipped = op
                if b > a:
                    yield from self._segment(data, pc, a, b, skipped)

    def _event_batch(self, t_ev: float, event):
        if event.kind == "restored":
            self.bulk.reset()
        yield np.array([t_ev]), [event]

    def _segment(self, data, pc: CapturePiece, a: int, b: int, skipped: bool):
        stream, rec_end = pc.scan.data_stream(data, a, b)
        self.bytes += len(stream)
        tagged = self.bulk.decode(stream, rec_end)
        if not tagged:
            return
        seg_times = pc.times[a:b]
        if skipped:
            # one Pipeline.skip per read, as the live loop did it
            groups: dict = {}
            for r, it in tagged:
                groups.setdefault(r, []).append(it)
            keys = sorted(groups)
            yield seg_times[keys], [SkipRead(groups[r]) for r in keys]
            return
        recs = np.fromiter((r for r, _ in tagged), dtype=np.int64, count=len(tagged))
        t_items = seg_times[np.minimum(recs, len(seg_times) - 1)]
        yield t_items, [it for _, it in tagged]

    @property
    def frames_read(self) -> int:
        return self.records

    def live_decoder(self) -> SerialDecoder:
        """The live decoder of an exact replay (fed by the engine); ``decoder_stats``
        reports its counters from then on."""
        self.live = SerialDecoder()
        return self.live

    def decoder_stats(self) -> dict:
        if self.live is not None:
            return self.live.stats.as_dict()
        return self.bulk.stats()
