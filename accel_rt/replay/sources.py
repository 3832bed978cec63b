"""Replay inputs: accel-rt serial captures and every bus log python-can reads.

Each reader yields *batches*: ``(times, items)`` where ``items`` are what a live source's
``decode`` returns (SampleBlock, DeviceInfo, Samples, DecodeError, …) and ``times[k]``
is the receive time of item k (capture record time, log message timestamp). Messages
that are not ours are skipped and counted by reason (``skipped``): error frames, remote
frames, CAN FD frames with a foreign id, foreign ids. The inputs implement
``accel_rt.replay.inputs.ReplayInput``; ``accel_rt.replay.inputs.open_replay_input``
chooses one for a file.
"""

from __future__ import annotations

from collections import Counter
from operator import attrgetter
from pathlib import Path

import numpy as np

from firmware_protocol import CanDecoder, CanLayout, DecodeError, ErrorReason
from firmware_protocol.can_codec import (
    BOOT_BIT,
    INFO_IDENTITY,
    INFO_SCALE,
    INFO_TIMING,
    SAMPLES,
    SAMPLES_FD,
)

from ..drivers.capture import piece_number
from .capture_input import LinkEvent, SerialCaptureInput, SkipRead
from .decode import crc8_rows, make_block
from .inputs import CAPTURE, InputBase, identify, input_formats
from .logs import MessageColumns, ReplayInputError, iter_log, open_log  # noqa: F401 - re-exported

__all__ = [
    "CAN_SUFFIXES",
    "input_kind",
    "LinkEvent",
    "SerialCaptureInput",
    "CanLogInput",
    "DbcLogInput",
    "ReplayInputError",
    "SkipRead",
]

#: python-can's log suffixes (``can.io.MESSAGE_READERS``, through the input registry)
CAN_SUFFIXES = tuple(s for s, f in input_formats().items() if f.can_reader is not None)
_AID = attrgetter("arbitration_id")
_DATA = attrgetter("data")
_TS = attrgetter("timestamp")
_ERR = attrgetter("is_error_frame")
_RTR = attrgetter("is_remote_frame")
_EXT = attrgetter("is_extended_id")


def input_kind(path: Path) -> str:
    """'serial' (accel-rt capture), 'can' (python-can log) or raise ReplayInputError
    (the registry's sentence: ``accel_rt.replay.inputs.identify``)."""
    return "serial" if identify(path).kind == CAPTURE else "can"


# -- accel-rt serial capture: accel_rt.replay.capture_input -----------------------

# -- python-can logs -------------------------------------------------------------------


class _Skips(InputBase):
    """Classifies the messages that are not for the decoder, counting by reason."""

    def __init__(self, path, pieces=None, notes=()) -> None:
        super().__init__(path, pieces, notes)
        self.ids_seen: Counter = Counter()  # arbitration ids of every message
        self.odd: Counter = Counter()  # (id, extended, reason) of the skipped ones

    def skip_reason(self, m, ours: bool) -> str | None:
        if m.is_error_frame:
            reason = "error_frame"
        elif m.is_remote_frame:
            reason = "remote_frame"
        elif ours:
            return None
        else:
            reason = "fd_foreign" if m.is_fd else "foreign_id"
        self.odd[(m.arbitration_id, bool(m.is_extended_id), reason)] += 1
        return reason

    @property
    def frames_read(self) -> int:
        return self.messages

    def progress(self) -> tuple[int, None]:
        """(messages read so far, None: a log's length is unknown until it is read)."""
        return self.messages, None

    def data_ids(self) -> list[str]:
        """The data frames' ids seen, as text (29-bit ids with 8 hex digits)."""
        n = Counter(self.ids_seen)
        ext = set()
        for (aid, is_ext, reason), k in self.odd.items():
            if reason in ("error_frame", "remote_frame"):
                n[aid] -= k
            elif is_ext:
                ext.add(aid)
        return [
            f"0x{a:08X}" if (a in ext or a > 0x7FF) else f"0x{a:X}"
            for a in sorted(a for a, k in n.items() if k > 0)
        ]

    def data_frames_with(self, aid: int, extended: bool) -> int:
        n = self.ids_seen.get(aid, 0)
        for (a, is_ext, reason), k in self.odd.items():
            if a == aid and (reason in ("error_frame", "remote_frame") or is_ext != extended):
                n -= k
        return n


