"""accel_rt.dbc against our codec, signal for signal, in both directions (cantools)."""

import math
import random

import cantools
import pytest

from firmware_protocol import (
    CAN_FD_SAMPLES,
    CAN_MESSAGES,
    DBC_PATH,
    DEFAULT_VECTOR_BASE_ID,
    VECTOR_MESSAGES,
    CanDecoder,
    CanLayout,
    DeviceInfo,
    Health,
    Output,
    Request,
    SampleBlock,
    build_dbc,
    e2e_crc,
    encode_can,
)

DB = cantools.database.load_file(DBC_PATH)
F32 = __import__("struct").Struct("<f")


def f32(x):
    return F32.unpack(F32.pack(x))[0]


def expected_signals(frame, index=0):
    """Physical signal values per message name, written out from SPEC.md (not the codec)."""
    if isinstance(frame, Output):
        return {
            "ART_OutputAccel": {"Acceleration": frame.acceleration_nms2 * 1e-9,
                                "WarmingUp": frame.flags & 1, "Tracking": frame.flags >> 1 & 1,
                                "GapDegraded": frame.flags >> 2 & 1, "Fault": frame.flags >> 3 & 1},
            "ART_OutputQuality": {"Sigma": f32(frame.sigma),
                                  "OutputSequence": frame.sequence & 0xFFFF,
                                  "ModelMismatch": frame.flags >> 4 & 1},
            "ART_OutputSwing": {"Amplitude": f32(frame.amplitude),
                                "SampleIndex": frame.sample_index & 0xFFFF},
        }  # fmt: skip
    if isinstance(frame, DeviceInfo):
        return {
            "ART_InfoIdentity": {"Boot": frame.flags & 1, "Reply": frame.flags >> 1 & 1,
                                 "ProtocolMajor": frame.protocol_major,
                                 "ProtocolMinor": frame.protocol_minor,
                                 "DeviceSerial": frame.device_serial},
            "ART_InfoTiming": {"SampleFormat": frame.sample_format,
                               "SampleInterval": frame.sample_interval_ns,
                               "NextSampleIndex": frame.next_sample_index & 0xFFFF},
            "ART_InfoScale": {"AngleLsb": frame.angle_lsb_frad * 1e-15},
        }  # fmt: skip
    if isinstance(frame, Health):
        model = frame.windows_mismatch is not None
        out = {
            "ART_HealthLink": {"State": frame.state, "FramesOk": frame.frames_ok & 0xFFFF,
                               "CrcFailures": frame.crc_failures & 0xFFFF,
                               "Resyncs": frame.resyncs & 0xFFFF},
            "ART_HealthSamples": {"Gaps": frame.gaps & 0xFFFF,
                                  "SamplesLost": frame.samples_lost & 0xFFFF,
                                  "Duplicates": frame.duplicates & 0xFF,
                                  "Resets": frame.resets & 0xFF, "ModelPart": int(model)},
        }  # fmt: skip
        if model:  # since 1.1: the announced third part
            out["ART_HealthModel"] = {"WindowsMismatch": frame.windows_mismatch}
        return out
    if isinstance(frame, Request):
        return {"ART_Request": {"Command": frame.command}}
    raise TypeError(frame)


def status_signals(block):
    return {"Valid": block.status & 1, "Saturated": block.status >> 1 & 1,
            "SensorFault": block.status >> 2 & 1}  # fmt: skip


def assert_signals(decoded, expected, name):
    for sig, value in expected.items():
        got = decoded[sig]
        assert math.isclose(got, value, rel_tol=1e-12, abs_tol=0), (name, sig, got, value)


