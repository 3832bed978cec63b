"""Serial framing: encoder, push decoder and stream reader.

Frame = header (8) + payload (0..MAX_PAYLOAD_LEN) + CRC-32C (4), all little-endian::

    0  2  sync 0xA5 0x5A
    2  1  frame type (FrameType; | SENSOR_TYPE_BIT 0x40: byte 3 is the sensor id, since 1.2)
    3  1  sensor id when the type has bit 6 set (0x41-0x45), else reserved: sent 0, ignored
    4  2  payload length L
    6  2  CRC-16/CCITT-FALSE over bytes 0..5
    8  L  payload
    8+L 4 CRC-32C over bytes 0..7+L

The header CRC rejects a corrupted length at once, so a bad length never makes the decoder
wait for bytes that are not coming; the frame CRC covers everything. After any rejection
the decoder rescans from the next possible sync, so every intact frame is recovered.

Several sensors on one link (since 1.2): a frame of sensor k != 0 has type 0x40 | type and
k in header byte 3 (both CRCs cover it); sensor 0 keeps the plain types with byte 3 = 0,
so its frames are byte for byte those of 1.1, and a 1.1 receiver skips the other sensors'
frames as unknown types instead of mixing them into sensor 0's stream.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from typing import Any, Protocol

from .crc import crc16_ccitt_false, crc32c
from .errors import (
    EXCEPTION_BY_REASON,
    DecodeError,
    DecoderStats,
    ErrorPolicy,
    ErrorReason,
)
from .frames import (
    CORRELATION_SCALE,
    MAX_SERIAL_SAMPLES,
    OUTPUT_FLAGS_MASK,
    PROTOCOL_MAJOR,
    SENSOR_TYPE_BIT,
    VECTOR_FLAGS_MASK,
    VECTOR_MAX_SENSORS,
    DeviceInfo,
    Frame,
    FrameType,
    Health,
    Output,
    Request,
    SampleBlock,
    SampleFormat,
    UnknownFrame,
    VectorFlags,
    VectorFrame,
)

__all__ = [
    "SYNC",
    "HEADER_LEN",
    "CRC_LEN",
    "MAX_PAYLOAD_LEN",
    "MAX_FRAME_LEN",
    "encode_serial",
    "SerialDecoder",
    "SerialReader",
    "parse_payload",
    "SENSOR_FRAME_TYPES",
    "frame_sensor",
]

SYNC = b"\xa5\x5a"
HEADER_LEN = 8
CRC_LEN = 4
SAMPLES_HEADER_LEN = 12
MAX_PAYLOAD_LEN = SAMPLES_HEADER_LEN + 4 * MAX_SERIAL_SAMPLES  # 1036
MAX_FRAME_LEN = HEADER_LEN + MAX_PAYLOAD_LEN + CRC_LEN  # 1048

#: Serial-only status bit: device_time_us is meaningful.
STATUS_TIME_VALID = 0x08

_SYNC0 = SYNC[0]
_HEAD6 = struct.Struct("<2sBBH")
_HEADER = struct.Struct("<2sBBHH")
_U32 = struct.Struct("<I")
_INFO = struct.Struct("<BBBBIIII")  # 20 bytes
_SAMPLES_HDR = struct.Struct("<BBHII")  # 12 bytes
_OUTPUT = struct.Struct("<IIqffB3x")  # 28 bytes
_HEALTH = struct.Struct("<B3x7I")  # 32 bytes (1.0)
_HEALTH_MISMATCH = struct.Struct("<I")  # since 1.1: appended at offset 32 (36 bytes)
_REQUEST = struct.Struct("<B3x")  # 4 bytes
# since 1.2: sequence, sample index, a_xyz, sigma_xyz, rho_xy/yz/zx, flags, isolated sensor,
# parity norm, sensor mask, reference sensor, 1 reserved byte (60 bytes, SPEC.md §3.3)
_VECTOR = struct.Struct("<II3q3f3hBBfHBx")

#: Frame types that carry a sensor id in header byte 3 (0x41-0x45, since 1.2).
SENSOR_FRAME_TYPES = frozenset(
    int(t) | SENSOR_TYPE_BIT
    for t in (FrameType.DEVICE_INFO, FrameType.SAMPLES, FrameType.OUTPUT, FrameType.HEALTH,
              FrameType.REQUEST)
)  # fmt: skip
_SENSOR_LO, _SENSOR_HI = min(SENSOR_FRAME_TYPES), max(SENSOR_FRAME_TYPES)

#: Smallest valid payload per known type. Longer payloads of fixed-layout types are
#: accepted and their tail ignored (a later minor version may append fields).
MIN_PAYLOAD_LEN = {
    FrameType.DEVICE_INFO: _INFO.size,
    FrameType.SAMPLES: SAMPLES_HEADER_LEN + 4,
    FrameType.OUTPUT: _OUTPUT.size,
    FrameType.HEALTH: _HEALTH.size,
    FrameType.REQUEST: _REQUEST.size,
    FrameType.VECTOR: _VECTOR.size,
}
# the sensor variants (0x41-0x45) have the payloads of their plain types
_MIN_LEN = {int(k): v for k, v in MIN_PAYLOAD_LEN.items()}
_MIN_LEN.update({t: _MIN_LEN[t ^ SENSOR_TYPE_BIT] for t in SENSOR_FRAME_TYPES})

# One precompiled Struct per sample count: unpacking a block is a single C call.
_ANGLES = [struct.Struct(f"<{n}i") for n in range(MAX_SERIAL_SAMPLES + 1)]


def _frame(frame_type: int, payload: bytes, sensor: int = 0) -> bytes:
    # sensor 0 keeps the 1.1 bytes; any other sensor takes the type's sensor variant
    if sensor:
        head = _HEAD6.pack(SYNC, frame_type | SENSOR_TYPE_BIT, sensor, len(payload))
    else:
        head = _HEAD6.pack(SYNC, frame_type, 0, len(payload))
    head += crc16_ccitt_false(head).to_bytes(2, "little")
    body = head + payload
    return body + crc32c(body).to_bytes(4, "little")


def encode_serial(frame: Frame) -> bytes:
    """Encode one frame as a complete serial frame (sync to CRC).

    Raises ValueError when a field does not fit its wire type (e.g. more than
    MAX_SERIAL_SAMPLES samples, an angle outside int32). A frame of ``sensor`` k != 0 is
    sent with type 0x40 | type and k in header byte 3; sensor 0 as in 1.1.

    Examples
    --------
    >>> from firmware_protocol import SampleBlock
    >>> frame = encode_serial(SampleBlock(7, (1, -2, 3), 1))
    >>> len(frame), frame[:2].hex()  # 8-byte header, 12 + 4·3 payload, CRC-32C
    (36, 'a55a')
    """
    try:
        if type(frame) is SampleBlock:
            n = len(frame.angles)
            if n > MAX_SERIAL_SAMPLES:
                raise ValueError(f"{n} samples > MAX_SERIAL_SAMPLES = {MAX_SERIAL_SAMPLES}")
            status = frame.status
            time_us = 0
            if frame.device_time_us is not None:
                status |= STATUS_TIME_VALID
                time_us = frame.device_time_us
            payload = _SAMPLES_HDR.pack(SampleFormat.I32, status, n, frame.first_index, time_us)
            return _frame(FrameType.SAMPLES, payload + _ANGLES[n].pack(*frame.angles), frame.sensor)
        if type(frame) is DeviceInfo:
            payload = _INFO.pack(
                frame.protocol_major,
                frame.protocol_minor,
                frame.sample_format,
                frame.flags,
                frame.device_serial,
                frame.sample_interval_ns,
                frame.angle_lsb_frad,
                frame.next_sample_index,
            )
            return _frame(FrameType.DEVICE_INFO, payload, frame.sensor)
        if type(frame) is Output:
            payload = _OUTPUT.pack(
                frame.sequence,
                frame.sample_index,
                frame.acceleration_nms2,
                frame.sigma,
                frame.amplitude,
                frame.flags,
            )
            return _frame(FrameType.OUTPUT, payload, frame.sensor)
        if type(frame) is Health:
            payload = _HEALTH.pack(
                frame.state,
                frame.frames_ok,
                frame.crc_failures,
                frame.resyncs,
                frame.gaps,
                frame.samples_lost,
                frame.duplicates,
                frame.resets,
            )
            if frame.windows_mismatch is not None:
                payload += _HEALTH_MISMATCH.pack(frame.windows_mismatch)
            return _frame(FrameType.HEALTH, payload, frame.sensor)
        if type(frame) is Request:
            return _frame(FrameType.REQUEST, _REQUEST.pack(frame.command), frame.sensor)
        if type(frame) is VectorFrame:
            payload = _VECTOR.pack(
                frame.sequence, frame.sample_index, *frame.acceleration_nms2, *frame.sigma,
                *frame.correlation, frame.flags,
                0 if frame.isolated_sensor is None else frame.isolated_sensor,
                frame.parity_norm, frame.sensor_mask, frame.reference_sensor,
            )  # fmt: skip
            return _frame(FrameType.VECTOR, payload)
    except struct.error as exc:
        raise ValueError(f"{type(frame).__name__}: {exc}") from exc
    raise TypeError(f"not a protocol frame: {frame!r}")


def parse_payload(ftype: int, buf: bytearray, start: int, length: int) -> Any:
    """Payload -> frame, or (ErrorReason, detail) when the payload is unusable.

    The payload of frame type ``ftype`` is ``buf[start : start + length]`` (the bytes
    after the 8-byte header, before the CRC); public for bulk decoders that find and
    check frames themselves (``accel_rt.replay.decode``). The header must precede the
    payload in ``buf``: a sensor variant (0x41-0x45) reads its sensor id from header byte 3,
    ``buf[start - 5]``."""
    sensor = 0
    if ftype & 0x40 and ftype <= 0x45:  # 0x41-0x45 (literals: this is the per-frame hot path)
        sensor = buf[start - 5]
        ftype ^= 0x40
    if ftype == FrameType.SAMPLES:
        fmt, status, count, first, time_us = _SAMPLES_HDR.unpack_from(buf, start)
        if fmt != SampleFormat.I32:
            return ErrorReason.UNKNOWN_TYPE, f"sample format {fmt}"
        if count == 0 or count > MAX_SERIAL_SAMPLES or length != SAMPLES_HEADER_LEN + 4 * count:
            return ErrorReason.BAD_LENGTH, f"{count} samples in a {length}-byte payload"
        angles = _ANGLES[count].unpack_from(buf, start + SAMPLES_HEADER_LEN)
        return SampleBlock(
            first, angles, status & 0x07, time_us if status & STATUS_TIME_VALID else None, sensor
        )
    if ftype == FrameType.DEVICE_INFO:
        major, minor, fmt, flags, serial, interval, lsb, next_index = _INFO.unpack_from(buf, start)
        if major != PROTOCOL_MAJOR:
            return ErrorReason.UNSUPPORTED_VERSION, f"protocol major {major}"
        if interval == 0 or lsb == 0:
            return ErrorReason.BAD_LENGTH, "zero sample interval or angle LSB"
        return DeviceInfo(serial, interval, lsb, fmt, flags, next_index, major, minor, sensor)
    if ftype == FrameType.OUTPUT:
        seq, index, accel, sigma, amplitude, flags = _OUTPUT.unpack_from(buf, start)
        return Output(seq, index, accel, sigma, amplitude, flags & OUTPUT_FLAGS_MASK, sensor)
    if ftype == FrameType.HEALTH:
        state, *counters = _HEALTH.unpack_from(buf, start)
        mismatch = None  # a 1.0 payload (32 bytes) has no counter
        if length >= _HEALTH.size + _HEALTH_MISMATCH.size:
            mismatch = _HEALTH_MISMATCH.unpack_from(buf, start + _HEALTH.size)[0]
        return Health(state & 0x0F, *counters, mismatch, sensor)
    if ftype == FrameType.REQUEST:
        return Request(_REQUEST.unpack_from(buf, start)[0], sensor)
    if ftype == FrameType.VECTOR:
        (seq, index, ax, ay, az, sx, sy, sz, rxy, ryz, rzx, flags, isolated, parity, mask,
         ref) = _VECTOR.unpack_from(buf, start)  # fmt: skip
        if not all(-CORRELATION_SCALE <= r <= CORRELATION_SCALE for r in (rxy, ryz, rzx)):
            return ErrorReason.BAD_LENGTH, "Vector correlation -32768 (outside [-1, 1])"
        flags &= VECTOR_FLAGS_MASK
        if flags & VectorFlags.ISOLATED and isolated >= VECTOR_MAX_SENSORS:
            return ErrorReason.BAD_LENGTH, f"Vector isolated sensor {isolated} > 15"
        return VectorFrame(
            seq, index, (ax, ay, az), (sx, sy, sz), (rxy, ryz, rzx), parity, mask, ref,
            isolated if flags & VectorFlags.ISOLATED else None, flags,
        )  # fmt: skip
    return UnknownFrame(ftype, bytes(buf[start : start + length]))


def frame_sensor(frame: bytes | bytearray | memoryview) -> int:
    """The sensor id of a complete serial frame (header byte 3 of a sensor variant, else 0);
    no CRC check."""
    return frame[3] if _SENSOR_LO <= frame[2] <= _SENSOR_HI else 0


_NEED_MORE = -2


class SerialDecoder:
    """Push decoder for the serial byte stream (pymavlink style).

    ``feed(data)`` appends bytes and returns an iterator over the frames completed so far
    (``DeviceInfo``, ``SampleBlock``, ``Output``, ``Health``, ``Request``, ``UnknownFrame``)
    and, under ``ErrorPolicy.COUNT``, ``DecodeError`` events. Iterate it fully before the
    next call. ``flush()`` ends the stream: buffered bytes are reported as truncated.

    Memory is bounded: the buffer never holds more than MAX_FRAME_LEN - 1 bytes between
    calls, plus the chunk being fed. Counters are in ``stats`` (DecoderStats).

    Examples
    --------
    >>> from firmware_protocol import SampleBlock, encode_serial
    >>> data = encode_serial(SampleBlock(7, (1, -2, 3), 1))
    >>> dec = SerialDecoder()
    >>> list(dec.feed(data[:5])), list(dec.feed(data[5:]))  # bytes in any pieces
    ([], [SampleBlock(first_index=7, angles=(1, -2, 3), status=1, device_time_us=None, sensor=0)])
    """

    def __init__(self, policy: ErrorPolicy = ErrorPolicy.COUNT) -> None:
        self.policy = policy
        self.stats = DecoderStats()
        self._buf = bytearray()
        self._pos = 0
        self._aligned = True
        self._needed = HEADER_LEN

    @property
    def buffered(self) -> int:
        """Bytes held for an incomplete frame."""
        return len(self._buf) - self._pos

    @property
    def bytes_needed(self) -> int:
        """Bytes still missing for the frame in progress (at least 1)."""
        return max(1, self._needed)

    def mark_aligned(self) -> None:
        """The stream is frame-aligned here: a bulk decoder decoded the frames before this
        point and hands the rest to this decoder, so the next rejection counts as a resync,
        as it would after a frame this decoder decoded itself."""
        self._aligned = True

    def reset(self) -> None:
        """Drop buffered bytes (counted as skipped) and keep the counters."""
        dropped = self.buffered
        self.stats.bytes_discarded += dropped
        self.stats.bytes_skipped += dropped
        self._buf.clear()
        self._pos = 0
        self._needed = HEADER_LEN

    def feed(self, data: bytes | bytearray | memoryview) -> Iterator[Any]:
        """Add bytes; yield decoded frames and (policy COUNT) DecodeError events.

        The bytes are buffered at once; decoding happens as the iterator is consumed, and
        whatever is not consumed is decoded by the next call.
        """
        self._append(data)
        return self._drain(want_raw=False, final=False)

    def flush(self) -> Iterator[Any]:
        """End of stream: decode what is complete, report the rest as truncated."""
        return self._drain(want_raw=False, final=True)

    def _append(self, data: Any) -> None:
        if data:
            self._buf += data
            self.stats.bytes_in += len(data)

    def _reject(self, reason: ErrorReason, nbytes: int, detail: str, resync: bool) -> Any:
        stats = self.stats
        stats.bytes_discarded += nbytes
        if reason is ErrorReason.SKIPPED:
            stats.bytes_skipped += nbytes
        elif reason is ErrorReason.BAD_CRC:
            stats.bad_crc += 1
        elif reason is ErrorReason.BAD_HEADER:
            stats.bad_header += 1
        elif reason is ErrorReason.BAD_LENGTH:
            stats.bad_length += 1
        elif reason is ErrorReason.TRUNCATED:
            stats.truncated += 1
        elif reason is ErrorReason.UNKNOWN_TYPE:
            stats.unknown_type += 1
        elif reason is ErrorReason.UNSUPPORTED_VERSION:
            stats.unsupported_version += 1
        if resync and self._aligned:
            stats.resyncs += 1
            self._aligned = False
        if self.policy is ErrorPolicy.IGNORE:
            return None
        event = DecodeError(reason, nbytes, detail)
        if self.policy is ErrorPolicy.RAISE:
            raise EXCEPTION_BY_REASON[reason](event)
        return event

    def _inner_header(self, start: int, end: int, final: bool) -> int:
        """Offset of the first valid header starting in [start, end), -1 if none,
        _NEED_MORE if a candidate's header is not complete yet."""
        buf = self._buf
        n = len(buf)
        while True:
            q = buf.find(SYNC, start, end + 1)
            if q < 0:
                # a first sync byte as the last byte so far may be the next frame's start
                if not final and end + 1 >= n and n - 1 >= start and buf[n - 1] == _SYNC0:
                    return _NEED_MORE
                return -1
            if q + HEADER_LEN > n:
                return q if final else _NEED_MORE
            if crc16_ccitt_false(buf[q : q + 6]) == _HEADER.unpack_from(buf, q)[4]:
                return q
            start = q + 1

    def _drain(self, want_raw: bool, final: bool) -> Iterator[Any]:
        buf = self._buf
        stats = self.stats
        policy_yields = self.policy is not ErrorPolicy.IGNORE
        while True:
            pos = self._pos
            n = len(buf)
            idx = buf.find(SYNC, pos)
            if idx < 0:
                # Keep a trailing first sync byte: its partner may arrive next.
                end = n - 1 if (not final and n > pos and buf[n - 1] == _SYNC0) else n
                self._needed = HEADER_LEN
                if end > pos:
                    self._pos = end
                    ev = self._reject(ErrorReason.SKIPPED, end - pos, "no sync", True)
                    if policy_yields:
                        yield (bytes(buf[pos:end]), ev) if want_raw else ev
                break
            if idx > pos:
                self._pos = idx
                ev = self._reject(ErrorReason.SKIPPED, idx - pos, "bytes before sync", True)
                if policy_yields:
                    yield (bytes(buf[pos:idx]), ev) if want_raw else ev
                pos = idx
            if n - pos < HEADER_LEN:
                if final:
                    self._pos = n
                    ev = self._reject(ErrorReason.TRUNCATED, n - pos, "partial header", True)
                    if policy_yields:
                        yield (bytes(buf[pos:n]), ev) if want_raw else ev
                    continue
                self._needed = HEADER_LEN - (n - pos)
                break
            _, ftype, _, length, header_crc = _HEADER.unpack_from(buf, pos)
            if crc16_ccitt_false(buf[pos : pos + 6]) != header_crc:
                self._pos = pos + 2
                ev = self._reject(ErrorReason.BAD_HEADER, 2, "header CRC", True)
                if policy_yields:
                    yield (bytes(buf[pos : pos + 2]), ev) if want_raw else ev
                continue
            if length > MAX_PAYLOAD_LEN or length < _MIN_LEN.get(ftype, 0):
                self._pos = pos + HEADER_LEN
                ev = self._reject(
                    ErrorReason.BAD_LENGTH, HEADER_LEN, f"type {ftype} length {length}", True
                )
                if policy_yields:
                    yield (bytes(buf[pos : pos + HEADER_LEN]), ev) if want_raw else ev
                continue
            end = pos + HEADER_LEN + length + CRC_LEN
            if end > n:
                if final:
                    # Cut by the end of the stream; frames that start inside its declared
                    # span are still recovered.
                    q = self._inner_header(pos + 1, n, final)
                    stop = q if q >= 0 else n
                    self._pos = stop
                    ev = self._reject(ErrorReason.TRUNCATED, stop - pos, "end of stream", True)
                    if policy_yields:
                        yield (bytes(buf[pos:stop]), ev) if want_raw else ev
                    continue
                self._needed = end - n
                break
            crc_at = end - CRC_LEN
            if crc32c(buf[pos:crc_at]) != _U32.unpack_from(buf, crc_at)[0]:
                q = self._inner_header(pos + 1, end, final)
                if q == _NEED_MORE:
                    self._needed = 1
                    break
                if q >= 0:
                    reason, stop, detail = ErrorReason.TRUNCATED, q, "cut by next frame"
                else:
                    reason, stop, detail = ErrorReason.BAD_CRC, end, f"type {ftype} CRC-32C"
                self._pos = stop
                ev = self._reject(reason, stop - pos, detail, True)
                if policy_yields:
                    yield (bytes(buf[pos:stop]), ev) if want_raw else ev
                continue
            item = parse_payload(ftype, buf, pos + HEADER_LEN, length)
            self._pos = end
            if type(item) is tuple:
                reason, detail = item
                if reason is ErrorReason.UNKNOWN_TYPE or reason is ErrorReason.UNSUPPORTED_VERSION:
                    # well-formed, just not for this version: the stream stays in sync
                    stats.bytes_accepted += end - pos
                    stats.bytes_discarded -= end - pos  # _reject adds it back: net accepted
                ev = self._reject(reason, end - pos, detail, False)
                if policy_yields:
                    yield (bytes(buf[pos:end]), ev) if want_raw else ev
                continue
            stats.bytes_accepted += end - pos
            self._aligned = True
            if type(item) is UnknownFrame:
                ev = self._reject(ErrorReason.UNKNOWN_TYPE, 0, f"frame type {ftype}", False)
                if self.policy is ErrorPolicy.IGNORE:
                    continue
            else:
                stats.frames_ok += 1
                if type(item) is SampleBlock:
                    stats.samples_ok += len(item.angles)
            yield (bytes(buf[pos:end]), item) if want_raw else item
        if self._pos:
            del buf[: self._pos]
            self._pos = 0