class CanLogInput(_Skips):
    """Our protocol's frames in a python-can log (live decoder semantics, bulk path for
    sample messages)."""

    kind = "can"
    index_bits = 16
    #: the bulk replay reads a .blf's classic containers as arrays (MessageColumns);
    #: False: python-can's message objects (the same replay, slower: tools/bench_replay.py
    #: times both)
    columns = True

    def __init__(
        self, path: Path, layout: CanLayout, chunk: int = 1024, *, pieces=None, notes=()
    ) -> None:
        super().__init__(path, pieces, notes)
        self.layout = layout
        self._info_ids = {
            layout.arbitration_id(m) for m in (INFO_IDENTITY, INFO_TIMING, INFO_SCALE)
        }
        self.dec = CanDecoder(layout)
        self.chunk = chunk
        self.sid = layout.arbitration_id(SAMPLES)
        self.fid = layout.arbitration_id(SAMPLES_FD)
        self.ours = {layout.arbitration_id(m) for m in __import__("firmware_protocol").CAN_MESSAGES}
        self.ext = layout.extended_id
        self.messages = 0
        self.carried = 0  # DeviceInfo messages repeated at the start of a piece (dropped)
        self.fast = Counter()  # bulk-path counters, merged into decoder_stats
        self._last = {SAMPLES.offset: None, SAMPLES_FD.offset: None}
        self._timed: list = []  # (times, first index, counts) of the sample messages

    def _logs(self, columns: bool = False):
        """Message lists over the pieces of the recording in order, and None where a
        piece is missing (its samples are unknown: the window restarts). The DeviceInfo
        messages a piece starts with, carried over from the previous piece so that it
        replays alone (timestamps not after the previous piece's last), are dropped.
        ``columns``: a .blf's containers of classic messages come as
        :class:`~accel_rt.replay.logs.MessageColumns` (``iter_log(columns=True)``)."""
        last_t = None
        prev_no = None
        for i, p in enumerate(self.paths):
            no = piece_number(p)
            if i and prev_no is not None and no is not None and no != prev_no + 1:
                yield None
            prev_no = no
            lead = i > 0 and last_t is not None
            for buf in iter_log(p, self.chunk, self.defects, columns=columns):
                cols = type(buf) is MessageColumns
                if lead:
                    info = self._info_ids
                    if cols:
                        lead_in = np.isin(buf.arbitration_id, list(info)) & (
                            buf.timestamp <= last_t
                        )
                        k = len(buf) if lead_in.all() else int(np.argmin(lead_in))
                    else:
                        k = 0
                        while (
                            k < len(buf)
                            and buf[k].arbitration_id in info
                            and buf[k].timestamp <= last_t
                        ):
                            k += 1
                    if k < len(buf):
                        lead = False
                    if k:
                        self.carried += k
                        buf = buf.take(slice(k, None)) if cols else buf[k:]
                    if not len(buf):
                        continue
                last_t = float(buf.timestamp[-1]) if cols else buf[-1].timestamp
                yield buf

    def chunks(self):
        """("data", t, [message]) one message per read (exact mode); ("restored", t,
        None) where a piece of the recording is missing."""
        gap = False
        for buf in self._logs():
            if buf is None:
                gap = True
                continue
            if gap:
                yield "restored", buf[0].timestamp, None
                gap = False
            for m in buf:
                self.messages += 1
                self.ids_seen[m.arbitration_id] += 1
                yield "data", m.timestamp, [m]

    def decode_live(self, messages) -> list:
        """What ``CanSource.decode`` does, with skips counted by reason."""
        out = []
        for m in messages:
            aid = m.arbitration_id
            ours = aid in self.ours and bool(m.is_extended_id) == self.ext
            reason = self.skip_reason(m, ours)
            if reason is not None:
                self.skipped[reason] += 1
            out += self.dec.feed(m)
        return out

    def batches(self):
        times: list = []
        items: list = []
        self.stimes = {}
        for buf in self._logs(columns=self.columns):
            if buf is None:  # a missing piece: the window restarts, as after a reconnect
                items.append(LinkEvent("restored", "missing piece"))
                times.append(times[-1] if times else 0.0)
                continue
            n = len(buf)
            self.messages += n
            if type(buf) is MessageColumns:
                self._columns(buf, times, items)
            else:
                self._messages(buf, times, items)
            if len(times) >= 512:  # steps of ~100 k samples for the bulk loops, not per chunk
                yield np.asarray(times, float), items
                times, items = [], []
                self.stimes = {}
        if items:
            yield np.asarray(times, float), items

    def _columns(self, buf: MessageColumns, times, items) -> None:
        """A .blf container of classic messages, in arrays (as :meth:`_messages` does
        with message objects; the few that are not our classic samples one by one)."""
        sid, ext = self.sid, self.ext
        n = len(buf)
        ida = buf.arbitration_id
        ok = ida == sid
        n_sid = int(np.count_nonzero(ok))
        self.ids_seen[sid] += n_sid
        if n_sid < n:
            self.ids_seen.update(ida[~ok].tolist())
        ok &= ~buf.is_remote_frame  # no error frames among these objects
        ok &= buf.is_extended_id if ext else ~buf.is_extended_id
        ok &= buf.data_len == 8
        if ok.all():
            self._samples(SAMPLES.offset, buf.rows, buf.timestamp, times, items)
            return
        bad = np.flatnonzero(~ok).tolist()
        a = 0
        for q in [*bad, n]:
            if q > a:  # a segment of our classic sample messages
                self._samples(SAMPLES.offset, buf.rows[a:q], buf.timestamp[a:q], times, items)
            if q < n:
                self._slow(buf.message(q), int(ida[q]), times, items)
            a = q + 1

    def _messages(self, buf: list, times, items) -> None:
        sid, ext = self.sid, self.ext
        ids_seen = self.ids_seen
        n = len(buf)
        # attribute reads through map/attrgetter and C-level any/all: this loop runs
        # once per message of the log, next to python-can's own parsing
        ids = list(map(_AID, buf))
        datas = list(map(_DATA, buf))
        odd_any = (
            any(map(_ERR, buf))
            or any(map(_RTR, buf))
            or (not all(map(_EXT, buf)) if ext else any(map(_EXT, buf)))
        )
        n_sid = ids.count(sid)
        if (
            n_sid == n
            and not odd_any
            and len(blob := b"".join(datas)) == 8 * n
            and min(map(len, datas)) == 8
        ):
            # the common case: a chunk of our classic sample messages only
            ids_seen[sid] += n
            rows = np.frombuffer(blob, np.uint8).reshape(n, 8)
            self._samples(SAMPLES.offset, rows, list(map(_TS, buf)), times, items)
        else:
            ida = np.fromiter(ids, np.int64, n)
            ok = ida == sid
            ids_seen[sid] += n_sid
            if n_sid < n:  # the few other ids, one by one
                ids_seen.update([ids[i] for i in np.flatnonzero(~ok).tolist()])
            if odd_any:  # error/remote frames or the other id format: find them
                odd = np.fromiter(map(_ERR, buf), bool, n) | np.fromiter(map(_RTR, buf), bool, n)
                extd = np.fromiter(map(_EXT, buf), bool, n)
                odd |= ~extd if ext else extd
                ok &= ~odd
            ok &= np.fromiter(map(len, datas), np.int64, n) == 8
            bad = np.flatnonzero(~ok).tolist()
            ts_all = list(map(_TS, buf))
            a = 0
            for q in [*bad, n]:
                if q > a:  # a segment of our classic sample messages
                    rows = np.frombuffer(b"".join(datas[a:q]), np.uint8).reshape(q - a, 8)
                    self._samples(SAMPLES.offset, rows, ts_all[a:q], times, items)
                if q < n:
                    self._slow(buf[q], ids[q], times, items)
                a = q + 1

    def _slow(self, m, aid, times, items) -> None:
        ours = aid in self.ours and bool(m.is_extended_id) == self.ext
        reason = self.skip_reason(m, ours)
        if reason is not None:
            self.skipped[reason] += 1
            self.dec.account_foreign()
            return
        data = m.data
        if (
            aid == self.fid
            and len(data) == 64
            and 1 <= data[4] <= 14
            and crc8_rows(SAMPLES_FD.offset, np.frombuffer(bytes(data), np.uint8)[None])[0]
            == data[0]
        ):
            self._rows(SAMPLES_FD.offset, [m], times, items)
            return
        if (
            aid == self.layout.arbitration_id(INFO_IDENTITY)
            and len(data) == 8
            and data[1] & BOOT_BIT
        ):
            self._last = {k: None for k in self._last}
        out = self.dec.feed(m)
        times.extend([m.timestamp] * len(out))
        items.extend(out)

    def _rows(self, offset: int, msgs, times, items) -> None:
        width = 8 if offset == SAMPLES.offset else 64
        rows = np.frombuffer(b"".join([m.data for m in msgs]), np.uint8).reshape(-1, width)
        self._samples(offset, rows, [m.timestamp for m in msgs], times, items)

    def _samples(self, offset: int, rows, ts, times, items) -> None:
        n = rows.shape[0]
        ok = crc8_rows(offset, rows) == rows[:, 0]
        bad_crc = bad_length = jumps = repeats = 0  # counted in the live decoder, below
        if not ok.all():
            bad = np.flatnonzero(~ok)
            bad_crc = bad.size
            # keep order: the bad ones become events where they were
            keep = ok
        else:
            keep = None
        ctr = (rows[:, 1] & 0x0F).astype(np.int64)
        if keep is not None:
            ctr_k = ctr[keep]
        else:
            ctr_k = ctr
        # E2E counter continuity (as CanDecoder: first message per id is not checked)
        jumps_at = np.zeros(n, dtype=bool)
        if ctr_k.size:
            last = self._last[offset]
            prev = np.concatenate(([ctr_k[0] if last is None else last], ctr_k[:-1]))
            d = (ctr_k - prev - 1) & 0x0F
            if last is None:
                d[0] = 0
            repeats = int(np.count_nonzero(d == 0x0F))
            jmp = (d != 0) & (d != 0x0F)
            jumps = int(np.count_nonzero(jmp))
            self._last[offset] = int(ctr_k[-1])
            idx_k = np.flatnonzero(keep) if keep is not None else np.arange(n)
            jumps_at[idx_k[jmp]] = True
        head = rows[:, 1]
        index = rows[:, 2].astype(np.int64) | (rows[:, 3].astype(np.int64) << 8)
        status = (head >> 4) & 0x07
        if offset == SAMPLES.offset:
            angles = rows[:, 4:8].copy().view("<i4").reshape(n)
            counts = np.ones(n, dtype=np.int64)
        else:
            counts = rows[:, 4].astype(np.int64)
            bad_count = (counts < 1) | (counts > 14)
            if bad_count.any():
                ok &= ~bad_count
                bad_length = int(np.count_nonzero(bad_count & ok))
            angles = rows[:, 8:64].copy().view("<i4").reshape(n, 14)
        ts = np.asarray(ts, float)  # once: the timing and the runs' sample times use it
        self._timed.append((ts[ok], index[ok], counts[ok]))
        self.dec.account_samples(
            n,
            int(np.count_nonzero(ok)),
            int(counts[ok].sum()),
            bad_crc=bad_crc,
            bad_length=bad_length,
            counter_jumps=jumps,
            counter_repeats=repeats,
        )
        # one SampleBlock per message, merged later by the engine; angles as arrays
        if offset == SAMPLES.offset:
            # runs of contiguous good messages of equal status become one block here
            self._runs(ok, index, status, angles, ts, jumps_at, counts, times, items)
        else:
            for k in range(n):
                if not ok[k]:
                    times.append(ts[k])
                    items.append(DecodeError(ErrorReason.BAD_CRC, 64, "ART_SamplesFd: E2E CRC"))
                    continue
                c = int(counts[k])
                times.append(ts[k])
                items.append(
                    make_block(int(index[k]), angles[k, :c].astype(np.int64), int(status[k]))
                )
                if jumps_at[k]:
                    times.append(ts[k])
                    items.append(DecodeError(ErrorReason.COUNTER_JUMP, 64, "counter"))

    def _runs(self, ok, index, status, angles, ts, jumps_at, counts, times, items) -> None:
        n = index.size
        # a new block starts where the index is not contiguous, the status changes, a
        # message is bad or a counter event must be placed after its frame
        brk = np.ones(n, dtype=bool)
        if n > 1:
            brk[1:] = (
                (index[1:] != ((index[:-1] + 1) & 0xFFFF))
                | (status[1:] != status[:-1])
                | ~ok[1:]
                | ~ok[:-1]
                | jumps_at[:-1]
            )
        starts = np.flatnonzero(brk).tolist()
        ends = starts[1:] + [n]
        okl = ok.tolist()
        for a, b in zip(starts, ends, strict=True):
            if not okl[a]:
                times.append(ts[a])
                items.append(DecodeError(ErrorReason.BAD_CRC, 8, "ART_Samples: E2E CRC"))
                continue
            times.append(ts[b - 1])
            if b - a > 1:
                self.stimes[len(items)] = ts[a:b]
            items.append(make_block(int(index[a]), angles[a:b], int(status[a])))
            if jumps_at[b - 1]:
                times.append(ts[b - 1])
                items.append(DecodeError(ErrorReason.COUNTER_JUMP, 8, "counter"))

    def timing_arrays(self):
        if not self._timed:
            return None
        return tuple(np.concatenate([p[k] for p in self._timed]) for k in range(3))

    def decoder_stats(self) -> dict:
        d = self.dec.stats.as_dict()
        d["receive_errors"] = self.skipped.get("error_frame", 0)
        return d


