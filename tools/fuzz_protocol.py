"""Bounded-time fuzzing of the serial and CAN decoders.

    python tools/fuzz_protocol.py --seconds 60 [--seed 1]

Each iteration mutates a valid stream (bit flips, byte insertions/deletions, splices,
random runs, cut-offs), feeds it to a SerialDecoder in random chunk sizes and a mutated
message sequence to a CanDecoder, and checks the invariants the decoders promise:

* no exception under the default policy;
* every input byte is accounted for (accepted + discarded + buffered == fed);
* the buffer stays below MAX_FRAME_LEN between calls;
* every decoded serial frame re-encodes to bytes that occur in the input (no false frames);
* every decoded CAN frame came from messages that were not corrupted.

With atheris installed, ``--atheris`` runs the same serial check under libFuzzer instead.
Exit status 1 and the failing input in hex on the first violation.
"""

from __future__ import annotations

import argparse
import dataclasses
import random
import sys
import time

from firmware_protocol import (
    MAX_FRAME_LEN,
    CanDecoder,
    CanEncoder,
    DecodeError,
    Output,
    SampleBlock,
    SerialDecoder,
    UnknownFrame,
    encode_serial,
)
from firmware_protocol.testing import random_frame


def mutate(rng: random.Random, data: bytes) -> bytes:
    buf = bytearray(data)
    for _ in range(rng.randrange(1, 8)):
        op = rng.randrange(6)
        pos = rng.randrange(len(buf) + 1)
        if op == 0 and buf:
            buf[min(pos, len(buf) - 1)] ^= 1 << rng.randrange(8)
        elif op == 1:
            buf[pos:pos] = rng.randbytes(rng.randrange(1, 64))
        elif op == 2:
            del buf[pos : pos + rng.randrange(1, 64)]
        elif op == 3:
            src = rng.randrange(len(buf) + 1)
            buf[pos:pos] = buf[src : src + rng.randrange(1, 200)]
        elif op == 4:
            buf[pos:pos] = b"\xa5\x5a" + rng.randbytes(rng.randrange(0, 12))
        else:
            del buf[pos:]
    return bytes(buf)


def check_serial(data: bytes, chunks: list[int]) -> None:
    decoder = SerialDecoder()
    items, k = [], 0
    for size in chunks:
        items += decoder.feed(data[k : k + size])
        k += size
        assert decoder.buffered < MAX_FRAME_LEN, "buffer grew beyond one frame"
    items += decoder.feed(data[k:])
    assert decoder.buffered < MAX_FRAME_LEN, "buffer grew beyond one frame"
    items += decoder.flush()
    s = decoder.stats
    assert s.bytes_in == len(data), "bytes_in"
    assert s.bytes_in == s.bytes_accepted + s.bytes_discarded, "byte accounting"
    for item in items:
        if not isinstance(item, (DecodeError, UnknownFrame)):
            assert encode_serial(item) in data, f"false frame {item!r}"


def check_can(rng: random.Random) -> None:
    encoder = CanEncoder(fd=rng.random() < 0.5)
    messages, intact = [], set()
    for k in range(rng.randrange(1, 30)):
        frame = random_frame(rng, k)
        if isinstance(frame, Output):  # CAN carries int48 acceleration
            frame = dataclasses.replace(frame, acceleration_nms2=frame.acceleration_nms2 >> 16)
        for m in encoder.encode(frame):
            if rng.random() < 0.1:
                data = bytearray(m.data)
                if rng.random() < 0.5 and data:
                    data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
                else:
                    data = data[: rng.randrange(len(data))]
                m = m._replace(data=bytes(data))
            elif rng.random() < 0.05:
                original_id = m.arbitration_id
                m = m._replace(arbitration_id=rng.randrange(0x800))
                if m.arbitration_id == original_id:  # may land on its own id
                    intact.add((m.arbitration_id, m.data))
            else:
                intact.add((m.arbitration_id, m.data))
            messages.append(m)
    if rng.random() < 0.1:
        rng.shuffle(messages)
    decoder = CanDecoder()
    for m in messages:
        for item in decoder.feed(m):
            if isinstance(item, SampleBlock):
                assert any(d[2:4] == item.first_index.to_bytes(2, "little") for _, d in intact)


def run(seconds: float, seed: int) -> int:
    rng = random.Random(seed)
    deadline = time.monotonic() + seconds
    iterations = 0
    while time.monotonic() < deadline:
        clean = b"".join(encode_serial(random_frame(rng, k)) for k in range(rng.randrange(1, 12)))
        data = mutate(rng, clean) if rng.random() < 0.9 else rng.randbytes(rng.randrange(4000))
        chunks = [rng.choice((1, 2, 7, 64, 1000, 5000)) for _ in range(rng.randrange(0, 20))]
        try:
            check_serial(data, chunks)
            check_can(rng)
        except Exception as exc:  # report the reproducer, whatever the failure
            print(f"FAIL after {iterations} iterations: {exc!r}\ninput: {data.hex()}")
            print(f"chunks: {chunks}")
            return 1
        iterations += 1
    print(f"ok: {iterations} iterations in {seconds:g} s, seed {seed}")
    return 0


def run_atheris() -> int:  # pragma: no cover - optional dependency
    import atheris

    def one(data: bytes) -> None:
        check_serial(data, [len(data) // 3, len(data) // 3])

    atheris.Setup(sys.argv, one)
    atheris.Fuzz()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--atheris", action="store_true", help="libFuzzer via atheris")
    args, _ = parser.parse_known_args(argv)
    return run_atheris() if args.atheris else run(args.seconds, args.seed)


if __name__ == "__main__":
    sys.exit(main())