class _Readable(Protocol):
    def read(self, size: int = ..., /) -> bytes: ...


class SerialReader:
    """Iterate over (raw_bytes, item) read from anything with ``read(n)`` (pyubx2 style).

    ``stream`` can be a pyserial port, a file opened "rb", a socket file, io.BytesIO.
    ``item`` is a frame or, under ErrorPolicy.COUNT, a DecodeError for the discarded
    ``raw_bytes``. Iteration ends when ``read`` returns no bytes (end of file, or a serial
    timeout) unless ``stop_at_eof`` is False. For ports exposing ``in_waiting`` it reads
    only what is waiting or needed, so it never blocks longer than necessary.
    """

    def __init__(
        self,
        stream: _Readable,
        *,
        policy: ErrorPolicy = ErrorPolicy.COUNT,
        chunk_size: int = 4096,
        stop_at_eof: bool = True,
    ) -> None:
        self.stream = stream
        self.decoder = SerialDecoder(policy)
        self.chunk_size = chunk_size
        self.stop_at_eof = stop_at_eof

    @property
    def stats(self) -> DecoderStats:
        return self.decoder.stats

    def __iter__(self) -> Iterator[tuple[bytes, Any]]:
        decoder = self.decoder
        has_in_waiting = hasattr(self.stream, "in_waiting")
        while True:
            size = self.chunk_size
            if has_in_waiting:
                waiting = self.stream.in_waiting  # type: ignore[attr-defined]
                size = max(1, min(self.chunk_size, max(decoder.bytes_needed, waiting)))
            data = self.stream.read(size)
            if not data:
                if self.stop_at_eof:
                    yield from decoder._drain(want_raw=True, final=True)
                    return
                continue
            decoder._append(data)
            yield from decoder._drain(want_raw=True, final=False)
