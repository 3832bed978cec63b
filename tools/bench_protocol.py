"""Throughput of the firmware_protocol codecs on one core.

    python tools/bench_protocol.py            # full run (~20 s)
    python tools/bench_protocol.py --quick    # smoke run

Decode: serial stream (densest 256-sample frames and 10-sample frames) and CAN messages
(classic, 1 sample; FD, 14 samples), clean and with 1 % of frames/messages corrupted by
one bit flip. Encode: the same frames. Prints a Markdown table; best of --repeat runs.
"""

from __future__ import annotations

import argparse
import platform
import random
import sys
import time
from collections.abc import Callable

from firmware_protocol import (
    CAN_FD_SAMPLES,
    MAX_SERIAL_SAMPLES,
    CanDecoder,
    CanEncoder,
    SampleBlock,
    SerialDecoder,
    crc_extension_in_use,
    encode_serial,
)


def _blocks(n_frames: int, per_frame: int, seed: int = 0) -> list[SampleBlock]:
    rng = random.Random(seed)
    angles = tuple(rng.randrange(-(2**31), 2**31) for _ in range(per_frame))
    return [SampleBlock((k * per_frame) & 0xFFFFFFFF, angles, 1) for k in range(n_frames)]


def _flip_some(chunks: list[bytes], rate: float, seed: int = 1) -> list[bytes]:
    rng = random.Random(seed)
    out = []
    for raw in chunks:
        if rng.random() < rate:
            data = bytearray(raw)
            bit = rng.randrange(len(data) * 8)
            data[bit // 8] ^= 1 << (bit % 8)
            raw = bytes(data)
        out.append(raw)
    return out


def _best(fn: Callable[[], int], repeat: int) -> tuple[float, int]:
    best, count = float("inf"), 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        count = fn()
        best = min(best, time.perf_counter() - t0)
    return best, count


def bench(n_samples: int, repeat: int) -> list[tuple[str, float, float]]:
    rows = []

    def serial_decode(label: str, per_frame: int, rate: float) -> None:
        blocks = _blocks(max(1, n_samples // per_frame), per_frame)
        data = b"".join(_flip_some([encode_serial(b) for b in blocks], rate))

        def run() -> int:
            decoder = SerialDecoder()
            # feed in 64 KiB reads, as from a port or file
            for k in range(0, len(data), 65536):
                for _ in decoder.feed(data[k : k + 65536]):
                    pass
            return decoder.stats.samples_ok

        dt, samples = _best(run, repeat)
        rows.append((label, samples / dt, samples / per_frame / dt))

    def can_decode(label: str, fd: bool, rate: float) -> None:
        per = CAN_FD_SAMPLES if fd else 1
        encoder = CanEncoder(fd=fd)
        blocks = _blocks(max(1, n_samples // per // 4), per)
        messages = [m for b in blocks for m in encoder.encode(b)]
        datas = _flip_some([m.data for m in messages], rate)
        messages = [m._replace(data=d) for m, d in zip(messages, datas, strict=True)]

        def run() -> int:
            decoder = CanDecoder()
            for m in messages:
                for _ in decoder.feed(m):
                    pass
            return decoder.stats.samples_ok

        dt, samples = _best(run, repeat)
        rows.append((label, samples / dt, len(messages) / dt))

    def encode(label: str, fn: Callable[[SampleBlock], object], per: int, count: int) -> None:
        blocks = _blocks(max(1, count), per)

        def run() -> int:
            for b in blocks:
                fn(b)
            return len(blocks) * per

        dt, samples = _best(run, repeat)
        rows.append((label, samples / dt, len(blocks) / dt))

    densest = MAX_SERIAL_SAMPLES
    serial_decode(f"serial decode, {densest} samples/frame, clean", densest, 0)
    serial_decode(f"serial decode, {MAX_SERIAL_SAMPLES} samples/frame, 1 % corrupted",
                  MAX_SERIAL_SAMPLES, 0.01)  # fmt: skip
    serial_decode("serial decode, 10 samples/frame, clean", 10, 0)
    serial_decode("serial decode, 10 samples/frame, 1 % corrupted", 10, 0.01)
    can_decode("CAN classic decode, 1 sample/msg, clean", False, 0)
    can_decode("CAN classic decode, 1 sample/msg, 1 % corrupted", False, 0.01)
    can_decode("CAN FD decode, 14 samples/msg, clean", True, 0)
    can_decode("CAN FD decode, 14 samples/msg, 1 % corrupted", True, 0.01)
    encode(f"serial encode, {MAX_SERIAL_SAMPLES} samples/frame", encode_serial,
           MAX_SERIAL_SAMPLES, n_samples // MAX_SERIAL_SAMPLES)  # fmt: skip
    encode("serial encode, 10 samples/frame", encode_serial, 10, n_samples // 40)
    fd_encoder = CanEncoder(fd=True)
    encode("CAN FD encode, 14 samples/msg", fd_encoder.encode, CAN_FD_SAMPLES, n_samples // 56)
    classic = CanEncoder()
    encode("CAN classic encode, 1 sample/msg", classic.encode, 1, n_samples // 40)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000, help="samples per case")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="20k samples, 1 repeat")
    args = parser.parse_args(argv)
    if args.quick:
        args.samples, args.repeat = 20_000, 1
    print(f"python {platform.python_version()} on {platform.machine()}, "
          f"crcmod C extension: {crc_extension_in_use()}")  # fmt: skip
    print()
    print("| case | samples/s | frames/s |")
    print("| --- | ---: | ---: |")
    for label, sps, fps in bench(args.samples, args.repeat):
        print(f"| {label} | {sps / 1e6:.2f} M | {fps / 1e3:.1f} k |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
