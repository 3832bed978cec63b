"""Protocol 1.1 (issue 14, item 2): the MODEL_MISMATCH Output flag and the Health counter of
mismatched windows, on both transports, against what SPEC.md states byte for byte; the 1.0
vectors still decode (and re-encode) unchanged; the DBC's value tables; the framing.

The byte-level expectations are written out from SPEC.md (§3.3, §4) with the independent
CRCs of ``tests/spec_reference.py``, not taken from the codec.
"""

import dataclasses
import struct

import cantools
import numpy as np
import pytest
import spec_reference as ref

from firmware_protocol import (
    CAN_MESSAGES,
    CRC_CHECK_VALUES,
    DBC_PATH,
    DEFAULT_LAYOUT,
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    CanDecoder,
    CanEncoder,
    CanLayout,
    DeviceInfo,
    ErrorReason,
    Health,
    HealthState,
    Output,
    OutputFlags,
    RequestCommand,
    SampleFormat,
    SerialDecoder,
    build_dbc,
    encode_can,
    encode_serial,
)
from firmware_protocol.dbc import build_database
from firmware_protocol.vectors import (
    build_vectors,
    frame_from_vector,
    load_previous_vectors,
    load_vectors,
)

VECTORS = load_vectors()
PREVIOUS = load_previous_vectors()
BASE = 0x100
F32 = struct.Struct("<f")


def _vector(section, name):
    return next(v for v in VECTORS[section] if v["name"] == name)


def _serial_payload(hex_frame):
    frame_type, payload = ref.decode_frame(bytes.fromhex(hex_frame))  # both CRCs checked
    return frame_type, payload


def _can_parts(vector):
    """{id offset: payload} of a CAN vector, every E2E CRC checked independently."""
    parts = {}
    for f in vector["frames"]:
        data = bytes.fromhex(f["data"])
        offset = f["id"] - vector["base_id"]
        assert ref.e2e_crc(offset, data[1:]) == data[0], (vector["name"], offset)
        parts[offset] = data
    return parts


def _decode_can(frames, layout=DEFAULT_LAYOUT):
    decoder = CanDecoder(layout)
    items = [i for f in frames for i in decoder.feed(f)]
    return items, decoder.stats


# ---------------------------------------------------------------------------------------
# version and constants


def test_version_is_1_2_everywhere():
    """1.2 (issue 16) came after 1.1: the files name the current minor; 1.0 vectors kept."""
    assert (PROTOCOL_MAJOR, PROTOCOL_MINOR) == (1, 2)
    assert VECTORS["protocol"] == "1.2" and PREVIOUS["protocol"] == "1.0"
    assert DeviceInfo(1).protocol_minor == 2
    assert 'VERSION "accel-rt protocol 1.2"' in DBC_PATH.read_text()
    from firmware_protocol import C_HEADER_PATH, SPEC_PATH

    assert "#define ART_PROTOCOL_MINOR 2u" in C_HEADER_PATH.read_text()
    assert SPEC_PATH.read_text().startswith("# accel-rt wire protocol — version 1.2")


def test_model_mismatch_is_the_first_reserved_bit():
    """Bit 4 of the serial flags byte (bits 4-7 were reserved in 1.0) and bit 12 of
    ART_OutputQuality (bits 12-15 were reserved: only E2E, Sigma, OutputSequence)."""
    assert OutputFlags.MODEL_MISMATCH == 0x10
    old = {f.name: f.value for f in OutputFlags if f.name != "MODEL_MISMATCH"}
    assert max(old.values()) == 0x08  # the 1.0 flags stay where they were
    quality = next(m for m in CAN_MESSAGES if m.name == "ART_OutputQuality")
    sig = quality.signal("ModelMismatch")
    assert (sig.start, sig.length) == (12, 1)
    used = {b for s in quality.signals if s is not sig for b in range(s.start, s.start + s.length)}
    assert not used & {12}


