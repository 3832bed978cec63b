"""CAN decoder: foreign ids, E2E failures, counter jumps, incomplete frames, can.Message."""

import random

import can
import pytest

from firmware_protocol import (
    CanDecoder,
    CanEncoder,
    CanFrame,
    CanLayout,
    CrcError,
    DecodeError,
    ErrorPolicy,
    ErrorReason,
    Health,
    Output,
    SampleBlock,
    encode_can,
    from_can_message,
    to_can_message,
)


def test_message_conversion_round_trip():
    for frame in encode_can(SampleBlock(1, tuple(range(20))), fd=True) + encode_can(
        Output(1, 2, 3, 0.5, 0.5, 1), layout=CanLayout(0x1ABC0000, True)
    ):
        msg = to_can_message(frame)
        assert isinstance(msg, can.Message) and msg.is_fd == frame.is_fd
        assert msg.is_extended_id == frame.is_extended_id and msg.dlc == len(frame.data)
        assert from_can_message(msg) == frame


def test_layout_limits():
    with pytest.raises(ValueError):
        encode_can(Output(1, 2, 3, 0.5, 0.5), layout=CanLayout(0x7F8))
    assert CanLayout(0x7F0).spec_for(0x7FA).name == "ART_Request"
    assert CanLayout().spec_for(0x105, is_extended_id=True) is None


def test_mixed_bus_with_injected_faults_counts_exactly():
    rng = random.Random(5)
    layout = CanLayout(0x200)
    encoder = CanEncoder(layout, fd=True)
    bus, expected_frames = [], []
    injected = dict(foreign=0, crc=0, length=0, dropped_samples=0, dropped_parts=0)
    index = 0
    for step in range(400):
        if rng.random() < 0.6:
            block = SampleBlock(index & 0xFFFF, tuple(rng.randrange(-(2**31), 2**31)
                                for _ in range(rng.randrange(1, 15))), 1)  # fmt: skip
            index += block.count
            msgs = encoder.encode(block)
        else:
            frame = Output(step, index, rng.randrange(-(2**47), 2**47), 0.5, 0.25, 2)
            block = Health(2, step, 0, 0, 0, 0, 0, 0) if step % 10 == 0 else frame
            msgs = encoder.encode(block)
        fault = rng.random()
        victim = rng.randrange(len(msgs))
        if fault < 0.05:  # E2E CRC failure
            m = msgs[victim]
            data = bytearray(m.data)
            data[rng.randrange(1, len(data))] ^= 1 << rng.randrange(8)
            msgs[victim] = m._replace(data=bytes(data))
            injected["crc"] += 1
        elif fault < 0.08:  # wrong length
            msgs[victim] = msgs[victim]._replace(data=msgs[victim].data[:-1])
            injected["length"] += 1
        elif fault < 0.11:  # message lost on the bus
            del msgs[victim]
            injected["dropped_samples" if isinstance(block, SampleBlock) else "dropped_parts"] += 1
        else:
            fault = None
        if fault is None:
            expected_frames.append(block)
        bus += msgs
        if rng.random() < 0.2:
            bus.append(CanFrame(rng.choice((0x7FF, 0x1FF, 0x210)), b"\x00" * 8))
            injected["foreign"] += 1
    decoder = CanDecoder(layout)
    got = [x for m in bus for x in decoder.feed(m)]
    frames = [x for x in got if not isinstance(x, DecodeError)]
    s = decoder.stats
    assert s.foreign_ids == injected["foreign"]
    assert s.bad_crc == injected["crc"]
    assert s.bad_length == injected["length"]
    # every damaged multi-part frame is dropped whole, every intact one is delivered
    assert [f for f in frames if not isinstance(f, SampleBlock)] == [
        f for f in expected_frames if not isinstance(f, SampleBlock)
    ]
    assert s.counter_repeats == 0
    assert s.counter_jumps >= 1
    events = [x for x in got if isinstance(x, DecodeError)]
    assert sum(e.reason is ErrorReason.BAD_CRC for e in events) == injected["crc"]


def test_counter_jump_and_repeat():
    encoder = CanEncoder()
    msgs = [m for k in range(6) for m in encoder.encode(SampleBlock(k, (k,)))]
    decoder = CanDecoder()
    got = [x for m in msgs[:2] + msgs[4:] + msgs[5:] for x in decoder.feed(m)]
    assert decoder.stats.counter_jumps == 1 and decoder.stats.counter_repeats == 1
    jump = [x for x in got if isinstance(x, DecodeError)]
    assert jump[0].reason is ErrorReason.COUNTER_JUMP and "2 lost" in jump[0].detail


def test_incomplete_multipart_frame():
    encoder = CanEncoder()
    first = encoder.encode(Output(1, 1, 1, 1.0, 1.0))
    second = encoder.encode(Output(2, 2, 2, 2.0, 2.0))
    decoder = CanDecoder()
    got = [x for m in first[:2] + second for x in decoder.feed(m)]
    assert got[-1] == Output(2, 2, 2, 2.0, 2.0)
    assert decoder.stats.incomplete == 1
    assert any(isinstance(x, DecodeError) and x.reason is ErrorReason.INCOMPLETE for x in got)


def test_raise_policy_and_remote_frames():
    msg = encode_can(SampleBlock(1, (1,)))[0]
    bad = msg._replace(data=bytes([msg.data[0] ^ 1]) + msg.data[1:])
    decoder = CanDecoder(policy=ErrorPolicy.RAISE)
    with pytest.raises(CrcError):
        list(decoder.feed(bad))
    assert list(decoder.feed(msg)) == [SampleBlock(1, (1,))]
    remote = can.Message(arbitration_id=msg.arbitration_id, is_remote_frame=True, dlc=8,
                         is_extended_id=False)  # fmt: skip
    assert list(decoder.feed(remote)) == [] and decoder.stats.foreign_ids == 1


