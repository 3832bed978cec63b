"""The compiled frame scan's tables and kernels (``accel_rt.replay._scan``) against
independent truths: the published check values of the CRCs (computed here with the tables
in plain Python), the protocol's own CRCs (crcmod) on random data, and the protocol's
encoder — checks that ran at import before issue 13 and now run here and in ``warm()``.
"""

from __future__ import annotations

import numpy as np
import pytest

from accel_rt.jit import load_compiled
from firmware_protocol import SampleBlock, crc8_autosar, crc16_ccitt_false, crc32c, encode_serial

CHECK = b"123456789"


@pytest.fixture(scope="module")
def sc():
    return load_compiled("accel_rt.replay._scan", "the replay's frame scan")


def _crc16(t16, data: bytes) -> int:
    c = 0xFFFF
    for b in data:
        c = ((c << 8) & 0xFFFF) ^ int(t16[((c >> 8) ^ b) & 0xFF])
    return c


def _crc32c(t32, data: bytes) -> int:
    c = 0xFFFFFFFF
    for b in data:
        c = (c >> 8) ^ int(t32[(c ^ b) & 0xFF])
    return c ^ 0xFFFFFFFF


def _crc8(t8, data: bytes) -> int:
    c = 0xFF
    for b in data:
        c = int(t8[c ^ b])
    return c ^ 0xFF


def test_tables_give_the_published_check_values(sc):
    assert _crc16(sc.T16, CHECK) == 0x29B1  # CRC-16/CCITT-FALSE
    assert _crc32c(sc.T32, CHECK) == 0xE3069283  # CRC-32C (Castagnoli)
    assert _crc8(sc.T8, CHECK) == 0xDF  # CRC-8/AUTOSAR


def test_tables_agree_with_the_protocol_crcs_on_random_data(sc):
    rng = np.random.default_rng(0)
    for n in (1, 7, 64, 1500):
        data = rng.integers(0, 256, n).astype(np.uint8).tobytes()
        assert _crc16(sc.T16, data) == crc16_ccitt_false(data)
        assert _crc32c(sc.T32, data) == crc32c(data)
        assert _crc8(sc.T8, data) == crc8_autosar(data)


def test_crc8_rows_is_the_protocol_crc_per_row(sc):
    rng = np.random.default_rng(1)
    rows = rng.integers(0, 256, (64, 64)).astype(np.uint8)
    for offset in (0, 1, 5):
        want = [crc8_autosar(bytes((offset,)) + r[1:].tobytes()) for r in rows]
        assert sc.crc8_rows(offset, rows, sc.T8).tolist() == want


def test_the_decoders_crc8_rows_and_its_numpy_reference_agree():
    """``decode.crc8_rows`` (compiled, what the CAN bulk decoder uses) and the numpy
    table reference give the protocol's CRC-8/AUTOSAR (crcmod) for every row, including
    the published check value's payload."""
    from accel_rt.replay.decode import crc8_rows, crc8_rows_numpy

    rng = np.random.default_rng(2)
    rows = rng.integers(0, 256, (200, 8)).astype(np.uint8)
    for offset in (0, 1, 5, 10):
        want = [crc8_autosar(bytes((offset,)) + r[1:].tobytes()) for r in rows]
        assert crc8_rows(offset, rows).tolist() == want
        assert crc8_rows_numpy(offset, rows).tolist() == want


def test_scan_stops_at_the_first_damaged_frame(sc):
    """Random sample frames back to back; one random bit flipped: the scan returns
    exactly the frames before the damaged one (every flip breaks the sync, the header
    CRC-16, a length check or the CRC-32C)."""
    rng = np.random.default_rng(2)
    frames = [
        encode_serial(
            SampleBlock(
                int(rng.integers(0, 2**31)),
                tuple(int(v) for v in rng.integers(-(2**31), 2**31, int(k))),
                1,
                int(rng.integers(0, 2**32)),
            )
        )
        for k in rng.integers(1, 40, 30)
    ]
    starts = np.cumsum([0] + [len(f) for f in frames])
    stream = bytearray(b"".join(frames))
    min_len = np.full(256, 1037, dtype=np.int64)
    start, kind, count = (np.zeros(64, np.int64) for _ in range(3))
    n, pos = sc.scan(
        np.frombuffer(bytes(stream), np.uint8), 0, min_len, sc.T16, sc.T32, start, kind, count
    )
    assert (n, pos) == (len(frames), len(stream))
    assert start[:n].tolist() == starts[:-1].tolist()
    for _ in range(50):
        bit = int(rng.integers(0, 8 * len(stream)))
        bad = bytearray(stream)
        bad[bit // 8] ^= 1 << (bit % 8)
        hit = int(np.searchsorted(starts, bit // 8, side="right")) - 1
        n, pos = sc.scan(
            np.frombuffer(bytes(bad), np.uint8), 0, min_len, sc.T16, sc.T32, start, kind, count
        )
        assert (n, pos) == (hit, int(starts[hit]))


def test_warm_refuses_a_wrong_table(sc, monkeypatch):
    """The warm-up checks what it runs: a corrupted table is an error, not a mis-scan."""
    sc.warm()
    for name in ("T16", "T32", "T8"):
        bad = getattr(sc, name).copy()
        bad ^= 1  # every entry: the warm-up frames use some
        monkeypatch.setattr(sc, name, bad)
        with pytest.raises(RuntimeError, match="disagrees"):
            sc.warm()
        monkeypatch.undo()
