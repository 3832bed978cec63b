"""Compiled (numba) scan of a serial capture: runs of well-formed frames, CRCs checked.

``scan(buf, pos, …)`` walks back-to-back frames from ``pos`` while each one has the sync
word, a plausible length, a good header CRC-16/CCITT-FALSE, a good CRC-32C and (sample
frames) a consistent format and count, or (other types) at least its minimum length; it
stops at the first frame that does not, which ``SerialBulkDecoder`` hands to the live
decoder exactly as before. Nothing is compiled or checked at import: ``accel_rt.jit``
loads this module and calls :func:`warm` (every kernel once on tiny inputs of the types the
decoders pass, so a run never compiles later; on those inputs the tables are checked against
the protocol's own encoder and CRCs). ``tests/test_replay_scan.py`` checks the tables
against the published check values and random data.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["scan", "crc8_rows", "warm", "T8", "T16", "T32"]


def _table16() -> np.ndarray:
    t = np.zeros(256, dtype=np.uint16)
    for b in range(256):
        c = b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
        t[b] = c
    return t


def _table32c() -> np.ndarray:
    t = np.zeros(256, dtype=np.uint32)
    for b in range(256):
        c = b
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        t[b] = c
    return t


def _table8() -> np.ndarray:
    """CRC-8/AUTOSAR (poly 0x2F, MSB first), as ``accel_rt.replay.decode.crc8_table``."""
    t = np.zeros(256, dtype=np.uint8)
    for b in range(256):
        c = b
        for _ in range(8):
            c = ((c << 1) ^ 0x2F) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        t[b] = c
    return t


T8 = _table8()
T16 = _table16()
T32 = _table32c()


@njit(cache=True, nogil=True, boundscheck=False)
def _crc16(buf, a, b, t16):
    c = 0xFFFF
    for i in range(a, b):
        c = ((c << 8) & 0xFFFF) ^ t16[((c >> 8) ^ buf[i]) & 0xFF]
    return c


@njit(cache=True, nogil=True, boundscheck=False)
def _crc32c(buf, a, b, t32):
    c = np.uint32(0xFFFFFFFF)
    for i in range(a, b):
        c = (c >> np.uint32(8)) ^ t32[(c ^ np.uint32(buf[i])) & np.uint32(0xFF)]
    return c ^ np.uint32(0xFFFFFFFF)


@njit(cache=True, nogil=True, boundscheck=False)
def scan(buf, pos, min_len, t16, t32, start, kind, count):
    """Frames from ``pos``: their starts, kinds (1 samples, 2 other) and sample counts
    into the arrays (as many as fit). Returns (frames found, position after them)."""
    L = buf.size
    n = 0
    while pos + 8 <= L and n < start.size:
        if buf[pos] != 0xA5 or buf[pos + 1] != 0x5A:
            break
        ftype = buf[pos + 2]
        plen = buf[pos + 4] | (np.int64(buf[pos + 5]) << 8)
        if plen > 1036 or pos + 12 + plen > L:
            break
        if _crc16(buf, pos, pos + 6, t16) != (buf[pos + 6] | (np.int64(buf[pos + 7]) << 8)):
            break
        end = pos + 12 + plen
        k = 2
        cnt = 0
        if ftype == 2:
            if plen < 16:
                break
            cnt = buf[pos + 10] | (np.int64(buf[pos + 11]) << 8)
            if not (buf[pos + 8] == 1 and plen == 12 + 4 * cnt and 1 <= cnt <= 256):
                break
            k = 1
        elif plen < min_len[ftype]:
            break
        want = (
            np.uint32(buf[end - 4])
            | (np.uint32(buf[end - 3]) << np.uint32(8))
            | (np.uint32(buf[end - 2]) << np.uint32(16))
            | (np.uint32(buf[end - 1]) << np.uint32(24))
        )
        if _crc32c(buf, pos, end - 4, t32) != want:
            break
        start[n] = pos
        kind[n] = k
        count[n] = cnt
        n += 1
        pos = end
    return n, pos


@njit(cache=True, nogil=True, boundscheck=False)
def crc8_rows(offset, rows, t8):
    """CRC-8/AUTOSAR E2E of each payload row: DataID ``offset``, then bytes 1 … (as
    ``decode.crc8_rows``, which checks it)."""
    n, w = rows.shape
    out = np.empty(n, np.uint8)
    for i in range(n):
        c = t8[0xFF ^ offset]
        for j in range(1, w):
            c = t8[c ^ rows[i, j]]
        out[i] = c ^ 0xFF
    return out


def warm() -> None:
    """Run every kernel once on tiny inputs of the exact types the decoders pass (a
    read-only byte buffer from ``np.frombuffer(bytes)``, int64 position and arrays; the
    CAN rows read-only and writable), so numba compiles — or loads from its cache — all of
    them now and never in the middle of a replay. The results are checked against the
    protocol's encoder and CRCs (crcmod): a wrong table is an error here, not a silent
    mis-scan. Called by ``accel_rt.jit.load_compiled``."""
    from firmware_protocol import SampleBlock, crc8_autosar, encode_serial

    frame = encode_serial(SampleBlock(7, (1, -2, 3), 1, 123))
    min_len = np.full(256, 1037, dtype=np.int64)
    start, kind, count = (np.zeros(4, np.int64) for _ in range(3))
    for data, want in ((frame + frame, 2), (_flip(frame, 6), 0), (_flip(frame, -5), 0)):
        # two good frames; a bad header CRC-16 byte; a bad payload byte (CRC-32C)
        n, pos = scan(np.frombuffer(data, dtype=np.uint8), 0, min_len, T16, T32, start, kind, count)
        if n != want or (want and (pos != len(data) or kind[0] != 1 or count[0] != 3)):
            raise RuntimeError(
                "the compiled frame scan disagrees with the protocol's "
                "encoder (CRC-16/CCITT-FALSE or CRC-32C table)"
            )
    payload = bytes(range(1, 8))
    rows = np.frombuffer(b"\0" + payload, dtype=np.uint8).reshape(1, 8)
    for r in (rows, rows.copy()):
        for offset in (0, 5):
            if int(crc8_rows(offset, r, T8)[0]) != crc8_autosar(bytes((offset,)) + payload):
                raise RuntimeError("the compiled CRC-8/AUTOSAR disagrees with the protocol")


def _flip(data: bytes, i: int) -> bytes:
    b = bytearray(data)
    b[i] ^= 0x01
    return bytes(b)
