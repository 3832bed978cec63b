"""Vectorized decode paths for replay: whole files of frames to sample arrays.

The live decoders (``firmware_protocol.SerialDecoder``, ``CanDecoder``) handle one read
at a time in Python. Replay has the whole file, so the common case — well-formed sample
frames — is decoded here in bulk (one ``np.frombuffer`` per frame on serial, a handful of
numpy operations per 1024 messages on CAN), and everything else (DeviceInfo, Output
echoes, garbage, CRC failures, cut-off frames) goes through the live decoders
themselves, so their counters and events are the live ones. ``tests/test_replay_decode.py``
checks both paths frame for frame against the live decoders.
"""

from __future__ import annotations

import struct

import numpy as np

from firmware_protocol import (
    FrameType,
    SampleBlock,
    SerialDecoder,
    UnknownFrame,
    crc16_ccitt_false,
    crc32c,
)
from firmware_protocol.errors import DecoderStats
from firmware_protocol.serial_codec import parse_payload

__all__ = ["make_block", "SerialBulkDecoder", "crc8_table", "crc8_rows"]

_SYNC = b"\xa5\x5a"
_HDR = struct.Struct("<2sBBHH")
_SHDR = struct.Struct("<BBHII")
_U32 = struct.Struct("<I")
_SAMPLES = 0x02
_MAX_PAYLOAD = 1036
_TIME_VALID = 0x08
# minimum payload lengths (SPEC §3.2) of the other frame types
_MIN_LEN = {
    int(FrameType.DEVICE_INFO): 20,
    int(FrameType.OUTPUT): 28,
    int(FrameType.HEALTH): 32,
    int(FrameType.REQUEST): 4,
}
_MIN_LEN_T = np.full(256, _MAX_PAYLOAD + 1, dtype=np.int64)
for _k, _v in _MIN_LEN.items():
    _MIN_LEN_T[_k] = _v
_U16 = struct.Struct("<H")
u16len = _U16.unpack_from
_SCANNER = False


def _scanner():
    """The compiled frame scan (``accel_rt.replay._scan``), loaded and warmed at first use
    (``accel_rt.jit``: one line on stderr when numba compiles it, a cold cache)."""
    global _SCANNER
    if _SCANNER is False:
        from ..jit import load_compiled

        _SCANNER = load_compiled("accel_rt.replay._scan", "the replay's frame scan")
    return _SCANNER


def make_block(
    first_index: int, angles, status: int, device_time_us=None, sensor: int = 0
) -> SampleBlock:
    """A SampleBlock whose ``angles`` is a numpy array (the pipeline takes any sequence;
    the dataclass's own check ``not angles`` does not accept arrays). Every slot is set,
    ``sensor`` (protocol 1.2) included: an unset slot would fail ``==`` and ``.sensor``."""
    b = object.__new__(SampleBlock)
    object.__setattr__(b, "first_index", first_index)
    object.__setattr__(b, "angles", angles)
    object.__setattr__(b, "status", status)
    object.__setattr__(b, "device_time_us", device_time_us)
    object.__setattr__(b, "sensor", sensor)
    return b


