"""Protocol 1.2 (issue 16, items 2 and 4): several sensors on one link and the Vector frame.

Serial: a frame of sensor k != 0 has type 0x40 | type and k in header byte 3; sensor 0 keeps
the 1.1 bytes; a 1.1 receiver (the 1.1 package itself, from git) reads sensor 0 and skips the
rest. CAN: one id block per sensor (overlap rules checked against a brute-force set
intersection), the Vector block with DataIDs 0x20 + offset. The Vector's wire values against
the covariance they encode, and both transports and the DBC both ways (cantools).
"""

from __future__ import annotations

import itertools
import math
import random
import struct

import cantools
import numpy as np
import pytest

from firmware_protocol import (
    DBC_PATH,
    DEFAULT_VECTOR_BASE_ID,
    DEFAULT_VECTOR_LAYOUT,
    VECTOR_MESSAGES,
    CanDecoder,
    CanLayout,
    CanVectorDecoder,
    DecodeError,
    DeviceInfo,
    ErrorReason,
    Health,
    InfoFlags,
    Output,
    OutputFlags,
    Request,
    SampleBlock,
    SerialDecoder,
    VectorFlags,
    VectorFrame,
    can_id_blocks_overlap,
    check_can_id_blocks,
    crc16_ccitt_false,
    crc32c,
    e2e_crc,
    encode_can,
    encode_serial,
    frame_sensor,
    sensor_base_id,
)
from firmware_protocol.vectors import frame_from_vector, load_vectors_of

F32 = struct.Struct("<f")
V11 = load_vectors_of("1.1")


def f32(x):
    return F32.unpack(F32.pack(x))[0]


def vector(seed=0, **kw):
    rng = random.Random(seed)
    fields = dict(
        sequence=rng.getrandbits(32), sample_index=rng.getrandbits(32),
        acceleration_nms2=tuple(rng.randrange(-(2**47), 2**47) for _ in range(3)),
        sigma=tuple(f32(rng.uniform(1e-9, 1e-3)) for _ in range(3)),
        correlation=tuple(rng.randrange(-32767, 32768) for _ in range(3)),
        parity_norm=f32(rng.uniform(0, 1e-5)), sensor_mask=rng.getrandbits(16),
        reference_sensor=rng.getrandbits(8), isolated_sensor=None, flags=rng.getrandbits(4),
    )  # fmt: skip
    if rng.random() < 0.5:
        fields["isolated_sensor"] = rng.randrange(16)
        fields["flags"] |= VectorFlags.ISOLATED
    fields.update(kw)
    return VectorFrame(**fields)


def random_sensor_frame(rng, sensor):
    kind = rng.randrange(5)
    if kind == 0:
        n = rng.randrange(1, 40)
        return SampleBlock(rng.getrandbits(32), tuple(rng.randrange(-(2**31), 2**31)
                           for _ in range(n)), rng.getrandbits(3),
                           rng.choice([None, rng.getrandbits(32)]), sensor)  # fmt: skip
    if kind == 1:
        return Output(rng.getrandbits(32), rng.getrandbits(32), rng.randrange(-(2**63), 2**63),
                      f32(rng.random()), f32(rng.random()), rng.getrandbits(5), sensor)  # fmt: skip
    if kind == 2:
        return Health(rng.getrandbits(4), *(rng.getrandbits(32) for _ in range(7)),
                      rng.choice([None, rng.getrandbits(32)]), sensor)  # fmt: skip
    if kind == 3:
        return DeviceInfo(rng.getrandbits(32), rng.randrange(1, 2**32), rng.randrange(1, 2**32),
                          1, rng.getrandbits(2), rng.getrandbits(32), sensor=sensor)  # fmt: skip
    return Request(1, sensor)


# ---------------------------------------------------------------------------------------
# serial: the sensor byte


