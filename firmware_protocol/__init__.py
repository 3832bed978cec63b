"""accel-rt wire protocol, defined once: frames, CRCs, serial framing, CAN mapping.

The format itself is specified in ``SPEC.md`` (next to this file); ``accel_rt.dbc``,
``vectors.json`` and the C reference ``c/accel_rt_proto.h`` all follow from this package.

Frames (frozen dataclasses, transport-independent)
    ``DeviceInfo``, ``SampleBlock``, ``Output``, ``Health``, ``Request`` (``UnknownFrame``
    for well-formed serial frames of a type this version does not know), with the flag
    and enum types ``SampleStatus``, ``InfoFlags``, ``OutputFlags``, ``HealthState``,
    ``RequestCommand``, ``FrameType``, ``SampleFormat``.

Serial
    ``encode_serial(frame) -> bytes``;
    ``SerialDecoder(policy).feed(data) -> iterator of frames / DecodeError``, ``.flush()``,
    ``.stats`` (DecoderStats), ``.bytes_needed``;
    ``SerialReader(stream, policy=..., chunk_size=4096)``: iterate ``(raw, item)`` over
    anything with ``read(n)`` (pyserial port, file).

CAN / CAN FD
    ``CanLayout(base_id=0x100, extended_id=False)``;
    ``encode_can(frame, counter, layout, fd) -> list[CanFrame]`` (stateless) and
    ``CanEncoder(layout, fd).encode(frame)`` (keeps the E2E counters);
    ``CanFrame(arbitration_id, data, is_fd, is_extended_id)``, ``to_can_message``,
    ``from_can_message``; ``CanDecoder(layout, policy).feed(message) -> list``.
    ``CAN_MESSAGES`` is the message/signal table (each enum/flag signal with its
    ``choices``); ``build_database(layout)`` makes it a cantools Database and
    ``build_dbc(layout)`` its DBC text (with VAL_ tables); ``build_bus_database({name:
    layout})`` a whole multi-sensor bus (since 1.2).

Several sensors (since 1.2)
    Every DeviceInfo, SampleBlock, Output, Health and Request has ``sensor`` (0-255, default
    0: every 1.0/1.1 frame decodes so, and a sensor-0 frame encodes to the 1.1 bytes). Serial:
    a frame of sensor k != 0 has type 0x40 | type and k in header byte 3. CAN: one id block
    (base id) per sensor, ``CanDecoder(layout, sensor=k)`` stamps k on what it decodes;
    ``sensor_base_id(k)`` (0x100 + 0x10 k), ``can_id_blocks_overlap(blocks)``,
    ``check_can_id_blocks(blocks, names)``; ``CanDeviceScanner().feed(message)`` finds the
    base ids of a bus from the DeviceInfo on each block.

Vector (since 1.2)
    ``VectorFrame`` (``VectorFrame.from_estimate(seq, index, accel, cov, ...)``, ``.covariance``,
    ``VectorFlags``): serial type 0x06 through ``encode_serial``/``SerialDecoder``; CAN: 8
    classic messages on the Vector block (``encode_can(v, counter, DEFAULT_VECTOR_LAYOUT)``,
    ``CanVectorDecoder(layout)``; ``VECTOR_MESSAGES``; default vector base id 0x1F0).

Errors
    ``ErrorPolicy.IGNORE | COUNT (default) | RAISE``; ``DecodeError(reason, nbytes,
    detail)`` events; ``ProtocolError`` and its subclasses ``CrcError``, ``HeaderError``,
    ``LengthError``, ``TruncatedError``, ``UnknownTypeError``, ``SkippedBytesError``,
    ``CounterError``, ``IncompleteError``, ``VersionError`` (a DeviceInfo of an unknown
    protocol major version: dropped, counted as ``unsupported_version``). Under the default
    policy no input raises.

Counters
    ``SampleIndexTracker(bits)`` unwraps 32-bit (serial) or 16-bit (CAN) sample indices
    and counts gaps, lost samples and duplicates.

CRCs
    ``crc16_ccitt_false``, ``crc32c``, ``crc8_autosar`` (crcmod C extension), with
    ``CRC_CHECK_VALUES`` and ``crc_extension_in_use()``.

Versions
    ``PROTOCOL_MAJOR.PROTOCOL_MINOR`` = 1.2: sensor ids and the Vector frame (1.1: the
    Output flag ``MODEL_MISMATCH`` and ``Health.windows_mismatch``, None for a 1.0 frame);
    ``vectors_1.0.json`` and ``vectors_1.1.json`` keep the golden vectors of those versions
    (``vectors.load_previous_vectors()``, ``vectors.load_vectors_of("1.1")``).

Example::

    from firmware_protocol import SampleBlock, SerialDecoder, encode_serial
    wire = encode_serial(SampleBlock(first_index=0, angles=(1, -2, 3)))
    for item in SerialDecoder().feed(wire):
        print(item)
"""

from pathlib import Path

