"""Compiled (numba) scan of a serial capture: runs of well-formed frames, CRCs checked.

``scan(buf, pos, …)`` walks back-to-back frames from ``pos`` while each one has the sync
word, a plausible length, a good header CRC-16/CCITT-FALSE, a good CRC-32C and (sample
frames) a consistent format and count, or (other types) at least its minimum length; it
stops at the first frame that does not, which ``SerialBulkDecoder`` hands to the live
decoder exactly as before. The CRC tables are checked at import against crcmod (the
protocol's own CRCs) and the published check values.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from firmware_protocol import crc16_ccitt_false, crc32c

__all__ = ["scan", "crc8_rows", "T16", "T32"]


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
        want = (np.uint32(buf[end - 4]) | (np.uint32(buf[end - 3]) << np.uint32(8))
                | (np.uint32(buf[end - 2]) << np.uint32(16))
                | (np.uint32(buf[end - 1]) << np.uint32(24)))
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


def _check() -> None:
    probe = np.frombuffer(b"123456789", dtype=np.uint8)
    if _crc16(probe, 0, 9, T16) != 0x29B1 or crc16_ccitt_false(b"123456789") != 0x29B1:
        raise RuntimeError("CRC-16/CCITT-FALSE table does not give its check value 0x29B1")
    if int(_crc32c(probe, 0, 9, T32)) != 0xE3069283 or crc32c(b"123456789") != 0xE3069283:
        raise RuntimeError("CRC-32C table does not give its check value 0xE3069283")
    rnd = np.random.default_rng(0).integers(0, 256, 1500).astype(np.uint8)
    if int(_crc32c(rnd, 3, 1400, T32)) != crc32c(rnd[3:1400].tobytes()) or \
            _crc16(rnd, 7, 13, T16) != crc16_ccitt_false(rnd[7:13].tobytes()):
        raise RuntimeError("compiled CRCs disagree with crcmod")


_check()
