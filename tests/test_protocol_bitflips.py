"""Every single-bit flip of every frame type is detected, on serial and on CAN."""

import pytest

from firmware_protocol import (
    MAX_SERIAL_SAMPLES,
    CanDecoder,
    CanLayout,
    DecodeError,
    DeviceInfo,
    Health,
    Output,
    Request,
    SampleBlock,
    SerialDecoder,
    VectorFlags,
    VectorFrame,
    encode_can,
    encode_serial,
)

FRAMES = {
    "device_info": DeviceInfo(0x12345678, 100_000, 1_000_000, 1, 1, 77),
    "samples_1": SampleBlock(9, (-5,), 1, 1234),
    "samples_32": SampleBlock(0xFFFFFFF0, tuple(range(-16, 16)), 3),
    "samples_densest": SampleBlock(1, tuple(range(MAX_SERIAL_SAMPLES)), 1, 0),
    "output": Output(1, 2, -9_806_650_000, 1e-7, 0.01, 2),
    "health": Health(2, 10, 1, 1, 0, 0, 0, 0),
    "request": Request(),
    # 1.2: the sensor variants (type 0x40 | type, sensor id in header byte 3) and the Vector
    "samples_sensor3": SampleBlock(9, (-5, 6), 1, 1234, 3),
    "output_sensor7": Output(1, 2, -9_806_650_000, 1e-7, 0.01, 2, 7),
    "health_sensor255": Health(2, 10, 1, 1, 0, 0, 0, 0, 5, 255),
    "vector": VectorFrame(
        1,
        2,
        (3, -4, 9_806_650_000),
        (1e-7, 2e-7, 3e-7),
        (100, -200, 300),
        1e-6,
        0b1111,
        0,
        2,
        VectorFlags.PARITY_FAULT | VectorFlags.ISOLATED,
    ),
}
TRAILER = SampleBlock(123, (4, 5, 6))


@pytest.mark.parametrize("name", FRAMES)
def test_serial_single_bit_flips(name):
    raw = encode_serial(FRAMES[name])
    trailer = encode_serial(TRAILER)
    for bit in range(len(raw) * 8):
        flipped = bytearray(raw)
        flipped[bit // 8] ^= 1 << (bit % 8)
        decoder = SerialDecoder()
        items = list(decoder.feed(bytes(flipped) + trailer)) + list(decoder.flush())
        frames = [x for x in items if not isinstance(x, DecodeError)]
        assert frames == [TRAILER], (name, bit)  # flipped frame rejected, next one kept
        s = decoder.stats
        assert s.bad_crc + s.bad_header + s.bad_length + s.truncated + s.bytes_skipped > 0


def can_cases():
    for name, frame in FRAMES.items():
        if name == "samples_densest" or name == "vector":  # the Vector block: test_protocol_sensors
            continue
        yield name, frame, False
        if isinstance(frame, SampleBlock):
            yield name + "_fd", frame, True


@pytest.mark.parametrize(("name", "frame", "fd"), list(can_cases()), ids=lambda x: str(x))
def test_can_single_bit_flips_in_payload_and_id(name, frame, fd):
    layout = CanLayout()
    messages = encode_can(frame, 3, layout, fd)
    clean = CanDecoder(layout)
    expected = [x for m in messages for x in clean.feed(m)]
    assert expected and not any(isinstance(x, DecodeError) for x in expected)
    for victim in range(len(messages)):
        m = messages[victim]
        flips = [("data", b) for b in range(len(m.data) * 8)] + [("id", b) for b in range(11)]
        for where, bit in flips:
            data, can_id = bytearray(m.data), m.arbitration_id
            if where == "data":
                data[bit // 8] ^= 1 << (bit % 8)
            else:
                can_id ^= 1 << bit
            decoder = CanDecoder(layout)
            got = []
            for k, msg in enumerate(messages):
                if k == victim:
                    got += decoder.feed_frame(can_id, bytes(data))
                else:
                    got += decoder.feed(msg)
            frames = [x for x in got if not isinstance(x, DecodeError)]
            # the corrupted message never yields data: a multi-part frame is dropped,
            # a sample message is lost (the other sample messages still arrive)
            if isinstance(frame, SampleBlock):
                assert frames == expected[:victim] + expected[victim + 1 :], (where, bit)
            else:
                assert frames == [], (name, where, bit)
            s = decoder.stats
            assert s.bad_crc + s.bad_length + s.foreign_ids == 1, (where, bit)