def test_sensor_frames_carry_the_id_in_header_byte_3_under_both_crcs():
    frame = SampleBlock(42, (1000, -1000, 2_000_000_000), 4, 0xFFFFFFFF, 3)
    raw = encode_serial(frame)
    plain = encode_serial(SampleBlock(42, (1000, -1000, 2_000_000_000), 4, 0xFFFFFFFF))
    assert raw[2] == 0x42 and raw[3] == 3 and plain[2] == 0x02 and plain[3] == 0
    assert raw[4:6] == plain[4:6] and raw[8:-4] == plain[8:-4]  # same length and payload
    assert int.from_bytes(raw[6:8], "little") == crc16_ccitt_false(raw[:6]) == 0xAFDB
    assert int.from_bytes(raw[-4:], "little") == crc32c(raw[:-4]) == 0x032892CF  # SPEC §9
    assert frame_sensor(raw) == 3 and frame_sensor(plain) == 0


@pytest.mark.parametrize("vector", V11["serial"], ids=lambda v: v["name"])
def test_every_1_1_serial_vector_is_a_sensor_0_frame_both_ways(vector):
    frame = frame_from_vector(vector)  # 1.1 fields: no sensor key
    assert frame.sensor == 0
    assert encode_serial(frame).hex() == vector["hex"]
    decoder = SerialDecoder()
    assert list(decoder.feed(bytes.fromhex(vector["hex"]))) == [frame]
    assert decoder.stats.frames_ok == 1


@pytest.mark.parametrize("vector", V11["can"], ids=lambda v: v["name"])
def test_every_1_1_can_vector_both_ways(vector):
    layout = CanLayout(vector["base_id"], vector["extended_id"])
    frames = encode_can(frame_from_vector(vector), vector["counter"], layout, vector["fd"])
    assert [(f.arbitration_id, f.data.hex()) for f in frames] == [
        (f["id"], f["data"]) for f in vector["frames"]
    ]
    decoder = CanDecoder(layout)
    got = [i for f in frames for i in decoder.feed(f)]
    assert got == [frame_from_vector({"kind": vector["kind"], "fields": d})
                   for d in vector["decoded"]]  # fmt: skip
    assert all(i.sensor == 0 for i in got)


def test_variant_with_sensor_0_and_plain_type_with_a_stray_byte_are_sensor_0():
    """§3.4: 0x41-0x45 with byte 3 = 0 is sensor 0; on a plain type byte 3 is reserved."""
    out = Output(1, 2, 3, 0.5, 0.25, 2)
    payload = encode_serial(out)[8:-4]

    def frame(ftype, byte3):
        head = bytes([0xA5, 0x5A, ftype, byte3]) + len(payload).to_bytes(2, "little")
        head += crc16_ccitt_false(head).to_bytes(2, "little")
        return head + payload + crc32c(head + payload).to_bytes(4, "little")

    decoder = SerialDecoder()
    assert list(decoder.feed(frame(0x43, 0) + frame(0x03, 9) + frame(0x43, 9))) == [
        out,
        out,
        Output(1, 2, 3, 0.5, 0.25, 2, sensor=9),
    ]


@pytest.mark.parametrize("chunk", [1, 7, 4096])
def test_interleaved_sensors_come_out_in_order_with_their_ids(chunk):
    rng = random.Random(chunk)
    frames = [random_sensor_frame(rng, rng.choice((0, 1, 2, 3, 200, 255))) for _ in range(300)]
    frames += [vector(k) for k in range(5)]
    rng.shuffle(frames)
    data = b"".join(encode_serial(f) for f in frames)
    decoder = SerialDecoder()
    got = []
    for k in range(0, len(data), chunk):
        got += decoder.feed(data[k : k + chunk])
    assert got == frames
    assert decoder.stats.bytes_discarded == 0 and decoder.stats.unknown_type == 0


def test_replay_bulk_decoder_gives_the_live_decoders_frames_on_a_multi_sensor_link():
    """accel_rt's bulk serial path (its fast path knows only type 0x02) hands the sensor
    variants to the live decoder: the same frames, sensors included."""
    from accel_rt.replay.decode import SerialBulkDecoder

    rng = random.Random(5)
    frames = [random_sensor_frame(rng, rng.choice((0, 0, 1, 2))) for _ in range(200)]
    frames.append(vector(1))
    data = b"".join(encode_serial(f) for f in frames)
    items = [item for _, item in SerialBulkDecoder().decode(data, np.array([len(data)]))]
    got = [SampleBlock(i.first_index, tuple(int(a) for a in i.angles), i.status,
                       i.device_time_us, i.sensor) if type(i) is SampleBlock else i
           for i in items]  # fmt: skip
    assert got == frames