from .can_codec import (
    CAN_MESSAGES,
    DEFAULT_BASE_ID,
    DEFAULT_LAYOUT,
    DEFAULT_VECTOR_BASE_ID,
    DEFAULT_VECTOR_LAYOUT,
    VECTOR_MESSAGES,
    CanDecoder,
    CanDeviceScanner,
    CanEncoder,
    CanFrame,
    CanLayout,
    CanMessageSpec,
    CanSignal,
    CanVectorDecoder,
    can_id_blocks_overlap,
    check_can_id_blocks,
    e2e_crc,
    encode_can,
    from_can_message,
    sensor_base_id,
    to_can_message,
)
from .crc import (
    CRC_CHECK_INPUT,
    CRC_CHECK_VALUES,
    crc8_autosar,
    crc16_ccitt_false,
    crc32c,
    crc_extension_in_use,
)
from .dbc import DBC_PATH, build_bus_database, build_database, build_dbc
from .errors import (
    CanDecoderStats,
    CounterError,
    CrcError,
    DecodeError,
    DecoderStats,
    ErrorPolicy,
    ErrorReason,
    HeaderError,
    IncompleteError,
    LengthError,
    ProtocolError,
    SkippedBytesError,
    TruncatedError,
    UnknownTypeError,
    VersionError,
)
from .frames import (
    CAN_FD_SAMPLES,
    CORRELATION_SCALE,
    DEFAULT_ANGLE_LSB_FRAD,
    DEFAULT_SAMPLE_INTERVAL_NS,
    MAX_SENSOR,
    MAX_SERIAL_SAMPLES,
    OUTPUT_FLAGS_MASK,
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    SENSOR_TYPE_BIT,
    VECTOR_FLAGS_MASK,
    VECTOR_MAX_SENSORS,
    DeviceInfo,
    Frame,
    FrameType,
    Health,
    HealthState,
    InfoFlags,
    Output,
    OutputFlags,
    Request,
    RequestCommand,
    SampleBlock,
    SampleFormat,
    SampleStatus,
    UnknownFrame,
    VectorFlags,
    VectorFrame,
)
from .sequence import IndexUpdate, SampleIndexTracker
from .serial_codec import (
    HEADER_LEN,
    MAX_FRAME_LEN,
    MAX_PAYLOAD_LEN,
    SENSOR_FRAME_TYPES,
    SYNC,
    SerialDecoder,
    SerialReader,
    encode_serial,
    frame_sensor,
)

PACKAGE_DIR = Path(__file__).parent
SPEC_PATH = PACKAGE_DIR / "SPEC.md"
VECTORS_PATH = PACKAGE_DIR / "vectors.json"
C_HEADER_PATH = PACKAGE_DIR / "c" / "accel_rt_proto.h"

__all__ = [
    # frames
    "DeviceInfo", "SampleBlock", "Output", "Health", "Request", "UnknownFrame", "Frame",
    "FrameType", "SampleFormat", "SampleStatus", "InfoFlags", "OutputFlags", "HealthState",
    "RequestCommand", "OUTPUT_FLAGS_MASK", "PROTOCOL_MAJOR", "PROTOCOL_MINOR",
    "DEFAULT_ANGLE_LSB_FRAD", "DEFAULT_SAMPLE_INTERVAL_NS", "MAX_SERIAL_SAMPLES", "CAN_FD_SAMPLES",
    "VectorFrame", "VectorFlags", "VECTOR_FLAGS_MASK", "VECTOR_MAX_SENSORS", "CORRELATION_SCALE",
    "MAX_SENSOR", "SENSOR_TYPE_BIT",
    # serial
    "encode_serial", "SerialDecoder", "SerialReader", "SYNC", "HEADER_LEN",
    "MAX_PAYLOAD_LEN", "MAX_FRAME_LEN", "SENSOR_FRAME_TYPES", "frame_sensor",
    # CAN
    "CanLayout", "DEFAULT_LAYOUT", "DEFAULT_BASE_ID", "CanFrame", "CanEncoder", "CanDecoder",
    "encode_can", "to_can_message", "from_can_message", "e2e_crc", "CAN_MESSAGES",
    "CanMessageSpec", "CanSignal", "build_dbc", "build_database", "DBC_PATH",
    "DEFAULT_VECTOR_BASE_ID", "DEFAULT_VECTOR_LAYOUT", "VECTOR_MESSAGES", "CanVectorDecoder",
    "CanDeviceScanner", "build_bus_database",
    "can_id_blocks_overlap", "check_can_id_blocks", "sensor_base_id",
    # errors and counters
    "ErrorPolicy", "ErrorReason", "DecodeError", "ProtocolError", "CrcError", "HeaderError",
    "LengthError", "TruncatedError", "UnknownTypeError", "SkippedBytesError", "CounterError",
    "IncompleteError", "VersionError", "DecoderStats", "CanDecoderStats", "SampleIndexTracker",
    "IndexUpdate",
    # CRCs
    "crc16_ccitt_false", "crc32c", "crc8_autosar", "CRC_CHECK_INPUT", "CRC_CHECK_VALUES",
    "crc_extension_in_use",
    # files
    "PACKAGE_DIR", "SPEC_PATH", "VECTORS_PATH", "C_HEADER_PATH",
]  # fmt: skip