def random_frames(rng):
    for _ in range(40):
        yield Output(rng.getrandbits(32), rng.getrandbits(32),
                     rng.randrange(-(2**47), 2**47), rng.uniform(0, 1), rng.uniform(0, 3),
                     rng.getrandbits(5))  # fmt: skip
        yield DeviceInfo(rng.getrandbits(32), rng.randrange(1, 2**32), rng.randrange(1, 2**32),
                         rng.getrandbits(4), rng.getrandbits(2), rng.getrandbits(32),
                         rng.getrandbits(8), rng.getrandbits(8))  # fmt: skip
        yield Health(rng.getrandbits(4), *(rng.getrandbits(32) for _ in range(7)),
                     rng.choice([None, rng.getrandbits(32)]))  # fmt: skip
        yield Request(rng.getrandbits(8))


def test_dbc_describes_every_message_with_the_right_frame_format():
    assert {m.name for m in DB.messages} == {s.name for s in CAN_MESSAGES + VECTOR_MESSAGES}
    for spec in CAN_MESSAGES + VECTOR_MESSAGES:
        msg = DB.get_message_by_name(spec.name)
        base = 0x100 if spec in CAN_MESSAGES else DEFAULT_VECTOR_BASE_ID  # 1.2: 0x1F0
        assert msg.frame_id == base + spec.offset
        assert msg.length == spec.length and msg.is_fd == spec.is_fd
        assert {s.name for s in msg.signals} == {s.name for s in spec.signals}
        for sig in spec.signals:
            dbc_sig = msg.get_signal_by_name(sig.name)
            assert (dbc_sig.start, dbc_sig.length, dbc_sig.is_signed, dbc_sig.is_float) == (
                sig.start,
                sig.length,
                sig.signed,
                sig.is_float,
            )
            assert dbc_sig.scale == sig.scale and (dbc_sig.unit or "") == sig.unit


def test_extended_layout_dbc():
    db = cantools.database.load_string(build_dbc(CanLayout(0x18FF0000, True)), "dbc")
    msg = db.get_message_by_name("ART_SamplesFd")
    assert msg.is_extended_frame and msg.is_fd and msg.frame_id == 0x18FF0001


def test_our_encoder_then_cantools_decode_every_signal():
    rng = random.Random(1)
    checked = expected_messages = 0
    for frame in random_frames(rng):
        expected = expected_signals(frame)
        expected_messages += len(expected)
        for can_frame in encode_can(frame, rng.getrandbits(4)):
            msg = DB.get_message_by_frame_id(can_frame.arbitration_id)
            decoded = msg.decode(can_frame.data, decode_choices=False)
            assert_signals(decoded, expected[msg.name], msg.name)
            assert decoded["E2E_CRC"] == can_frame.data[0]
            checked += 1
    assert checked == expected_messages
    assert 40 * (3 + 3 + 2 + 1) < checked <= 40 * (3 + 3 + 3 + 1)  # some Health with 0x0B


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_our_sample_encoder_then_cantools_decode(fd):
    rng = random.Random(2)
    for _ in range(30):
        angles = tuple(rng.randrange(-(2**31), 2**31) for _ in range(rng.randrange(1, 40)))
        block = SampleBlock(rng.getrandbits(32), angles, rng.getrandbits(3))
        frames = encode_can(block, 0, fd=fd)
        per = CAN_FD_SAMPLES if fd else 1
        for k, can_frame in enumerate(frames):
            msg = DB.get_message_by_frame_id(can_frame.arbitration_id)
            assert msg.is_fd == fd
            decoded = msg.decode(can_frame.data, decode_choices=False, scaling=False)
            chunk = angles[k * per : (k + 1) * per]
            assert decoded["FirstSampleIndex"] == (block.first_index + k * per) & 0xFFFF
            assert decoded["E2E_Counter"] == k & 0x0F
            for name, value in status_signals(block).items():
                assert decoded[name] == value
            if fd:
                assert decoded["SampleCount"] == len(chunk)
            for j, angle in enumerate(chunk):
                assert decoded[f"Angle{j}"] == angle
            scaled = msg.decode(can_frame.data, decode_choices=False)
            assert math.isclose(scaled["Angle0"], chunk[0] * 1e-9, rel_tol=1e-12)


