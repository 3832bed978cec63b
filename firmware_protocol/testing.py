"""Stream builders shared by the tests, the fuzz target and the benchmark.

``corrupted_stream`` interleaves valid frames with injected faults whose effect on the
decoder counters is exactly predictable (see SPEC.md, "What the host does on each
error"), so a test can check both that every valid frame comes out and that every fault
is counted under the right reason.
"""

from __future__ import annotations

import random
import struct
from collections import Counter
from dataclasses import dataclass, field

from .crc import crc16_ccitt_false, crc32c
from .frames import (
    MAX_SERIAL_SAMPLES,
    VECTOR_MAX_SENSORS,
    DeviceInfo,
    Frame,
    Health,
    Output,
    SampleBlock,
    VectorFlags,
    VectorFrame,
)
from .serial_codec import HEADER_LEN, SYNC, encode_serial

__all__ = [
    "FAULT_KINDS",
    "CorruptedStream",
    "random_frame",
    "densest_sample_stream",
    "corrupted_stream",
]

#: Faults with an exactly predictable count. "random" bytes are recovery-only.
FAULT_KINDS = ("garbage", "bit_flip", "header_flip", "sync_flip", "truncate", "oversized",
               "unknown_type")  # fmt: skip


_F32 = struct.Struct("<f")
#: A frame type no version defines yet (0x42 was used before 1.2 made it sensor Samples).
UNKNOWN_TYPE = 0x7E


def _f32(x: float) -> float:
    return _F32.unpack(_F32.pack(x))[0]


def random_frame(rng: random.Random, index: int = 0) -> Frame:
    """A random frame, mostly sample blocks like a real stream; since 1.2 a third of them of
    a sensor other than 0 (serial types 0x41-0x45) and a few Vector frames."""
    kind = rng.random()
    sensor = rng.choice((1, 2, 3, 255)) if rng.random() < 0.3 else 0
    if kind < 0.8:
        n = rng.choice((1, 2, 10, 32, rng.randrange(1, MAX_SERIAL_SAMPLES + 1)))
        angles = tuple(rng.randrange(-(2**31), 2**31) for _ in range(n))
        time_us = rng.getrandbits(32) if rng.random() < 0.5 else None
        return SampleBlock(index & 0xFFFF_FFFF, angles, rng.getrandbits(3), time_us, sensor)
    if kind < 0.87:
        return Output(rng.getrandbits(32), rng.getrandbits(32), rng.randrange(-(2**63), 2**63),
                      _f32(rng.random()), _f32(rng.random()), rng.getrandbits(5),
                      sensor)  # fmt: skip
    if kind < 0.92:
        counters = [rng.getrandbits(32) for _ in range(8)]
        if counters[7] & 1:  # half the Health frames in the 1.0 layout (no counter)
            counters[7] = None
        return Health(rng.getrandbits(4), *counters, sensor)
    if kind < 0.95:
        isolated = rng.randrange(VECTOR_MAX_SENSORS) if rng.random() < 0.5 else None
        flags = rng.getrandbits(4) | (VectorFlags.ISOLATED if isolated is not None else 0)
        return VectorFrame(
            rng.getrandbits(32), rng.getrandbits(32),
            tuple(rng.randrange(-(2**63), 2**63) for _ in range(3)),
            tuple(_f32(rng.random()) for _ in range(3)),
            tuple(rng.randrange(-32767, 32768) for _ in range(3)), _f32(rng.random()),
            rng.getrandbits(16), rng.getrandbits(8), isolated, flags,
        )  # fmt: skip
    return DeviceInfo(rng.getrandbits(32), rng.randrange(1, 2**32), rng.randrange(1, 2**32),
                      1, rng.getrandbits(2), rng.getrandbits(32), sensor=sensor)  # fmt: skip


def densest_sample_stream(n_frames: int, seed: int = 0) -> tuple[bytes, int]:
    """Clean stream of MAX_SERIAL_SAMPLES-sample frames: (bytes, number of samples)."""
    rng = random.Random(seed)
    angles = tuple(rng.randrange(-(2**31), 2**31) for _ in range(MAX_SERIAL_SAMPLES))
    frames = [
        encode_serial(SampleBlock(k * MAX_SERIAL_SAMPLES, angles, 1, k)) for k in range(n_frames)
    ]
    return b"".join(frames), n_frames * MAX_SERIAL_SAMPLES