def test_crc_check_values_unchanged():
    assert {k: v for k, (_, v) in CRC_CHECK_VALUES.items()} == {
        "CRC-16/CCITT-FALSE": 0x29B1,
        "CRC-32C": 0xE3069283,
        "CRC-8/AUTOSAR": 0xDF,
    }
    assert VECTORS["crc_check_values"] == PREVIOUS["crc_check_values"]
    assert VECTORS["crc"] == PREVIOUS["crc"]
    for case in VECTORS["crc"]:
        data = bytes.fromhex(case["input_hex"])
        assert ref.crc16(data) == case["crc16_ccitt_false"]
        assert ref.crc32c(data) == case["crc32c"]
        assert ref.crc8(data) == case["crc8_autosar"]


# ---------------------------------------------------------------------------------------
# serial golden vectors, both ways, against the SPEC's byte layout


@pytest.mark.parametrize(
    "name,flags",
    [("output_mismatch", 0x12), ("output_mismatch_all_flags", 0x1C)],
)
def test_serial_output_mismatch_vector(name, flags):
    v = _vector("serial", name)
    frame_type, payload = _serial_payload(v["hex"])
    assert frame_type == ref.TYPE_OUTPUT and len(payload) == 28
    assert payload[24] == flags and payload[25:28] == b"\0\0\0"
    assert v["fields"]["flags"] == flags
    # fields -> bytes, bytes -> fields
    assert encode_serial(frame_from_vector(v)).hex() == v["hex"]
    (back,) = SerialDecoder().feed(bytes.fromhex(v["hex"]))
    assert back == frame_from_vector(v) and back.flags & OutputFlags.MODEL_MISMATCH


@pytest.mark.parametrize(
    "name,count", [("health_mismatch", 42), ("health_mismatch_zero", 0),
                   ("health_mismatch_max", 0xFFFFFFFF)],
)  # fmt: skip
def test_serial_health_counter_vector(name, count):
    v = _vector("serial", name)
    frame_type, payload = _serial_payload(v["hex"])
    assert frame_type == ref.TYPE_HEALTH and len(payload) == 36
    assert struct.unpack_from("<I", payload, 32)[0] == count
    assert v["fields"]["windows_mismatch"] == count
    assert encode_serial(frame_from_vector(v)).hex() == v["hex"]
    (back,) = SerialDecoder().feed(bytes.fromhex(v["hex"]))
    assert back.windows_mismatch == count and back == frame_from_vector(v)


def test_serial_health_without_counter_keeps_the_1_0_bytes():
    """A Health without the counter has the 1.0 layout: 32 bytes, byte for byte the 1.0
    vector; the same counters with the counter only append 4 bytes."""
    old = next(v for v in PREVIOUS["serial"] if v["name"] == "health_tracking")
    new = _vector("serial", "health_tracking")
    assert new["hex"] == old["hex"] and new["fields"]["windows_mismatch"] is None
    _, p_old = _serial_payload(old["hex"])
    _, p_new = _serial_payload(_vector("serial", "health_mismatch")["hex"])
    assert p_new[:32] == p_old and p_new[32:] == (42).to_bytes(4, "little")


def test_serial_health_payload_between_32_and_36_has_no_counter():
    """§3.3: the counter is read only when L ≥ 36; a 33-35 byte payload is a 1.0 frame
    with a tail (ignored, §8)."""
    base = encode_serial(Health(HealthState.TRACKING, 1, 2, 3, 4, 5, 6, 7))
    payload = base[8:-4]
    for extra in (b"\x01", b"\x01\x02\x03"):
        frame = ref.encode_frame(ref.TYPE_HEALTH, payload + extra)
        (h,) = SerialDecoder().feed(frame)
        assert h.windows_mismatch is None and h.resets == 7
    longer = ref.encode_frame(ref.TYPE_HEALTH, payload + (9).to_bytes(4, "little") + b"\xaa")
    (h,) = SerialDecoder().feed(longer)
    assert h.windows_mismatch == 9


# ---------------------------------------------------------------------------------------
# CAN golden vectors, both ways, against the SPEC's bit layout