# ---------------------------------------------------------------------------------------
# a 1.1 receiver reading a 1.2 link

#: The last 1.1 commit: its firmware_protocol is the 1.1 receiver of the test below.
PROTOCOL_1_1_COMMIT = "fec6bb9"


@pytest.fixture(scope="module")
def protocol_1_1(tmp_path_factory):
    """The 1.1 package itself (from git, imported under another name), or skip."""
    import importlib
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    try:
        names = subprocess.run(
            ["git", "-C", str(root), "ls-tree", "--name-only", PROTOCOL_1_1_COMMIT,
             "firmware_protocol/"], capture_output=True, text=True, check=True, timeout=30,
        ).stdout.split()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        pytest.skip(f"no git history with {PROTOCOL_1_1_COMMIT} (shallow clone?)")
    dest = tmp_path_factory.mktemp("p11") / "firmware_protocol_1_1"
    dest.mkdir()
    for name in names:
        if name.endswith(".py"):
            text = subprocess.run(
                ["git", "-C", str(root), "show", f"{PROTOCOL_1_1_COMMIT}:{name}"],
                capture_output=True, text=True, check=True, timeout=30,
            ).stdout  # fmt: skip
            (dest / Path(name).name).write_text(text)
    sys.path.insert(0, str(dest.parent))
    try:
        return importlib.import_module("firmware_protocol_1_1")
    finally:
        sys.path.remove(str(dest.parent))


def _as_old(old, frame):
    """The 1.1 dataclass of a sensor-0 frame (same fields, no sensor)."""
    cls = getattr(old, type(frame).__name__)
    fields = {f: getattr(frame, f) for f in cls.__dataclass_fields__}
    return cls(**fields)


def test_a_1_1_receiver_serves_sensor_0_and_skips_the_other_sensors(protocol_1_1):
    old = protocol_1_1
    assert old.PROTOCOL_MINOR == 1
    rng = random.Random(11)
    frames = [random_sensor_frame(rng, rng.choice((0, 0, 1, 7))) for _ in range(300)]
    frames += [vector(k) for k in range(3)]
    rng.shuffle(frames)
    decoder = old.SerialDecoder()
    got = list(decoder.feed(b"".join(encode_serial(f) for f in frames)))
    mine = [f for f in frames if getattr(f, "sensor", None) == 0]
    others = len(frames) - len(mine)
    assert [g for g in got if not isinstance(g, old.UnknownFrame)] == [_as_old(old, f)
                                                                       for f in mine]  # fmt: skip
    assert decoder.stats.unknown_type == others and decoder.stats.frames_ok == len(mine)
    assert decoder.stats.bytes_discarded == 0 and decoder.stats.resyncs == 0
    # CAN: sensor 1's block and the Vector block are foreign ids to a base-0x100 receiver;
    # a 1.2 DeviceInfo with Sensor = 0 (reserved bits to 1.1) reads as before
    info = DeviceInfo(0xC0FFEE, flags=InfoFlags.BOOT)
    msgs = encode_can(info, 0) + encode_can(
        Output(1, 2, 3, 0.5, 0.5, 2, 1), 0, CanLayout(sensor_base_id(1))
    )
    msgs += encode_can(vector(2), 0, DEFAULT_VECTOR_LAYOUT)
    can_dec = old.CanDecoder()
    assert [i for m in msgs for i in can_dec.feed(m)] == [_as_old(old, info)]
    assert can_dec.stats.foreign_ids == 3 + 8


# ---------------------------------------------------------------------------------------
# CAN: one block per sensor


def test_a_can_decoder_stamps_its_sensor_and_devices_announce_theirs():
    layout = CanLayout(sensor_base_id(2))
    assert layout.base_id == 0x120 and list(layout.id_block) == list(range(0x120, 0x130))
    dec = CanDecoder(layout, sensor=2)
    msgs = (encode_can(DeviceInfo(5, sensor=9), 0, layout) + encode_can(SampleBlock(1, (2, 3)),
            0, layout, fd=True) + encode_can(Health(2, windows_mismatch=1), 0, layout))  # fmt: skip
    got = [i for m in msgs for i in dec.feed(m)]
    assert got == [DeviceInfo(5, sensor=9), SampleBlock(1, (2, 3), sensor=2),
                   Health(2, windows_mismatch=1, sensor=2)]  # fmt: skip
    assert msgs[2].data[6] == 9  # ART_InfoScale byte 6 = Sensor
    with pytest.raises(ValueError, match="sensor"):
        CanDecoder(layout, sensor=256)