@pytest.mark.parametrize("count", [0, 15, 255])
def test_fd_sample_count_out_of_range(count):
    """SPEC §4/§7: SampleCount must be 1..14, otherwise the message is dropped (bad_length)."""
    msg = encode_can(SampleBlock(1, (1, 2)), fd=True)[0]
    data = bytearray(msg.data)
    data[4] = count
    from firmware_protocol import e2e_crc

    data[0] = e2e_crc(1, data)
    decoder = CanDecoder()
    assert [x.reason for x in decoder.feed(msg._replace(data=bytes(data)))] == [
        ErrorReason.BAD_LENGTH
    ]
    assert decoder.stats.bad_length == 1 and decoder.stats.frames_ok == 0


def test_boot_device_info_restarts_the_sensor_counters():
    """SPEC §4: the device's E2E counters restart at 0 after reset; the receiver does not
    evaluate the first message after a DeviceInfo with BOOT."""
    from firmware_protocol import DeviceInfo, InfoFlags

    decoder = CanDecoder()
    before = CanEncoder()
    for k in range(5):
        decoder.feed(before.encode(SampleBlock(k, (k,)))[0])
    before.encode(DeviceInfo(1))  # its counter is 0 … 4 messages of history on 0x05-0x07
    for m in before.encode(DeviceInfo(1)) + before.encode(DeviceInfo(1)):
        decoder.feed(m)
    after = CanEncoder()  # rebooted: every counter 0 again
    items = [x for m in after.encode(DeviceInfo(1, flags=InfoFlags.BOOT)) for x in decoder.feed(m)]
    items += decoder.feed(after.encode(SampleBlock(0, (7,)))[0])
    assert items == [DeviceInfo(1, flags=InfoFlags.BOOT), SampleBlock(0, (7,))]
    assert decoder.stats.counter_jumps == decoder.stats.counter_repeats == 0
    # without BOOT the same restart is a counter jump
    assert decoder.feed(after.encode(SampleBlock(1, (8,)))[0]) == [SampleBlock(1, (8,))]
    assert len(decoder.feed(CanEncoder().encode(SampleBlock(0, (9,)))[0])) == 2


def test_unknown_protocol_major_is_dropped_and_counted():
    """SPEC §8: a DeviceInfo of an unknown major version is reported, counted, not used."""
    from firmware_protocol import DeviceInfo, VersionError

    decoder = CanDecoder()
    got = [x for m in encode_can(DeviceInfo(1, protocol_major=2), 3) for x in decoder.feed(m)]
    assert [x.reason for x in got] == [ErrorReason.UNSUPPORTED_VERSION]
    assert decoder.stats.unsupported_version == 1 and decoder.stats.frames_ok == 0
    newer_minor = DeviceInfo(1, protocol_minor=7)
    assert [x for m in encode_can(newer_minor, 4) for x in decoder.feed(m)] == [newer_minor]
    strict = CanDecoder(policy=ErrorPolicy.RAISE)
    msgs = encode_can(DeviceInfo(1, protocol_major=0))
    strict.feed(msgs[0])
    strict.feed(msgs[1])
    with pytest.raises(VersionError):
        strict.feed(msgs[2])


def test_zero_interval_device_info_is_dropped_not_raised():
    from firmware_protocol import DeviceInfo, e2e_crc

    msgs = encode_can(DeviceInfo(1))
    timing = bytearray(msgs[1].data)
    timing[2:6] = bytes(4)  # SampleInterval 0
    timing[0] = e2e_crc(6, timing)
    msgs[1] = msgs[1]._replace(data=bytes(timing))
    decoder = CanDecoder()
    got = [x for m in msgs for x in decoder.feed(m)]
    assert [x.reason for x in got] == [ErrorReason.BAD_LENGTH] and decoder.stats.bad_length == 1


def test_acceleration_outside_int48_saturates_with_fault():
    """SPEC §4: an absurd estimate never makes the host's encoder fail."""
    from firmware_protocol import OutputFlags

    for accel, sent in ((2**47, 2**47 - 1), (2**63 - 1, 2**47 - 1), (-(2**47) - 1, -(2**47))):
        msgs = encode_can(Output(1, 2, accel, 0.5, 0.25, OutputFlags.TRACKING))
        decoder = CanDecoder()
        (out,) = [x for m in msgs for x in decoder.feed(m)]
        assert out.acceleration_nms2 == sent
        assert out.flags == OutputFlags.TRACKING | OutputFlags.FAULT
    msgs = encode_can(Output(1, 2, 2**47 - 1, 0.5, 0.25, OutputFlags.TRACKING))
    decoder = CanDecoder()
    (out,) = [x for m in msgs for x in decoder.feed(m)]
    assert out.flags == OutputFlags.TRACKING


def test_raise_on_counter_jump_keeps_the_frame():
    from firmware_protocol import CounterError

    encoder = CanEncoder()
    msgs = [encoder.encode(SampleBlock(k, (k,)))[0] for k in range(3)]
    decoder = CanDecoder(policy=ErrorPolicy.RAISE)
    decoder.feed(msgs[0])
    with pytest.raises(CounterError) as info:
        decoder.feed(msgs[2])
    assert info.value.frames == (SampleBlock(2, (2,)),)