@pytest.mark.parametrize("name", ["can_output_mismatch", "can_output_mismatch_saturated"])
def test_can_output_mismatch_vector(name):
    v = _vector("can", name)
    parts = _can_parts(v)
    assert sorted(parts) == [0x02, 0x03, 0x04]
    assert parts[0x03][1] >> 4 & 1 == 1  # ART_OutputQuality.ModelMismatch, bit 12
    assert parts[0x03][1] >> 5 == 0  # bits 13-15 still reserved
    flags = v["fields"]["flags"]
    assert parts[0x02][1] >> 4 == flags & 0x0F | (0x08 if "saturated" in name else 0)
    frames = encode_can(frame_from_vector(v), v["counter"])
    assert [(f.arbitration_id, f.data.hex()) for f in frames] == [
        (f["id"], f["data"]) for f in v["frames"]
    ]
    items, stats = _decode_can(frames)
    assert [dataclasses.asdict(i) for i in items] == v["decoded"]
    assert items[0].flags & OutputFlags.MODEL_MISMATCH and stats.incomplete == 0


@pytest.mark.parametrize(
    "name,count", [("can_health_mismatch", 42), ("can_health_mismatch_max", 0xFFFFFFFF),
                   ("can_health_mismatch_extended_id", 70_000)],
)  # fmt: skip
def test_can_health_counter_vector(name, count):
    v = _vector("can", name)
    parts = _can_parts(v)
    assert sorted(parts) == [0x08, 0x09, 0x0B]
    assert [f["id"] - v["base_id"] for f in v["frames"]] == [0x08, 0x09, 0x0B]  # sent last
    assert {p[1] & 0x0F for p in parts.values()} == {v["counter"]}  # one counter
    assert parts[0x09][1] >> 4 & 1 == 1  # ModelPart announces the third part
    assert int.from_bytes(parts[0x0B][2:6], "little") == count  # bits 16-47
    assert parts[0x0B][1] >> 4 == 0 and parts[0x0B][6:] == b"\0\0"  # reserved
    layout = CanLayout(v["base_id"], v["extended_id"])
    frames = encode_can(frame_from_vector(v), v["counter"], layout)
    assert [(f.arbitration_id, f.data.hex()) for f in frames] == [
        (f["id"], f["data"]) for f in v["frames"]
    ]
    items, _ = _decode_can(frames, layout)
    assert [dataclasses.asdict(i) for i in items] == v["decoded"]
    assert items[0].windows_mismatch == count


def test_can_health_without_counter_keeps_the_1_0_bytes():
    old = next(v for v in PREVIOUS["can"] if v["name"] == "can_health")
    new = _vector("can", "can_health")
    assert new["frames"] == old["frames"] and len(new["frames"]) == 2
    assert new["decoded"] == [{**old["decoded"][0], "windows_mismatch": None, "sensor": 0}]


# ---------------------------------------------------------------------------------------
# the previous minor's vectors (1.0), as that version wrote them


@pytest.mark.parametrize("vector", PREVIOUS["serial"], ids=lambda v: v["name"])
def test_previous_minor_serial_vectors_both_ways(vector):
    frame = frame_from_vector(vector)  # 1.0 fields: no windows_mismatch key
    assert encode_serial(frame).hex() == vector["hex"]
    decoder = SerialDecoder()
    assert list(decoder.feed(bytes.fromhex(vector["hex"]))) == [frame]
    assert decoder.stats.frames_ok == 1 and decoder.stats.bytes_discarded == 0
    if vector["kind"] == "health":
        assert frame.windows_mismatch is None
        assert ref.decode_health(bytes.fromhex(vector["hex"]))["windows_mismatch"] is None


@pytest.mark.parametrize("vector", PREVIOUS["can"], ids=lambda v: v["name"])
def test_previous_minor_can_vectors_both_ways(vector):
    layout = CanLayout(vector["base_id"], vector["extended_id"])
    frames = encode_can(frame_from_vector(vector), vector["counter"], layout, vector["fd"])
    assert [(f.arbitration_id, f.data.hex(), f.is_fd) for f in frames] == [
        (f["id"], f["data"], f["fd"]) for f in vector["frames"]
    ]
    decoder = CanDecoder(layout)
    items = [
        i
        for f in vector["frames"]
        for i in decoder.feed_frame(f["id"], bytes.fromhex(f["data"]), vector["extended_id"])
    ]
    want = [frame_from_vector({"kind": vector["kind"], "fields": d}) for d in vector["decoded"]]
    assert items == want
    assert decoder.stats.bad_crc == decoder.stats.counter_jumps == decoder.stats.incomplete == 0