def _brute_overlap(layouts):
    ids = [{(lay.extended_id, i) for i in range(lay.base_id, lay.base_id + 16)} for lay in layouts]
    return [(i, j) for i, j in itertools.combinations(range(len(ids)), 2) if ids[i] & ids[j]]


def test_id_block_overlap_equals_brute_force_intersection():
    rng = random.Random(3)
    for _ in range(300):
        layouts = [CanLayout(rng.randrange(0x100, 0x180), rng.random() < 0.2)
                   for _ in range(rng.randrange(1, 6))]  # fmt: skip
        assert can_id_blocks_overlap(layouts) == _brute_overlap(layouts)
        if _brute_overlap(layouts):
            with pytest.raises(ValueError, match="overlap"):
                check_can_id_blocks(layouts)
        else:
            check_can_id_blocks(layouts)


def test_id_block_errors_name_both_blocks_and_the_id_space():
    with pytest.raises(ValueError, match=r"'?tilt_y.*0x108.*tilt_x.*0x100"):
        check_can_id_blocks([0x100, 0x108], ["tilt_x", "tilt_y"])
    with pytest.raises(ValueError, match="vector.*0x7F8.*id space"):
        check_can_id_blocks([0x100, 0x7F8], ["s0", "vector"])
    check_can_id_blocks([0x7F0, CanLayout(0x1FFFFFF0, True), CanLayout(0x100, True), 0x100])
    # the recommended allocation: 15 sensors and the Vector block, none overlapping
    check_can_id_blocks([sensor_base_id(k) for k in range(15)] + [DEFAULT_VECTOR_BASE_ID])


# ---------------------------------------------------------------------------------------
# the Vector frame


def test_vector_from_estimate_encodes_the_covariance_within_the_quantisation():
    rng = np.random.default_rng(7)
    for _ in range(200):
        a = rng.normal(size=(3, 3)) * rng.uniform(1e-9, 1e-4)
        cov = a @ a.T + np.eye(3) * 1e-24
        acc = rng.normal(size=3) * 10
        v = VectorFrame.from_estimate(1, 2, acc, cov, sensors=(0, 1, 2, 5), isolated_sensor=5)
        assert v.sensors == (0, 1, 2, 5) and v.sensor_count == 4
        assert v.flags == VectorFlags.ISOLATED and v.isolated_sensor == 5
        assert np.all(
            np.abs(np.array(v.acceleration_nms2) - acc * 1e9) <= 0.5 + 1e-6 * abs(acc * 1e9)
        )
        back = np.array(v.covariance)
        sig = np.sqrt(np.diag(cov))
        # SPEC §3.3: |error| <= 1.53e-5 sigma_i sigma_j off the diagonal; float64 sigma here
        assert np.all(np.abs(back - cov) <= 1.53e-5 * np.outer(sig, sig) + 1e-12 * np.abs(cov))
        decoded = next(iter(SerialDecoder().feed(encode_serial(v))))
        assert decoded.correlation == v.correlation
        assert np.allclose(decoded.covariance, back, rtol=2e-7, atol=0)  # float32 sigma


def test_vector_isolated_flag_and_field_agree():
    with pytest.raises(ValueError, match="ISOLATED"):
        vector(0, isolated_sensor=None, flags=VectorFlags.ISOLATED)
    with pytest.raises(ValueError, match="ISOLATED"):
        vector(0, isolated_sensor=3, flags=0)
    with pytest.raises(ValueError, match="isolated_sensor"):
        vector(0, isolated_sensor=16, flags=VectorFlags.ISOLATED)
    with pytest.raises(ValueError, match="correlation"):
        vector(0, correlation=(-32768, 0, 0))