@dataclass
class CorruptedStream:
    data: bytes
    frames: list[Frame]  # the valid frames, in order
    faults: Counter = field(default_factory=Counter)  # injected fault kinds
    expected: Counter = field(default_factory=Counter)  # expected DecoderStats values


def _clean_encoding(rng: random.Random, index: int) -> tuple[Frame, bytes]:
    # Frames whose bytes hold the sync pattern only at offset 0 (and no stray 0xA5 at the
    # end), so the number of header rejections of a broken frame is exact.
    while True:
        frame = random_frame(rng, index)
        raw = encode_serial(frame)
        if raw.find(SYNC, 1) < 0 and raw[-1] != SYNC[0]:
            return frame, raw


def _garbage(rng: random.Random, n: int) -> bytes:
    return bytes(rng.choice(range(0, 0xA5)) for _ in range(n))  # never a sync byte


def _header(frame_type: int, length: int) -> bytes:
    head = struct.pack("<2sBBH", SYNC, frame_type, 0, length)
    return head + crc16_ccitt_false(head).to_bytes(2, "little")


def corrupted_stream(
    rng: random.Random, n_frames: int, fault_rate: float = 0.2,
    kinds: tuple[str, ...] = FAULT_KINDS,
) -> CorruptedStream:  # fmt: skip
    """Valid frames with a fault injected before each one with probability fault_rate.

    ``expected`` holds the DecoderStats counters the decoder must end with.
    """
    out = bytearray()
    result = CorruptedStream(b"", [])
    exp = result.expected
    index = 0
    for _ in range(n_frames):
        if rng.random() < fault_rate:
            kind = rng.choice(kinds)
            result.faults[kind] += 1
            _, victim = _clean_encoding(rng, index)
            if kind == "garbage":
                junk = _garbage(rng, rng.randrange(1, 200))
                exp["bytes_skipped"] += len(junk)
            elif kind == "bit_flip":  # payload or frame CRC: CRC-32C rejects the frame
                junk = bytearray(victim)
                bit = rng.randrange(HEADER_LEN * 8, len(junk) * 8)
                junk[bit // 8] ^= 1 << (bit % 8)
                exp["bad_crc"] += 1
            elif kind == "header_flip":  # type/length/header CRC: CRC-16 rejects the header
                junk = bytearray(victim)
                bit = rng.randrange(16, HEADER_LEN * 8)
                junk[bit // 8] ^= 1 << (bit % 8)
                exp["bad_header"] += 1
                exp["bytes_skipped"] += len(junk) - 2
            elif kind == "sync_flip":  # no sync: the whole frame is skipped as garbage
                junk = bytearray(victim)
                junk[1] ^= 1 << rng.randrange(8)
                exp["bytes_skipped"] += len(junk)
            elif kind == "truncate":  # cut after the header; the next frame starts inside
                junk = victim[: rng.randrange(HEADER_LEN, len(victim))]
                exp["truncated"] += 1
            elif kind == "oversized":  # valid header CRC, length beyond MAX_PAYLOAD_LEN
                tail = _garbage(rng, rng.randrange(0, 50))
                junk = (
                    _header(rng.choice((1, 2, 3, UNKNOWN_TYPE)), rng.randrange(1037, 65536)) + tail
                )
                exp["bad_length"] += 1
                exp["bytes_skipped"] += len(tail)
            else:  # unknown_type: well-formed, skipped without losing sync
                payload = _garbage(rng, rng.randrange(0, 40))
                head = _header(UNKNOWN_TYPE, len(payload))
                junk = head + payload
                junk += crc32c(junk).to_bytes(4, "little")
                exp["unknown_type"] += 1
            if kind != "unknown_type":
                exp["resyncs"] += 1
                exp["bytes_discarded"] += len(junk)
            else:
                exp["bytes_accepted"] += len(junk)
            out += junk
        frame, raw = _clean_encoding(rng, index)
        if isinstance(frame, SampleBlock):
            index += frame.count
            exp["samples_ok"] += frame.count
        exp["frames_ok"] += 1
        exp["bytes_accepted"] += len(raw)
        result.frames.append(frame)
        out += raw
    result.data = bytes(out)
    exp["bytes_in"] = len(out)
    return result