def test_every_previous_vector_is_still_in_the_new_file():
    """1.1 and 1.2 changed no 1.0 frame: each 1.0 vector is in vectors.json with the same
    bytes (the default DeviceInfo announces the current minor, so its minor byte and CRCs
    differ)."""
    new = {v["name"]: v for v in VECTORS["serial"] + VECTORS["can"]}
    for old in PREVIOUS["serial"] + PREVIOUS["can"]:
        v = new[old["name"]]
        if old["name"] in ("info_default_boot", "can_info_boot", "can_info_reply"):
            assert v["fields"]["protocol_minor"] == PROTOCOL_MINOR
            assert old["fields"]["protocol_minor"] == 0
            continue
        assert v.get("hex") == old.get("hex") and v.get("frames") == old.get("frames")


# ---------------------------------------------------------------------------------------
# CAN assembly of the optional part


def _health_parts(windows_mismatch=7, counter=3):
    return encode_can(Health(HealthState.TRACKING, 1, 2, 3, 4, 5, 6, 7, windows_mismatch), counter)


@pytest.mark.parametrize("order", [(0, 1, 2), (2, 0, 1), (0, 2, 1), (1, 0, 2), (2, 1, 0)])
def test_health_parts_assemble_in_any_order(order):
    parts = _health_parts()
    items, stats = _decode_can([parts[k] for k in order])
    assert items == [Health(HealthState.TRACKING, 1, 2, 3, 4, 5, 6, 7, 7)]
    assert stats.frames_ok == 1 and stats.incomplete == 0


def test_health_waits_for_an_announced_part_and_drops_it_incomplete_if_lost():
    first, second = _health_parts(11, counter=3), _health_parts(12, counter=4)
    items, stats = _decode_can(first[:2] + second)
    # the first Health lost its third part: no frame with a made-up counter, one incomplete
    assert [i for i in items if isinstance(i, Health)] == [
        Health(HealthState.TRACKING, 1, 2, 3, 4, 5, 6, 7, 12)
    ]
    assert stats.incomplete == 1
    assert [i.reason for i in items if not isinstance(i, Health)] == [ErrorReason.INCOMPLETE]


def test_health_without_the_part_does_not_wait():
    """A 1.0 sender (ModelPart 0, no 0x0B): complete with its two parts, no counter."""
    parts = encode_can(Health(HealthState.DEGRADED, 9), 5)
    assert len(parts) == 2 and parts[1].data[1] >> 4 & 1 == 0
    items, stats = _decode_can(parts)
    assert items == [Health(HealthState.DEGRADED, 9)] and items[0].windows_mismatch is None


def test_encoder_keeps_one_counter_per_health_whatever_its_parts():
    enc = CanEncoder()
    a = enc.encode(Health(HealthState.TRACKING))
    b = enc.encode(Health(HealthState.TRACKING, windows_mismatch=1))
    c = enc.encode(Health(HealthState.TRACKING))
    assert [{f.data[1] & 0x0F for f in x} for x in (a, b, c)] == [{0}, {1}, {2}]
    items, stats = _decode_can(a + b + c)
    assert [i.windows_mismatch for i in items] == [None, 1, None]
    assert stats.counter_jumps == 0  # 0x0B's own first message is not evaluated


#: The last 1.0 commit: its firmware_protocol is the 1.0 receiver of the tests below.
PROTOCOL_1_0_COMMIT = "8b834e6"


