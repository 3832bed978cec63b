"""Golden vectors both ways, and the committed generated files are current."""

import pytest

from firmware_protocol import (
    CanDecoder,
    CanLayout,
    CanVectorDecoder,
    SerialDecoder,
    build_dbc,
    encode_can,
    encode_serial,
)
from firmware_protocol.dbc import DBC_PATH
from firmware_protocol.vectors import (
    KINDS,
    build_vectors,
    dump_vectors,
    frame_from_vector,
    load_vectors,
)

VECTORS = load_vectors()


def test_committed_vectors_are_current():
    assert load_vectors() == build_vectors()
    from firmware_protocol.vectors import VECTORS_FILE

    assert VECTORS_FILE.read_text() == dump_vectors(build_vectors())


def test_committed_dbc_is_current():
    assert DBC_PATH.read_text() == build_dbc()


def test_vectors_cover_every_frame_kind_on_both_transports():
    assert {v["kind"] for v in VECTORS["serial"]} == set(KINDS)
    assert {v["kind"] for v in VECTORS["can"]} == set(KINDS)
    assert any(v["fd"] for v in VECTORS["can"]) and any(not v["fd"] for v in VECTORS["can"])


@pytest.mark.parametrize("vector", VECTORS["serial"], ids=lambda v: v["name"])
def test_serial_vector_encode(vector):
    assert encode_serial(frame_from_vector(vector)).hex() == vector["hex"]


@pytest.mark.parametrize("vector", VECTORS["serial"], ids=lambda v: v["name"])
def test_serial_vector_decode(vector):
    decoder = SerialDecoder()
    items = list(decoder.feed(bytes.fromhex(vector["hex"])))
    assert items == [frame_from_vector(vector)]
    assert decoder.stats.frames_ok == 1 and decoder.stats.bytes_discarded == 0


@pytest.mark.parametrize("vector", VECTORS["can"], ids=lambda v: v["name"])
def test_can_vector_encode(vector):
    layout = CanLayout(vector["base_id"], vector["extended_id"])
    frames = encode_can(frame_from_vector(vector), vector["counter"], layout, vector["fd"])
    assert [(f.arbitration_id, f.data.hex(), f.is_fd) for f in frames] == [
        (f["id"], f["data"], f["fd"]) for f in vector["frames"]
    ]


def can_decoder(vector):
    """The receiver of a CAN vector: the Vector block's decoder, or a sensor block's with the
    sensor the host assigns to that base id (1.2; not on the wire)."""
    layout = CanLayout(vector["base_id"], vector["extended_id"])
    if vector["kind"] == "vector":
        return CanVectorDecoder(layout)
    return CanDecoder(layout, sensor=vector.get("sensor", 0))


@pytest.mark.parametrize("vector", VECTORS["can"], ids=lambda v: v["name"])
def test_can_vector_decode(vector):
    decoder = can_decoder(vector)
    items = [
        item
        for f in vector["frames"]
        for item in decoder.feed_frame(f["id"], bytes.fromhex(f["data"]), vector["extended_id"])
    ]
    kind = KINDS[vector["kind"]]
    assert items == [frame_from_vector({"kind": vector["kind"], "fields": d})
                     for d in vector["decoded"]]  # fmt: skip
    assert all(type(i) is kind for i in items)
    assert decoder.stats.bad_crc == decoder.stats.counter_jumps == 0


def test_spec_documents_every_can_signal_and_frame_type():
    from firmware_protocol import CAN_MESSAGES, SPEC_PATH, VECTOR_MESSAGES, FrameType

    spec = SPEC_PATH.read_text()
    for message in CAN_MESSAGES + VECTOR_MESSAGES:
        assert message.name in spec
        for signal in message.signals:
            assert signal.name in spec or signal.name.startswith("Angle"), signal.name
    for frame_type in FrameType:
        assert f"0x{frame_type.value:02X}" in spec
    for check in ("0x29B1", "0xE3069283", "0xDF"):
        assert check in spec