def _vector_payload_with(v, offset, raw):
    frame = bytearray(encode_serial(v))
    frame[8 + offset : 8 + offset + len(raw)] = raw
    frame[-4:] = crc32c(bytes(frame[:-4])).to_bytes(4, "little")
    return bytes(frame)


def test_invalid_vector_payloads_are_dropped_as_bad_length_on_both_transports():
    v = vector(3, isolated_sensor=1, flags=VectorFlags.ISOLATED)
    for offset, raw in ((44, b"\x00\x80"), (48, b"\x00\x80"), (51, b"\x10")):
        dec = SerialDecoder()
        items = list(dec.feed(_vector_payload_with(v, offset, raw) + encode_serial(v)))
        assert items[1:] == [v] and items[0].reason is ErrorReason.BAD_LENGTH
        assert dec.stats.bad_length == 1 and dec.stats.resyncs == 0
    msgs = encode_can(v, 4, DEFAULT_VECTOR_LAYOUT)
    bad = bytearray(msgs[3].data)
    bad[6:8] = b"\x00\x80"  # CorrXY -32768
    bad[0] = e2e_crc(0x23, bad)
    dec = CanVectorDecoder()
    got = [i for k, m in enumerate(msgs) for i in dec.feed_frame(m.arbitration_id,
           bytes(bad) if k == 3 else m.data)]  # fmt: skip
    assert [g.reason for g in got] == [ErrorReason.BAD_LENGTH] and dec.stats.bad_length == 1


def test_can_vector_parts_in_any_order_and_a_lost_part_is_incomplete():
    v1, v2 = vector(1), vector(2)
    m1 = encode_can(v1, 5, DEFAULT_VECTOR_LAYOUT)
    m2 = encode_can(v2, 6, DEFAULT_VECTOR_LAYOUT)
    rng = random.Random(0)
    for _ in range(20):
        order = rng.sample(m1, len(m1))
        dec = CanVectorDecoder()
        got = [i for m in order for i in dec.feed(m)]
        assert len(got) == 1 and got[0].acceleration_nms2 == v1.acceleration_nms2
    dec = CanVectorDecoder()
    got = [i for m in m1[:3] + m1[4:] + m2 for i in dec.feed(m)]
    frames = [g for g in got if isinstance(g, VectorFrame)]
    assert len(frames) == 1 and frames[0].sequence == v2.sequence & 0xFFFF
    assert dec.stats.incomplete == 1 and dec.stats.frames_ok == 1


def test_the_vector_data_ids_keep_blocks_apart():
    """A Vector message under a sensor block (same base id by misconfiguration) fails its
    E2E CRC, and a sensor message under the Vector block too: DataID 0x20 + offset."""
    layout = CanLayout(0x1F0)
    sensor_dec = CanDecoder(layout)
    got = [i for m in encode_can(vector(4), 1, layout) for i in sensor_dec.feed(m)]
    assert all(isinstance(g, DecodeError) for g in got)
    # offset 0x01 is the 64-byte FD samples id: an 8-byte message there is bad_length
    assert sensor_dec.stats.bad_crc == 7 and sensor_dec.stats.bad_length == 1
    vec_dec = CanVectorDecoder(layout)
    msgs = encode_can(Output(1, 2, 3, 0.5, 0.5, 2), 1, layout) + encode_can(DeviceInfo(1), 1,
                                                                           layout)  # fmt: skip
    got = [i for m in msgs for i in vec_dec.feed(m)]
    assert vec_dec.stats.bad_crc == 6 and vec_dec.stats.frames_ok == 0