@pytest.fixture(scope="module")
def protocol_1_0(tmp_path_factory):
    """The 1.0 package itself (from git, imported under another name), or skip."""
    import importlib
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    try:
        names = subprocess.run(
            ["git", "-C", str(root), "ls-tree", "--name-only", PROTOCOL_1_0_COMMIT,
             "firmware_protocol/"], capture_output=True, text=True, check=True, timeout=30,
        ).stdout.split()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        pytest.skip(f"no git history with {PROTOCOL_1_0_COMMIT} (shallow clone?)")
    dest = tmp_path_factory.mktemp("p10") / "firmware_protocol_1_0"
    dest.mkdir()
    for name in names:
        if name.endswith(".py"):
            text = subprocess.run(
                ["git", "-C", str(root), "show", f"{PROTOCOL_1_0_COMMIT}:{name}"],
                capture_output=True, text=True, check=True, timeout=30,
            ).stdout  # fmt: skip
            (dest / Path(name).name).write_text(text)
    sys.path.insert(0, str(dest.parent))
    try:
        return importlib.import_module("firmware_protocol_1_0")
    finally:
        sys.path.remove(str(dest.parent))


def test_a_1_0_receiver_reads_1_1_frames(protocol_1_0):
    """§8: a 1.0 receiver decodes 1.1 frames — the flag bit is reserved to it, the appended
    serial counter a tail, 0x0B a foreign id — and loses nothing else."""
    old = protocol_1_0
    assert old.PROTOCOL_MINOR == 0
    out = Output(3, 4, 5_000_000_000, 1e-6, 0.01, OutputFlags.TRACKING | OutputFlags.MODEL_MISMATCH)
    health = Health(HealthState.TRACKING, 1, 2, 3, 4, 5, 6, 7, 99)
    serial = list(old.SerialDecoder().feed(encode_serial(out) + encode_serial(health)))
    f32 = lambda x: F32.unpack(F32.pack(x))[0]  # noqa: E731
    assert serial == [
        old.Output(3, 4, 5_000_000_000, f32(1e-6), f32(0.01), int(OutputFlags.TRACKING)),
        old.Health(HealthState.TRACKING, 1, 2, 3, 4, 5, 6, 7),
    ]
    decoder = old.CanDecoder()
    items = [i for f in encode_can(out, 1) + encode_can(health, 2) for i in decoder.feed(f)]
    assert items == serial
    assert decoder.stats.foreign_ids == 1  # the ART_HealthModel part
    assert decoder.stats.incomplete == decoder.stats.bad_crc == 0


# ---------------------------------------------------------------------------------------
# DBC: built by cantools, value tables for every enum and flag signal

DB = cantools.database.load_file(DBC_PATH)


def test_committed_dbc_is_cantools_output_of_the_table():
    assert DBC_PATH.read_text() == build_dbc()
    built = build_database()
    assert [m.name for m in built.messages] == [m.name for m in DB.messages]


def test_every_enum_and_flag_signal_has_its_value_table():
    expected = {
        "State": {int(s): s.name for s in HealthState},
        "SampleFormat": {int(s): s.name for s in SampleFormat},
        "Command": {int(s): s.name for s in RequestCommand},
    }
    seen = 0
    for spec in CAN_MESSAGES:
        msg = DB.get_message_by_name(spec.name)
        for sig in spec.signals:
            dbc_sig = msg.get_signal_by_name(sig.name)
            choices = {k: str(v) for k, v in (dbc_sig.choices or {}).items()}
            if sig.length == 1 or sig.name in expected:
                assert choices, (spec.name, sig.name)
                assert choices == dict(sig.choices)
                seen += 1
            else:
                assert not choices, (spec.name, sig.name)  # counters, values: no table
            if sig.name in expected:
                assert choices == expected[sig.name]
            elif sig.length == 1:
                assert sorted(choices) == [0, 1]
    # 3+3 sample flags, 4 output flags + ModelMismatch, Boot, Reply, ModelPart, 3 enums
    assert seen == 6 + 5 + 2 + 1 + 3
    assert 'VAL_ 264 State 0 "INIT"' in DBC_PATH.read_text()


