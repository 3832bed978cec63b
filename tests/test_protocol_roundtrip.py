"""Property round trips over every field's full range (hypothesis, derandomized)."""

import struct

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_protocol import (
    CAN_FD_SAMPLES,
    MAX_SERIAL_SAMPLES,
    CanDecoder,
    CanEncoder,
    CanLayout,
    DeviceInfo,
    Health,
    Output,
    Request,
    SampleBlock,
    SerialDecoder,
    encode_serial,
)

SETTINGS = settings(max_examples=150, derandomize=True, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
u8, u16, u32 = (st.integers(0, 2**b - 1) for b in (8, 16, 32))
i32 = st.integers(-(2**31), 2**31 - 1)
f32 = st.floats(width=32, allow_nan=False)

serial_samples = st.builds(
    SampleBlock, u32, st.lists(i32, min_size=1, max_size=MAX_SERIAL_SAMPLES).map(tuple),
    st.integers(0, 7), st.none() | u32,
)  # fmt: skip
# protocol major 1 only: a DeviceInfo of another major is dropped (SPEC §8, tested apart)
device_info = st.builds(DeviceInfo, u32, st.integers(1, 2**32 - 1), st.integers(1, 2**32 - 1),
                        u8, u8, u32, st.just(1), u8)  # fmt: skip
output = st.builds(Output, u32, u32, st.integers(-(2**63), 2**63 - 1), f32, f32,
                   st.integers(0, 15))  # fmt: skip
health = st.builds(Health, st.integers(0, 15), u32, u32, u32, u32, u32, u32, u32)
request = st.builds(Request, u8)
any_frame = serial_samples | device_info | output | health | request


def same(a, b):
    # -0.0 == 0.0 and equal floats compare equal; compare float bits to be strict
    if isinstance(a, Output):
        bits = lambda x: struct.pack("<f", x)  # noqa: E731
        return (a.sequence, a.sample_index, a.acceleration_nms2, bits(a.sigma),
                bits(a.amplitude), a.flags) == (b.sequence, b.sample_index,
                b.acceleration_nms2, bits(b.sigma), bits(b.amplitude), b.flags)  # fmt: skip
    return a == b


@SETTINGS
@given(st.lists(any_frame, min_size=1, max_size=8), st.integers(1, 600))
def test_serial_round_trip(frames, chunk):
    data = b"".join(encode_serial(f) for f in frames)
    decoder = SerialDecoder()
    got = []
    for k in range(0, len(data), chunk):
        got += decoder.feed(data[k : k + chunk])
    assert len(got) == len(frames) and all(map(same, got, frames))
    assert decoder.stats.bytes_discarded == 0


def can_view(frame):
    if isinstance(frame, Output):
        return Output(frame.sequence & 0xFFFF, frame.sample_index & 0xFFFF,
                      frame.acceleration_nms2, frame.sigma, frame.amplitude,
                      frame.flags)  # fmt: skip
    if isinstance(frame, DeviceInfo):
        return DeviceInfo(frame.device_serial, frame.sample_interval_ns, frame.angle_lsb_frad,
                          frame.sample_format, frame.flags & 3, frame.next_sample_index & 0xFFFF,
                          frame.protocol_major, frame.protocol_minor)  # fmt: skip
    if isinstance(frame, Health):
        return Health(frame.state, frame.frames_ok & 0xFFFF, frame.crc_failures & 0xFFFF,
                      frame.resyncs & 0xFFFF, frame.gaps & 0xFFFF, frame.samples_lost & 0xFFFF,
                      frame.duplicates & 0xFF, frame.resets & 0xFF)  # fmt: skip
    return frame


can_output = st.builds(Output, u32, u32, st.integers(-(2**47), 2**47 - 1), f32, f32,
                       st.integers(0, 15))  # fmt: skip
can_info = st.builds(DeviceInfo, u32, st.integers(1, 2**32 - 1), st.integers(1, 2**32 - 1),
                     st.integers(0, 15), st.integers(0, 3), u32, st.just(1), u8)  # fmt: skip
can_samples = st.builds(SampleBlock, u32, st.lists(i32, min_size=1, max_size=40).map(tuple),
                        st.integers(0, 7))  # fmt: skip


@SETTINGS
@given(st.lists(can_output | can_info | health | request | can_samples, min_size=1, max_size=6),
       st.booleans(), st.integers(0, 0x700), st.booleans())  # fmt: skip
def test_can_round_trip(frames, fd, base_id, extended):
    layout = CanLayout(base_id, extended)
    encoder, decoder = CanEncoder(layout, fd), CanDecoder(layout)
    for frame in frames:
        messages = encoder.encode(frame)
        assert all(len(m.data) == (64 if m.is_fd else 8) for m in messages)
        got = [x for m in messages for x in decoder.feed(m)]
        if isinstance(frame, SampleBlock):
            per = CAN_FD_SAMPLES if fd else 1
            assert [(b.first_index, b.angles, b.status) for b in got] == [
                ((frame.first_index + k) & 0xFFFF, frame.angles[k : k + per], frame.status)
                for k in range(0, frame.count, per)
            ]
        else:
            assert len(got) == 1 and same(got[0], can_view(frame))
    s = decoder.stats
    assert s.counter_jumps == s.counter_repeats == s.bad_crc == s.incomplete == 0