def cantools_encode(name, signals, counter):
    """Encode with cantools (CRC placeholder 0), then compute the E2E CRC over its bytes."""
    msg = DB.get_message_by_name(name)
    values = {s.name: 0 for s in msg.signals}
    values.update(signals)
    values["E2E_Counter"] = counter
    data = bytearray(msg.encode(values, scaling=True, strict=True))
    offset = msg.frame_id - 0x100
    data[0] = e2e_crc(offset, data)
    return msg.frame_id, bytes(data)


def test_cantools_encode_then_our_decoder():
    rng = random.Random(3)
    for frame in random_frames(rng):
        # integer-valued physical signals with a scale must round-trip exactly
        if isinstance(frame, DeviceInfo):
            frame = DeviceInfo(**{**{f: getattr(frame, f) for f in frame.__slots__},
                                  "angle_lsb_frad": rng.randrange(1, 2**20),
                                  "protocol_major": 1})  # fmt: skip
        if isinstance(frame, Output):
            frame = Output(frame.sequence, frame.sample_index, rng.randrange(-(2**40), 2**40),
                           frame.sigma, frame.amplitude, frame.flags)  # fmt: skip
        counter = rng.getrandbits(4)
        decoder = CanDecoder()
        items = []
        for name, signals in expected_signals(frame).items():
            can_id, data = cantools_encode(name, signals, counter)
            items += list(decoder.feed_frame(can_id, data))
        assert len(items) == 1, items
        got = items[0]
        assert type(got) is type(frame)
        assert got == can_view(frame)


def can_view(frame):
    """What a CAN receiver gets back: indices and counters at their CAN width, float32."""
    if isinstance(frame, Output):
        return Output(frame.sequence & 0xFFFF, frame.sample_index & 0xFFFF,
                      frame.acceleration_nms2, f32(frame.sigma), f32(frame.amplitude),
                      frame.flags)  # fmt: skip
    if isinstance(frame, DeviceInfo):
        fields = {f: getattr(frame, f) for f in frame.__slots__}
        return DeviceInfo(**{**fields, "next_sample_index": frame.next_sample_index & 0xFFFF})
    if isinstance(frame, Health):
        return Health(frame.state, *(getattr(frame, f) & 0xFFFF for f in
                      ("frames_ok", "crc_failures", "resyncs", "gaps", "samples_lost")),
                      frame.duplicates & 0xFF, frame.resets & 0xFF,
                      frame.windows_mismatch)  # fmt: skip
    return frame


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_cantools_encode_samples_then_our_decoder(fd):
    rng = random.Random(4)
    decoder = CanDecoder()
    name = "ART_SamplesFd" if fd else "ART_Samples"
    for counter in range(40):
        n = rng.randrange(1, CAN_FD_SAMPLES + 1) if fd else 1
        angles = [rng.randrange(-(2**31), 2**31) for _ in range(n)]
        status = rng.getrandbits(3)
        signals = {"FirstSampleIndex": rng.getrandbits(16), "Valid": status & 1,
                   "Saturated": status >> 1 & 1, "SensorFault": status >> 2 & 1}  # fmt: skip
        msg = DB.get_message_by_name(name)
        values = {s.name: 0 for s in msg.signals}
        values.update(signals, E2E_Counter=counter & 0x0F)
        values.update({f"Angle{j}": a for j, a in enumerate(angles)})
        if fd:
            values["SampleCount"] = n
        data = bytearray(msg.encode(values, scaling=False, strict=True))
        data[0] = e2e_crc(msg.frame_id - 0x100, data)
        (block,) = decoder.feed_frame(msg.frame_id, bytes(data))
        assert block == SampleBlock(signals["FirstSampleIndex"], tuple(angles), status)
    assert decoder.stats.counter_jumps == 0 and decoder.stats.bad_crc == 0