def test_choices_round_trip_through_cantools_both_ways():
    """Our encoder → cantools decodes the names; cantools encodes the names → our decoder."""
    out = Output(
        7, 8, 9_806_650_000, 2.5e-8, 0.01, OutputFlags.TRACKING | OutputFlags.MODEL_MISMATCH
    )
    health = Health(HealthState.DEGRADED, 1, 2, 3, 4, 5, 6, 7, 123)
    decoded = {}
    for f in encode_can(out, 2) + encode_can(health, 9):
        msg = DB.get_message_by_frame_id(f.arbitration_id)
        decoded[msg.name] = msg.decode(f.data, decode_choices=True)
    assert str(decoded["ART_OutputAccel"]["Tracking"]) == "Tracking"
    assert str(decoded["ART_OutputAccel"]["GapDegraded"]) == "NoGap"
    assert str(decoded["ART_OutputQuality"]["ModelMismatch"]) == "ModelMismatch"
    assert str(decoded["ART_HealthLink"]["State"]) == "DEGRADED"
    assert str(decoded["ART_HealthSamples"]["ModelPart"]) == "Follows"
    assert decoded["ART_HealthModel"]["WindowsMismatch"] == 123
    # back: cantools encodes every signal from its choice name, our decoder reassembles
    decoder = CanDecoder()
    items = []
    for name, values in decoded.items():
        msg = DB.get_message_by_name(name)
        data = bytearray(msg.encode(values, scaling=True, strict=True))
        data[0] = ref.e2e_crc(msg.frame_id - BASE, bytes(data[1:]))
        items += decoder.feed_frame(msg.frame_id, bytes(data))
    f32 = lambda x: F32.unpack(F32.pack(x))[0]  # noqa: E731
    assert items == [dataclasses.replace(out, sigma=f32(out.sigma), amplitude=f32(out.amplitude)),
                     health]  # fmt: skip


def test_extended_layout_dbc_has_the_same_tables():
    db = cantools.database.load_string(build_dbc(CanLayout(0x18FF0000, True)), "dbc")
    msg = db.get_message_by_name("ART_HealthModel")
    assert msg.is_extended_frame and msg.frame_id == 0x18FF000B
    assert db.get_message_by_name("ART_SamplesFd").is_fd
    assert db.get_message_by_name("ART_HealthLink").get_signal_by_name("State").choices


# ---------------------------------------------------------------------------------------
# framing: estimates → flags, stats → Health


class _Batch:
    """A batch of estimates with the coordinator's ``mismatch`` field added (or not)."""

    def __init__(self, base, mismatch):
        for f in dataclasses.fields(base):
            setattr(self, f.name, getattr(base, f.name))
        if mismatch is not ...:
            self.mismatch = mismatch

    def __len__(self):
        return int(self.index.size)


@pytest.fixture(scope="module")
def batch():
    from accel_rt.stream.sliding import Estimates

    n = 64
    rng = np.random.default_rng(14)
    empty = Estimates.empty()
    fields = {}
    for f in dataclasses.fields(empty):
        fields[f.name] = rng.normal(9.8, 1e-3, n)
    fields["index"] = np.arange(1000, 1000 + n, dtype=np.int64)
    fields["sigma_acceleration"] = np.full(n, 7.3e-6)
    fields["missing"] = rng.integers(0, 2, n) * rng.integers(0, 5, n)
    fields["mismatch"] = np.zeros(n, dtype=bool)  # the batch "without the verdict"
    fields["fault"] = rng.random(n) < 0.2
    fields["acceleration"][5] = np.nan  # clamped with FAULT, through the slow path
    return Estimates(**fields), rng.random(n) < 0.3


def _framing():
    from accel_rt.stream.framing import OutputFraming

    return OutputFraming()


def test_mismatch_sets_the_flag_exactly_where_the_estimate_says(batch):
    base, mismatch = batch
    r = _Batch(base, mismatch)
    frames, clamped = _framing().frames(r)
    flags, clamped_bulk = _framing().flags(r)
    assert [f.flags for f in frames] == flags.tolist()
    assert clamped == clamped_bulk == 1
    has = (flags & OutputFlags.MODEL_MISMATCH) != 0
    assert has.tolist() == mismatch.tolist()
    # the other flags are those of the same batch without the verdict
    plain, _ = _framing().flags(_Batch(base, ...))
    assert ((flags & ~int(OutputFlags.MODEL_MISMATCH)) == plain).all()
    degraded = (flags & OutputFlags.GAP_DEGRADED) != 0
    assert degraded.tolist() == (base.missing > 0).tolist()


