"""Serial streams with injected faults: every valid frame recovered, every fault counted."""

import io
import random

import pytest

from firmware_protocol import (
    MAX_FRAME_LEN,
    CrcError,
    DecodeError,
    ErrorPolicy,
    ErrorReason,
    LengthError,
    ProtocolError,
    SampleBlock,
    SerialDecoder,
    SerialReader,
    TruncatedError,
    UnknownFrame,
    encode_serial,
)
from firmware_protocol.testing import FAULT_KINDS, corrupted_stream


def decode_all(decoder, data, chunk):
    out = []
    for k in range(0, len(data), chunk):
        out += decoder.feed(data[k : k + chunk])
        assert decoder.buffered < MAX_FRAME_LEN  # bounded between calls
    return out + list(decoder.flush())


def frames_of(items):
    return [x for x in items if not isinstance(x, (DecodeError, UnknownFrame))]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("chunk", [1, 7, 4096, 1 << 30], ids=lambda c: f"chunk{c}")
def test_every_frame_recovered_and_every_fault_counted(seed, chunk):
    rng = random.Random(seed)
    n = 60 if chunk == 1 else 250
    stream = corrupted_stream(rng, n, fault_rate=0.35)
    decoder = SerialDecoder()
    items = decode_all(decoder, stream.data, chunk)
    assert frames_of(items) == stream.frames
    assert decoder.stats.as_dict() == {k: stream.expected[k] for k in decoder.stats.as_dict()}
    # COUNT policy: one event per counted rejection (skipped runs may be split by chunking)
    events = [x for x in items if isinstance(x, DecodeError)]
    for reason in ("bad_crc", "bad_header", "bad_length", "truncated"):
        assert sum(e.reason.value == reason for e in events) == stream.expected[reason]
    assert sum(e.nbytes for e in events) == stream.expected["bytes_discarded"]


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_each_fault_kind_alone(kind):
    stream = corrupted_stream(random.Random(FAULT_KINDS.index(kind)), 120, 0.5, kinds=(kind,))
    assert stream.faults[kind] > 20
    decoder = SerialDecoder()
    assert frames_of(decode_all(decoder, stream.data, 1000)) == stream.frames
    assert decoder.stats.as_dict() == {k: stream.expected[k] for k in decoder.stats.as_dict()}


@pytest.mark.parametrize("seed", range(4))
def test_random_bytes_between_frames(seed):
    rng = random.Random(seed)
    decoder = SerialDecoder()
    frames, data = [], bytearray()
    for _ in range(150):
        junk = rng.randbytes(rng.randrange(0, 300))
        frame = corrupted_stream(rng, 1, 0).frames[0]
        frames.append(frame)
        data += junk + encode_serial(frame)
    items = decode_all(decoder, bytes(data), 512)
    # a junk run may by chance hold a valid-looking header that swallows a frame only if
    # its CRC-16 matches (p ~ 2^-16 per sync pair); the rescan still recovers the frame
    assert frames_of(items) == frames
    s = decoder.stats
    assert s.bytes_in == s.bytes_accepted + s.bytes_discarded
    assert s.frames_ok == len(frames)


def test_pure_random_input_never_raises_and_accounts_every_byte():
    rng = random.Random(7)
    decoder = SerialDecoder()
    for _ in range(200):
        list(decoder.feed(rng.randbytes(rng.randrange(1, 3000))))
        assert decoder.buffered < MAX_FRAME_LEN
    list(decoder.flush())
    s = decoder.stats
    assert s.bytes_in == s.bytes_accepted + s.bytes_discarded and decoder.buffered == 0


def test_truncated_at_end_of_stream():
    raw = encode_serial(SampleBlock(5, (1, 2, 3)))
    for cut in range(1, len(raw)):
        decoder = SerialDecoder()
        assert list(decoder.feed(raw[:cut])) == [] or cut < 2
        items = list(decoder.flush())
        assert not frames_of(items)
        s = decoder.stats
        assert s.bytes_discarded == cut
        assert s.truncated == (1 if cut >= 2 else 0)


def test_bytes_needed_tracks_the_frame_in_progress():
    raw = encode_serial(SampleBlock(5, (1, 2, 3)))
    decoder = SerialDecoder()
    assert not list(decoder.feed(raw[:3]))
    assert decoder.bytes_needed == 5
    assert not list(decoder.feed(raw[3:10]))
    assert decoder.bytes_needed == len(raw) - 10
    assert list(decoder.feed(raw[10:])) == [SampleBlock(5, (1, 2, 3))]


def test_policies():
    good = encode_serial(SampleBlock(1, (1,)))
    bad = bytearray(good)
    bad[-1] ^= 1
    data = bytes(bad) + good
    assert list(SerialDecoder(ErrorPolicy.IGNORE).feed(data)) == [SampleBlock(1, (1,))]
    counted = list(SerialDecoder(ErrorPolicy.COUNT).feed(data))
    assert counted[0].reason is ErrorReason.BAD_CRC and counted[1] == SampleBlock(1, (1,))
    decoder = SerialDecoder(ErrorPolicy.RAISE)
    with pytest.raises(CrcError) as info:
        list(decoder.feed(data))
    assert isinstance(info.value, ProtocolError) and info.value.event.nbytes == len(good)
    assert list(decoder.feed(b"")) == [SampleBlock(1, (1,))]  # continues after the raise
    assert decoder.stats.bad_crc == 1 and decoder.stats.frames_ok == 1