class DbcLogInput(_Skips):
    """A third-party signal described by a DBC (the runtime's ``DbcSource`` decoding)."""

    kind = "dbc"

    def __init__(
        self,
        path: Path,
        dbc: str,
        message: str,
        angle: str,
        counter: str | None = None,
        unit: str | None = None,
        *,
        pieces=None,
        notes=(),
        max_abs_angle: float | None = None,
    ) -> None:
        from ..drivers import DbcSource

        super().__init__(path, pieces, notes)
        limit = {} if max_abs_angle is None else {"max_abs_angle": max_abs_angle}
        self.src = DbcSource(lambda: None, dbc, message, angle, counter, unit, **limit)
        self.index_bits = self.src.index_bits
        self.fid = self.src.message.frame_id
        self.ext = self.src.message.is_extended_frame
        self.messages = 0
        self.timestamps: list = []  # receive times of the frames decoded

    def _filter(self, buf):
        mine = []
        for m in buf:
            self.ids_seen[m.arbitration_id] += 1
            ours = m.arbitration_id == self.fid and bool(m.is_extended_id) == self.ext
            reason = self.skip_reason(m, ours)
            if reason is None:
                mine.append(m)
            else:
                self.skipped[reason] += 1
        return mine

    def chunks(self):
        """("data", t, [message]) per message of our id (exact mode)."""
        # the pieces of a rotated log in order (a foreign sensor sends no DeviceInfo to
        # carry over; a missing piece shows as a gap in its counter, if it has one)
        bufs = (b for p in self.paths for b in iter_log(p, defects=self.defects))
        for buf in bufs:
            self.messages += len(buf)
            for m in self._filter(buf):
                yield "data", m.timestamp, [m]

    def decode_live(self, messages) -> list:
        out = self.src.decode(messages)
        if out:
            self.timestamps.extend(m.timestamp for m in messages[-len(out) :])
        return out

    def batches(self):
        for _, t, msgs in self.chunks():
            out = self.decode_live(msgs)
            if out:
                yield np.full(len(out), t), out

    def decoder_stats(self) -> dict:
        return self.src.decoder_stats()