@pytest.mark.parametrize("mismatch", [..., None], ids=["absent", "none"])
def test_no_verdict_never_sets_the_flag(batch, mismatch):
    base, _ = batch
    r = _Batch(base, mismatch)
    frames, _ = _framing().frames(r)
    flags, _ = _framing().flags(r)
    assert not any(f.flags & OutputFlags.MODEL_MISMATCH for f in frames)
    assert not (flags & OutputFlags.MODEL_MISMATCH).any()


def test_a_verdict_of_the_wrong_length_is_refused(batch):
    base, mismatch = batch
    with pytest.raises(ValueError, match="mismatch has shape"):
        _framing().flags(_Batch(base, mismatch[:-1]))


def test_flagged_frames_cross_both_transports(batch):
    base, mismatch = batch
    frames, _ = _framing().frames(_Batch(base, mismatch))
    serial = list(SerialDecoder().feed(b"".join(encode_serial(f) for f in frames)))
    enc = CanEncoder()
    can_back, stats = _decode_can([m for f in frames for m in enc.encode(f)])
    assert [f.flags for f in serial] == [f.flags for f in frames]
    assert [f.flags for f in can_back] == [f.flags for f in frames]
    assert stats.incomplete == stats.counter_jumps == 0


def test_health_frame_carries_the_pipeline_counter():
    from types import SimpleNamespace

    from accel_rt.stream.framing import health_frame

    tracker = SimpleNamespace(gaps=3, samples_lost=17)
    stats = SimpleNamespace(duplicates=1, out_of_order=1, resets=2, windows_mismatch=2**32 + 5)
    link = {"frames_ok": 10, "crc_failures": 1, "resyncs": 0}
    h = health_frame(HealthState.TRACKING, link, tracker, stats)
    assert h == Health(HealthState.TRACKING, 10, 1, 0, 3, 17, 2, 2, 5)  # mod 2**32
    del stats.windows_mismatch  # a pipeline without the χ² test: 0, still sent
    h0 = health_frame(HealthState.TRACKING, None, tracker, stats)
    assert h0.windows_mismatch == 0 and len(encode_serial(h0)) == 8 + 36 + 4
    assert len(encode_can(h0)) == 3


def test_vectors_file_is_current():
    assert load_vectors() == build_vectors()


def test_health_frame_is_pipeline_health_plus_the_counter():
    """``health_frame`` gives what ``Pipeline.health`` gives today (gaps, losses,
    duplicates, resets after a stream with all of them), plus the counter: the coordinator
    can make ``Pipeline.health`` return it without changing any 1.0 field."""
    from accel_rt.estimation import WhiteNoise, WindowEstimator
    from accel_rt.stream import Pipeline
    from accel_rt.stream.framing import health_frame
    from firmware_protocol import InfoFlags, SampleBlock

    est = WindowEstimator(2 * np.pi * 5, 1e-3, 120, noise=WhiteNoise(1e-6))
    p = Pipeline(est, clock=lambda: 0.0)
    info = DeviceInfo(7, sample_interval_ns=1_000_000, flags=InfoFlags.BOOT)
    x = np.rint(0.03 * np.sin(np.arange(600) * 2 * np.pi * 5e-3) * 1e9).astype(int)
    items = [info] + [SampleBlock(i, tuple(map(int, x[i : i + 10]))) for i in range(0, 300, 10)]
    items += [SampleBlock(250, tuple(map(int, x[250:260])))]  # duplicate
    items += [SampleBlock(i, tuple(map(int, x[i : i + 10]))) for i in range(330, 600, 10)]  # gap
    items += [info]  # BOOT again: a reset
    p.feed(items)
    link = {"frames_ok": 70, "crc_failures": 1, "resyncs": 2}
    want = p.health(link)
    got = health_frame(p.state, link, p.tracker, p.stats)
    assert (want.gaps, want.samples_lost, want.duplicates, want.resets) == (1, 30, 1, 1)
    assert dataclasses.replace(got, windows_mismatch=want.windows_mismatch) == want
    assert got.windows_mismatch == getattr(p.stats, "windows_mismatch", 0)