def test_raise_policy_exception_types():
    from firmware_protocol.testing import _header

    decoder = SerialDecoder(ErrorPolicy.RAISE)
    with pytest.raises(LengthError):
        list(decoder.feed(_header(2, 5000)))
    decoder = SerialDecoder(ErrorPolicy.RAISE)
    list(decoder.feed(encode_serial(SampleBlock(1, (1, 2)))[:12]))
    with pytest.raises(TruncatedError):
        list(decoder.flush())


def test_unknown_type_is_skipped_in_sync():
    from firmware_protocol import crc32c
    from firmware_protocol.testing import _header

    unknown = _header(0x90, 3) + b"abc"
    unknown += crc32c(unknown).to_bytes(4, "little")
    decoder = SerialDecoder()
    items = list(decoder.feed(unknown + encode_serial(SampleBlock(1, (1,)))))
    assert items == [UnknownFrame(0x90, b"abc"), SampleBlock(1, (1,))]
    assert decoder.stats.unknown_type == 1 and decoder.stats.resyncs == 0


def test_unknown_protocol_major_is_dropped_in_sync():
    """SPEC §8: hosts reject a major version they do not know (reported, counted)."""
    from firmware_protocol import DeviceInfo, VersionError

    v2 = encode_serial(DeviceInfo(1, protocol_major=2))
    decoder = SerialDecoder()
    items = list(decoder.feed(v2 + encode_serial(SampleBlock(1, (1,)))))
    assert [getattr(x, "reason", x) for x in items] == [
        ErrorReason.UNSUPPORTED_VERSION,
        SampleBlock(1, (1,)),
    ]
    s = decoder.stats
    assert s.unsupported_version == 1 and s.resyncs == 0 and s.frames_ok == 1
    assert s.bytes_accepted == s.bytes_in and s.bytes_discarded == 0
    assert list(SerialDecoder().feed(encode_serial(DeviceInfo(1, protocol_minor=9)))) == [
        DeviceInfo(1, protocol_minor=9)
    ]
    with pytest.raises(VersionError):
        list(SerialDecoder(ErrorPolicy.RAISE).feed(v2))


def test_longer_fixed_payload_is_accepted_for_extension():
    from firmware_protocol import Output, crc32c
    from firmware_protocol.testing import _header

    out = Output(1, 2, 3, 0.5, 0.25, 1)
    payload = encode_serial(out)[8:-4] + b"\x01\x02\x03\x04"  # a future minor version's tail
    frame = _header(3, len(payload)) + payload
    frame += crc32c(frame).to_bytes(4, "little")
    assert list(SerialDecoder().feed(frame)) == [out]


class FakePort(io.BytesIO):
    """pyserial-like: read(n) plus in_waiting."""

    @property
    def in_waiting(self):
        return min(3, len(self.getbuffer()) - self.tell())


@pytest.mark.parametrize("stream_type", [io.BytesIO, FakePort])
def test_reader_yields_raw_and_parsed(stream_type):
    stream = corrupted_stream(random.Random(11), 80, 0.3)
    reader = SerialReader(stream_type(stream.data), chunk_size=300)
    pairs = list(reader)
    assert b"".join(raw for raw, _ in pairs) == stream.data
    got = frames_of([item for _, item in pairs])
    assert got == stream.frames
    for raw, item in pairs:
        if item in stream.frames and not isinstance(item, DecodeError):
            assert raw == encode_serial(item)
    assert reader.stats.frames_ok == len(stream.frames)


def test_reader_over_a_file(tmp_path):
    stream = corrupted_stream(random.Random(12), 50, 0.2)
    path = tmp_path / "capture.bin"
    path.write_bytes(stream.data)
    with path.open("rb") as f:
        got = frames_of([item for _, item in SerialReader(f, policy=ErrorPolicy.IGNORE)])
    assert got == stream.frames


@pytest.mark.parametrize("seed", range(40))
def test_chunk_boundaries_do_not_change_the_result(seed):
    rng = random.Random(1000 + seed)
    stream = corrupted_stream(rng, 40, fault_rate=0.5)
    decoder = SerialDecoder()
    items, k = [], 0
    while k < len(stream.data):
        size = rng.choice((1, 2, 3, 5, 8, 13, 40, 300))
        items += decoder.feed(stream.data[k : k + size])
        k += size
    items += decoder.flush()
    assert frames_of(items) == stream.frames
    assert decoder.stats.as_dict() == {k: stream.expected[k] for k in decoder.stats.as_dict()}


def test_feed_buffers_even_if_the_iterator_is_not_consumed():
    a, b = SampleBlock(1, (1,)), SampleBlock(2, (2,))
    decoder = SerialDecoder()
    decoder.feed(encode_serial(a))  # result dropped
    assert list(decoder.feed(encode_serial(b))) == [a, b]