def test_can_vector_single_bit_flips_are_detected():
    v = vector(5)
    msgs = encode_can(v, 9, DEFAULT_VECTOR_LAYOUT)
    for victim, m in enumerate(msgs):
        for bit in list(range(64)) + [64 + b for b in range(11)]:
            data, can_id = bytearray(m.data), m.arbitration_id
            if bit < 64:
                data[bit // 8] ^= 1 << (bit % 8)
            else:
                can_id ^= 1 << (bit - 64)
            dec = CanVectorDecoder()
            got = []
            for k, msg in enumerate(msgs):
                got += dec.feed_frame(can_id, bytes(data)) if k == victim else dec.feed(msg)
            assert not [g for g in got if isinstance(g, VectorFrame)], (victim, bit)
            assert dec.stats.bad_crc + dec.stats.foreign_ids == 1, (victim, bit)


def test_can_vector_saturates_like_output():
    v = vector(6, acceleration_nms2=(2**50, -(2**50), 5), flags=0, isolated_sensor=None)
    dec = CanVectorDecoder()
    (got,) = [i for m in encode_can(v, 0, DEFAULT_VECTOR_LAYOUT) for i in dec.feed(m)]
    assert got.acceleration_nms2 == (2**47 - 1, -(2**47), 5) and got.flags == VectorFlags.FAULT


# ---------------------------------------------------------------------------------------
# the Vector block in the DBC, both ways through cantools

DB = cantools.database.load_file(DBC_PATH)


def expected_vector_signals(v):
    """Physical signal values per message, written out from SPEC.md §4.3 (not the codec)."""
    f, (ax, ay, az), (sx, sy, sz) = v.flags, v.acceleration_nms2, v.sigma
    rxy, ryz, rzx = v.correlation
    return {
        "ART_VectorAccelX": {"AccelX": ax * 1e-9, "Degraded": f & 1, "Fault": f >> 1 & 1,
                             "ModelMismatch": f >> 2 & 1, "ParityFault": f >> 3 & 1},
        "ART_VectorAccelY": {"AccelY": ay * 1e-9},
        "ART_VectorAccelZ": {"AccelZ": az * 1e-9},
        "ART_VectorSigmaX": {"SigmaX": f32(sx), "CorrXY": rxy / 32767},
        "ART_VectorSigmaY": {"SigmaY": f32(sy), "CorrYZ": ryz / 32767},
        "ART_VectorSigmaZ": {"SigmaZ": f32(sz), "CorrZX": rzx / 32767},
        "ART_VectorParity": {"ParityNorm": f32(v.parity_norm),
                             "VectorSequence": v.sequence & 0xFFFF},
        "ART_VectorStatus": {"Isolated": f >> 4 & 1, "SampleIndex": v.sample_index & 0xFFFF,
                             "SensorMask": v.sensor_mask, "ReferenceSensor": v.reference_sensor,
                             "IsolatedSensor": v.isolated_sensor or 0},
    }  # fmt: skip


def test_dbc_vector_messages_at_the_vector_base_with_value_tables():
    for spec in VECTOR_MESSAGES:
        msg = DB.get_message_by_name(spec.name)
        assert msg.frame_id == DEFAULT_VECTOR_BASE_ID + spec.offset and msg.length == 8
        for sig in spec.signals:
            if sig.length == 1:
                assert sorted(DB.get_message_by_name(spec.name).get_signal_by_name(
                    sig.name).choices) == [0, 1]  # fmt: skip
    corr = DB.get_message_by_name("ART_VectorSigmaX").get_signal_by_name("CorrXY")
    assert (corr.minimum, corr.maximum) == (-1.0, 1.0)


def test_our_vector_encoder_then_cantools_decode():
    for seed in range(40):
        v = vector(seed)
        expected = expected_vector_signals(v)
        msgs = encode_can(v, seed & 0x0F, DEFAULT_VECTOR_LAYOUT)
        assert len(msgs) == 8
        for m in msgs:
            msg = DB.get_message_by_frame_id(m.arbitration_id)
            decoded = msg.decode(m.data, decode_choices=False)
            for name, want in expected[msg.name].items():
                assert math.isclose(decoded[name], want, rel_tol=1e-12, abs_tol=0), name
            assert decoded["E2E_Counter"] == seed & 0x0F


def test_cantools_encode_then_our_vector_decoder():
    for seed in range(40):
        v = vector(seed, acceleration_nms2=tuple(random.Random(seed).randrange(-(2**40), 2**40)
                                                  for _ in range(3)))  # fmt: skip
        dec = CanVectorDecoder()
        got = []
        for name, signals in expected_vector_signals(v).items():
            msg = DB.get_message_by_name(name)
            values = {s.name: 0 for s in msg.signals}
            values.update(signals, E2E_Counter=seed & 0x0F)
            # the correlation from its raw counts: cantools scales by the DBC's 1/32767
            data = bytearray(msg.encode(values, scaling=True, strict=True))
            data[0] = e2e_crc(0x20 + msg.frame_id - DEFAULT_VECTOR_BASE_ID, data)
            got += dec.feed_frame(msg.frame_id, bytes(data))
        want = VectorFrame(
            v.sequence & 0xFFFF, v.sample_index & 0xFFFF, v.acceleration_nms2,
            tuple(map(f32, v.sigma)), v.correlation, f32(v.parity_norm), v.sensor_mask,
            v.reference_sensor, v.isolated_sensor, v.flags,
        )  # fmt: skip
        assert got == [want]


def test_a_sensor_id_changes_only_the_header():
    """A sensor id changes only the header: the payloads of sensor k and sensor 0 are equal
    for every kind (the reference for runtime code that dispatches on .sensor)."""
    rng = random.Random(9)
    for _ in range(200):
        f = random_sensor_frame(rng, rng.randrange(1, 256))
        zero = type(f)(**{**{n: getattr(f, n) for n in f.__dataclass_fields__}, "sensor": 0})
        a, b = encode_serial(f), encode_serial(zero)
        assert a[2] == b[2] | 0x40 and a[3] == f.sensor and a[4:6] == b[4:6]
        assert a[8:-4] == b[8:-4]


def test_the_device_scanner_finds_every_sensor_block_and_nothing_else():
    """SPEC §4.1 discovery: DeviceInfo on each block announces its base id; sample, output,
    Vector and random traffic announce nothing."""
    from firmware_protocol import CanDeviceScanner, CanEncoder

    rng = random.Random(12)
    blocks = {CanLayout(0x100): 0, CanLayout(0x110): 1, CanLayout(0x1A0): 7,
              CanLayout(0x18FF_0000, True): 3}  # fmt: skip
    encoders = {lay: CanEncoder(lay, fd=True) for lay in blocks}
    traffic = []
    for lay, sensor in blocks.items():
        enc = encoders[lay]
        traffic += enc.encode(SampleBlock(0, tuple(range(30)), sensor=sensor))
        traffic += enc.encode(DeviceInfo(1000 + sensor, sensor=sensor, flags=InfoFlags.BOOT))
        traffic += enc.encode(Output(1, 2, 3, 0.5, 0.5, 2))
        traffic += enc.encode(Health(2, windows_mismatch=0))
    traffic += encode_can(vector(1), 0, DEFAULT_VECTOR_LAYOUT)
    from firmware_protocol import CanFrame

    traffic += [CanFrame(rng.randrange(0x7F0), rng.randbytes(8)) for _ in range(20_000)]
    rng.shuffle(traffic)  # parts of one DeviceInfo may arrive in any order
    scanner = CanDeviceScanner()
    found = [hit for m in traffic for hit in scanner.feed(m)]
    assert sorted((lay, info.sensor, info.device_serial) for lay, info in found) == sorted(
        (lay, s, 1000 + s) for lay, s in blocks.items()
    )


def test_a_bus_dbc_of_three_sensors_and_the_vector_through_cantools():
    from firmware_protocol import CAN_MESSAGES, build_bus_database

    sensors = {"tilt_x": sensor_base_id(0), "tilt_y": sensor_base_id(1), "tilt_z": 0x180}
    db = cantools.database.load_string(build_bus_database(sensors).as_dbc_string(), "dbc")
    assert len(db.messages) == 3 * len(CAN_MESSAGES) + len(VECTOR_MESSAGES)
    for name, base in sensors.items():
        out = Output(7, 9, 123_456_789, 1e-6, 0.02, OutputFlags.TRACKING, sensor=1)
        for m in encode_can(out, 2, CanLayout(base)):
            msg = db.get_message_by_frame_id(m.arbitration_id)
            assert msg.name.startswith(f"{name}_ART_Output")
            got = msg.decode(m.data, decode_choices=False)
            if msg.name.endswith("Accel"):
                assert math.isclose(got["Acceleration"], 0.123456789, rel_tol=1e-12)
    with pytest.raises(ValueError, match="tilt_y.*tilt_x"):
        build_bus_database({"tilt_x": 0x100, "tilt_y": 0x10F})
    with pytest.raises(ValueError, match="vector"):
        build_bus_database({"tilt_x": 0x1F8})