class SerialBulkDecoder:
    """Decodes a serial byte stream split in records (the captured reads).

    ``decode(stream, rec_end)`` returns ``[(record, item), …]``: each item tagged with the
    record in which its last byte arrived, as the live decoder would have produced it
    while being fed record by record. Sample frames with valid CRCs are parsed here;
    from anything else on, the bytes of that record and of the following ones go through
    one ``SerialDecoder`` until it holds no partial frame at a record boundary.
    """

    def __init__(self) -> None:
        self.dec = SerialDecoder()
        self.fast = DecoderStats()
        self.fast_frames = 0
        self.slow_records = 0
        self._synced = False

    @property
    def synced(self) -> bool:
        """The last bytes were a clean sample frame parsed here (the live decoder is told
        it is aligned before it takes over): part of the state a cut carries."""
        return self._synced

    def stats(self) -> dict:
        a, b = self.fast, self.dec.stats
        return {k: getattr(a, k) + getattr(b, k) for k in a.as_dict()}

    def decode(self, stream: bytes, rec_end: np.ndarray) -> list:
        out: list = []
        app = out.append
        L = len(stream)
        ends = rec_end.tolist()
        nrec = len(ends)
        r = 0  # record holding byte `pos`
        pos = 0
        hdr = _HDR.unpack_from
        shdr = _SHDR.unpack_from
        u32 = _U32.unpack_from
        mv = memoryview(stream)
        fast = self.fast
        frombuffer = np.frombuffer
        i4 = np.dtype("<i4")
        if self.dec.buffered:
            # a frame cut by the end of the previous piece: its rest goes to the live
            # decoder first, as if the pieces were one stream
            r, pos = self._live(mv, ends, 0, 0, app)
        sc = _scanner()
        if sc is not None:
            buf = np.frombuffer(stream, dtype=np.uint8)
            ends_arr = np.asarray(rec_end, dtype=np.int64)
            cap = 8192
            f_start = np.empty(cap, np.int64)
            f_kind = np.empty(cap, np.int64)
            f_count = np.empty(cap, np.int64)
        while pos < L:
            while r < nrec and ends[r] <= pos:
                r += 1
            if sc is not None:
                # the compiled scan: a run of well-formed frames, then the checks below
                # (which that frame fails) send the rest to the live decoder as before
                nf, stop = sc.scan(buf, pos, _MIN_LEN_T, sc.T16, sc.T32, f_start, f_kind, f_count)
                if nf:
                    starts = f_start[:nf]
                    kinds = f_kind[:nf].tolist()
                    fends = starts + 24 + 4 * f_count[:nf]  # samples; others fixed below
                    st_list = starts.tolist()
                    for q in range(nf):
                        if kinds[q] == 2:
                            fends[q] = st_list[q] + 12 + u16len(stream, st_list[q] + 4)[0]
                    recs = np.searchsorted(ends_arr, fends, side="left").tolist()
                    fe = fends.tolist()
                    broke = False
                    for q in range(nf):
                        p0, end, rr = st_list[q], fe[q], recs[q]
                        if kinds[q] == 1:
                            _f, status, count, first, time_us = shdr(stream, p0 + 8)
                            app(
                                (
                                    rr,
                                    make_block(
                                        first,
                                        frombuffer(stream, i4, count, p0 + 20),
                                        status & 0x07,
                                        time_us if status & _TIME_VALID else None,
                                    ),
                                )
                            )
                            fast.samples_ok += count
                            self.fast_frames += 1
                        else:
                            ftype = stream[p0 + 2]
                            item = parse_payload(ftype, stream, p0 + 8, end - p0 - 12)
                            if type(item) is tuple or type(item) is UnknownFrame:
                                stop = p0  # not a frame the fast path takes: live decoder
                                broke = True
                                break
                            app((rr, item))
                        fast.frames_ok += 1
                        fast.bytes_accepted += end - p0
                        fast.bytes_in += end - p0
                    if q or not broke:
                        self._synced = True
                    pos = stop
                    if broke or nf == cap:
                        if not broke:
                            continue
                    if pos >= L:
                        break
                    while r < nrec and ends[r] <= pos:
                        r += 1
            ok = False
            other = None
            if pos + 8 <= L:
                sync, ftype, _res, plen, hcrc = hdr(stream, pos)
                if (
                    sync == _SYNC
                    and plen <= _MAX_PAYLOAD
                    and pos + 12 + plen <= L
                    and crc16_ccitt_false(mv[pos : pos + 6]) == hcrc
                ):
                    end = pos + 12 + plen
                    if ftype == _SAMPLES and plen >= 16:
                        fmt, status, count, first, time_us = shdr(stream, pos + 8)
                        if (
                            fmt == 1
                            and plen == 12 + 4 * count
                            and 1 <= count <= 256
                            and crc32c(mv[pos : end - 4]) == u32(stream, end - 4)[0]
                        ):
                            ok = True
                    elif (
                        plen >= _MIN_LEN.get(ftype, _MAX_PAYLOAD + 1)
                        and crc32c(mv[pos : end - 4]) == u32(stream, end - 4)[0]
                    ):
                        item = parse_payload(ftype, stream, pos + 8, plen)
                        if type(item) is not tuple and type(item) is not UnknownFrame:
                            other = item
            if other is not None:
                rr = r
                while ends[rr] < end:
                    rr += 1
                app((rr, other))
                fast.frames_ok += 1
                fast.bytes_accepted += end - pos
                fast.bytes_in += end - pos
                self._synced = True
                pos = end
                continue
            if ok:
                rr = r
                while ends[rr] < end:
                    rr += 1
                angles = frombuffer(stream, i4, count, pos + 20)
                app(
                    (
                        rr,
                        make_block(
                            first, angles, status & 0x07, time_us if status & _TIME_VALID else None
                        ),
                    )
                )
                fast.frames_ok += 1
                fast.samples_ok += count
                fast.bytes_accepted += end - pos
                fast.bytes_in += end - pos
                self.fast_frames += 1
                self._synced = True
                pos = end
                continue
            # anything else: the live decoder, from here to a clean record boundary
            if self._synced:
                self.dec.mark_aligned()  # as the live decoder after a good frame
                self._synced = False
            r, pos = self._live(mv, ends, r, pos, app)
        return out

    def _live(self, mv, ends, r: int, lo: int, app) -> tuple[int, int]:
        """Records r, r+1, … (from byte lo) through the live decoder until it holds no
        partial frame at a record boundary; returns the next record and byte."""
        dec = self.dec
        while r < len(ends):
            hi = ends[r]
            for item in dec.feed(mv[lo:hi]):
                app((r, item))
            self.slow_records += 1
            lo = hi
            r += 1
            if dec.buffered == 0:
                break
        return r, lo

    def flush(self) -> list:
        return list(self.dec.flush())

    def reset(self) -> None:
        """As the live source's ``reset_decoder`` after a reconnect: buffered bytes of a
        cut-off frame are dropped (counted as skipped)."""
        self.dec.reset()


# -- CAN: CRC-8/AUTOSAR over many payloads at once ---------------------------------------


def crc8_table() -> np.ndarray:
    """The 256-entry table of CRC-8/AUTOSAR (poly 0x2F, MSB first)."""
    t = np.zeros(256, dtype=np.uint8)
    for b in range(256):
        c = b
        for _ in range(8):
            c = ((c << 1) ^ 0x2F) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        t[b] = c
    return t


_T8 = crc8_table()


def crc8_rows(offset: int, rows: np.ndarray) -> np.ndarray:
    """E2E CRC of each payload row (DataID = ``offset``, then bytes 1..n-1), compiled
    (``_scan.crc8_rows``; its warm-up and tests/test_replay_scan.py check it against the
    protocol's CRC, crcmod's, and :func:`crc8_rows_numpy`)."""
    return _scanner().crc8_rows(offset, np.ascontiguousarray(rows), _T8)


def crc8_rows_numpy(offset: int, rows: np.ndarray) -> np.ndarray:
    """:func:`crc8_rows` in numpy table lookups: the reference the compiled one is tested
    against."""
    crc = np.full(rows.shape[0], 0xFF ^ offset, dtype=np.uint8)
    crc = _T8[crc]
    for j in range(1, rows.shape[1]):
        crc = _T8[crc ^ rows[:, j]]
    return crc ^ np.uint8(0xFF)
