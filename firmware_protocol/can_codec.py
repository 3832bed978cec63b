"""CAN and CAN FD mapping: message table, E2E protection, encoder and decoder.

Every CAN message is little-endian (DBC "Intel") and starts with the E2E header::

    byte 0      CRC-8/AUTOSAR over DataID || bytes 1..len-1 (DataID = id offset, one byte)
    byte 1 b0-3 E2E counter, +1 (mod 16) per logical frame on that id (every sample
                message is a logical frame of its own), 0 after the sender's reset
    byte 1 b4-7 message-specific flags

Identifiers are ``base_id + offset``. Logical frames that do not fit 8 bytes (DeviceInfo,
Output, Health) are split over several classic messages sent back to back in offset
order with the same counter; the decoder reassembles them (in any order: it groups the
parts by counter). Health has an optional third part (since 1.1), ART_HealthModel, that
ART_HealthSamples announces with its ModelPart bit. Samples go one per classic
message or 1..CAN_FD_SAMPLES per 64-byte FD message. An Output acceleration outside
int48 is sent saturated, with the Fault flag set. The table ``CAN_MESSAGES`` is the single
source of the layouts: the codec, the DBC file and SPEC.md's tables come from it.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, NamedTuple

from .crc import crc8_autosar
from .errors import (
    EXCEPTION_BY_REASON,
    CanDecoderStats,
    DecodeError,
    ErrorPolicy,
    ErrorReason,
)
from .frames import (
    CAN_FD_SAMPLES,
    CORRELATION_SCALE,
    PROTOCOL_MAJOR,
    VECTOR_MAX_SENSORS,
    DeviceInfo,
    Frame,
    Health,
    HealthState,
    Output,
    OutputFlags,
    Request,
    RequestCommand,
    SampleBlock,
    SampleFormat,
    VectorFlags,
    VectorFrame,
)

__all__ = [
    "DEFAULT_BASE_ID",
    "DEFAULT_LAYOUT",
    "CanSignal",
    "CanMessageSpec",
    "CAN_MESSAGES",
    "CanLayout",
    "CanFrame",
    "BOOT_BIT",
    "MODEL_PART_BIT",
    "CanEncoder",
    "CanDecoder",
    "encode_can",
    "to_can_message",
    "from_can_message",
    "e2e_crc",
    "DEFAULT_VECTOR_BASE_ID",
    "DEFAULT_VECTOR_LAYOUT",
    "VECTOR_MESSAGES",
    "VECTOR_DATA_ID_BASE",
    "OFFSET_SPAN",
    "CanVectorDecoder",
    "CanDeviceScanner",
    "can_id_blocks_overlap",
    "check_can_id_blocks",
    "sensor_base_id",
]

DEFAULT_BASE_ID = 0x100


@dataclass(frozen=True, slots=True)
class CanSignal:
    """One DBC signal: Intel bit position, width, raw type, scale and unit; ``choices``:
    the value table of an enum or flag signal ((raw value, name) pairs; the DBC's VAL_)."""

    name: str
    start: int
    length: int
    signed: bool = False
    is_float: bool = False
    scale: float = 1
    unit: str = ""
    comment: str = ""
    choices: tuple[tuple[int, str], ...] = ()
    #: raw (lo, hi) when narrower than the bit width (the DBC's range); None: the full width
    raw_range: tuple[int, int] | None = None

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1


@dataclass(frozen=True, slots=True)
class CanMessageSpec:
    """One CAN message: id offset, payload length, FD or classic, sender, signals."""

    name: str
    offset: int
    length: int
    is_fd: bool
    sender: str
    signals: tuple[CanSignal, ...]
    comment: str = ""
    #: E2E DataID; None: the id offset (every sensor-block message). The Vector block's
    #: messages (since 1.2) use 0x20 + offset, so a message read under the wrong kind of
    #: block fails its CRC.
    data_id: int | None = None

    def signal(self, name: str) -> CanSignal:
        return next(s for s in self.signals if s.name == name)

    @property
    def e2e_id(self) -> int:
        """The DataID byte the E2E CRC starts with."""
        return self.offset if self.data_id is None else self.data_id


_E2E = (
    CanSignal("E2E_CRC", 0, 8, comment="CRC-8/AUTOSAR over DataID (id offset) and bytes 1..len-1"),
    CanSignal("E2E_Counter", 8, 4, comment="+1 mod 16 per logical frame"),
)


def _flag(name: str, start: int, clear: str, set_: str, comment: str = "") -> CanSignal:
    """A one-bit flag with its value table (0 = ``clear``, 1 = ``set_``)."""
    return CanSignal(name, start, 1, comment=comment, choices=((0, clear), (1, set_)))


def _enum(cls: type) -> tuple[tuple[int, str], ...]:
    """The value table of a protocol enum: its members by value."""
    return tuple((int(m), m.name) for m in cls)


_STATUS = (
    _flag("Valid", 12, "Invalid", "Valid", "samples are valid"),
    _flag("Saturated", 13, "InRange", "Saturated", "sensor saturated"),
    _flag("SensorFault", 14, "Ok", "SensorFault", "sensor fault"),
    CanSignal("FirstSampleIndex", 16, 16, comment="low 16 bits of the first sample's index"),
)


def _angle(k: int, start: int) -> CanSignal:
    return CanSignal(
        f"Angle{k}", start, 32, signed=True, scale=1e-9, unit="rad",
        comment="angle counts; scale assumes the default 1 nrad LSB (see DeviceInfo)",
    )  # fmt: skip


SAMPLES = CanMessageSpec(
    "ART_Samples", 0x00, 8, False, "SENSOR", _E2E + _STATUS + (_angle(0, 32),),
    "One angle sample (classic CAN).",
)  # fmt: skip
SAMPLES_FD = CanMessageSpec(
    "ART_SamplesFd", 0x01, 64, True, "SENSOR",
    _E2E + _STATUS
    + (CanSignal("SampleCount", 32, 8, comment="used angle slots, 1..14"),)
    + tuple(_angle(k, 64 + 32 * k) for k in range(CAN_FD_SAMPLES)),
    "Up to 14 consecutive angle samples (CAN FD, 64 bytes).",
)  # fmt: skip
OUTPUT_ACCEL = CanMessageSpec(
    "ART_OutputAccel", 0x02, 8, False, "HOST",
    _E2E + (
        _flag("WarmingUp", 12, "WindowFull", "WarmingUp"),
        _flag("Tracking", 13, "NotTracking", "Tracking"),
        _flag("GapDegraded", 14, "NoGap", "GapDegraded"),
        _flag("Fault", 15, "Ok", "Fault"),
        CanSignal("Acceleration", 16, 48, signed=True, scale=1e-9, unit="m/s^2"),
    ),
    "Compensated output, part 1 of 3.",
)  # fmt: skip
OUTPUT_QUALITY = CanMessageSpec(
    "ART_OutputQuality", 0x03, 8, False, "HOST",
    _E2E + (
        _flag("ModelMismatch", 12, "Consistent", "ModelMismatch",
              "window chi-square beyond the configured tail probability: sigma not trustworthy"),
        CanSignal("Sigma", 16, 32, is_float=True, unit="m/s^2", comment="1-sigma uncertainty"),
        CanSignal("OutputSequence", 48, 16, comment="low 16 bits of the output counter"),
    ),
    "Compensated output, part 2 of 3.",
)  # fmt: skip
OUTPUT_SWING = CanMessageSpec(
    "ART_OutputSwing", 0x04, 8, False, "HOST",
    _E2E + (
        CanSignal("Amplitude", 16, 32, is_float=True, unit="rad", comment="swing amplitude"),
        CanSignal("SampleIndex", 48, 16, comment="low 16 bits of the estimate's sample index"),
    ),
    "Compensated output, part 3 of 3.",
)  # fmt: skip
INFO_IDENTITY = CanMessageSpec(
    "ART_InfoIdentity", 0x05, 8, False, "SENSOR",
    _E2E + (
        _flag("Boot", 12, "Running", "Boot", "first DeviceInfo since reset"),
        _flag("Reply", 13, "Periodic", "Reply", "answer to a Request"),
        CanSignal("ProtocolMajor", 16, 8), CanSignal("ProtocolMinor", 24, 8),
        CanSignal("DeviceSerial", 32, 32),
    ),
    "Device info, part 1 of 3.",
)  # fmt: skip
INFO_TIMING = CanMessageSpec(
    "ART_InfoTiming", 0x06, 8, False, "SENSOR",
    _E2E + (
        CanSignal("SampleFormat", 12, 4, choices=_enum(SampleFormat)),
        CanSignal("SampleInterval", 16, 32, unit="ns", comment="delta_0"),
        CanSignal("NextSampleIndex", 48, 16, comment="low 16 bits"),
    ),
    "Device info, part 2 of 3.",
)  # fmt: skip
INFO_SCALE = CanMessageSpec(
    "ART_InfoScale", 0x07, 8, False, "SENSOR",
    _E2E + (CanSignal("AngleLsb", 16, 32, scale=1e-15, unit="rad", comment="rad per count"),
            CanSignal("Sensor", 48, 8,
                      comment="the device's sensor id (since 1.2; 0: single sensor)")),
    "Device info, part 3 of 3.",
)  # fmt: skip
HEALTH_LINK = CanMessageSpec(
    "ART_HealthLink", 0x08, 8, False, "HOST",
    _E2E + (
        CanSignal("State", 12, 4, comment="HealthState", choices=_enum(HealthState)),
        CanSignal("FramesOk", 16, 16), CanSignal("CrcFailures", 32, 16),
        CanSignal("Resyncs", 48, 16),
    ),
    "Health, part 1 of 2 (counters mod 2^16).",
)  # fmt: skip
HEALTH_SAMPLES = CanMessageSpec(
    "ART_HealthSamples", 0x09, 8, False, "HOST",
    _E2E + (
        _flag("ModelPart", 12, "Absent", "Follows",
              "1: ART_HealthModel with this counter completes the Health (since 1.1)"),
        CanSignal("Gaps", 16, 16), CanSignal("SamplesLost", 32, 16),
        CanSignal("Duplicates", 48, 8), CanSignal("Resets", 56, 8),
    ),
    "Health, part 2 (counters mod 2^16, duplicates and resets mod 2^8).",
)  # fmt: skip
HEALTH_MODEL = CanMessageSpec(
    "ART_HealthModel", 0x0B, 8, False, "HOST",
    _E2E + (
        CanSignal("WindowsMismatch", 16, 32,
                  comment="estimates sent with ModelMismatch, mod 2^32"),
    ),
    "Health, optional part 3 (since 1.1), announced by ART_HealthSamples.ModelPart.",
)  # fmt: skip
REQUEST = CanMessageSpec(
    "ART_Request", 0x0A, 8, False, "HOST",
    _E2E + (CanSignal("Command", 16, 8, comment="1 = send device info",
                      choices=_enum(RequestCommand)),),
    "Host request to the device.",
)  # fmt: skip

#: Every CAN message of the protocol, in id order.
CAN_MESSAGES: tuple[CanMessageSpec, ...] = (
    SAMPLES, SAMPLES_FD, OUTPUT_ACCEL, OUTPUT_QUALITY, OUTPUT_SWING,
    INFO_IDENTITY, INFO_TIMING, INFO_SCALE, HEALTH_LINK, HEALTH_SAMPLES, REQUEST,
    HEALTH_MODEL,
)  # fmt: skip


# ---- the Vector block (since 1.2): its own base id, published by the host ---------------
#: E2E DataIDs of the Vector block: 0x20 + offset (the sensor block uses the bare offset).
VECTOR_DATA_ID_BASE = 0x20
#: Correlation signals: int16 counts of 1/32767.
_CORR_SCALE = 1 / CORRELATION_SCALE


def _vector_accel(
    axis: str, offset: int, flags: tuple[CanSignal, ...], part: int
) -> CanMessageSpec:
    return CanMessageSpec(
        f"ART_VectorAccel{axis}", offset, 8, False, "HOST",
        _E2E + flags + (
            CanSignal(f"Accel{axis}", 16, 48, signed=True, scale=1e-9, unit="m/s^2",
                      comment=f"{axis} component; saturated, with Fault, if out of range"),
        ),
        f"Vector, part {part} of 8.", VECTOR_DATA_ID_BASE + offset,
    )  # fmt: skip


def _vector_sigma(axis: str, corr: str, offset: int, part: int) -> CanMessageSpec:
    return CanMessageSpec(
        f"ART_VectorSigma{axis}", offset, 8, False, "HOST",
        _E2E + (
            CanSignal(f"Sigma{axis}", 16, 32, is_float=True, unit="m/s^2",
                      comment=f"1-sigma uncertainty of {axis}"),
            CanSignal(f"Corr{corr}", 48, 16, signed=True, scale=_CORR_SCALE,
                      comment=f"correlation rho_{corr.lower()}, counts of 1/32767 (-32768 invalid)",
                      raw_range=(-CORRELATION_SCALE, CORRELATION_SCALE)),
        ),
        f"Vector, part {part} of 8.", VECTOR_DATA_ID_BASE + offset,
    )  # fmt: skip


VECTOR_ACCEL_X = _vector_accel("X", 0x00, (
    _flag("Degraded", 12, "Full", "Degraded",
          "a contributing estimate GAP_DEGRADED, or a configured sensor left out"),
    _flag("Fault", 13, "Ok", "Fault", "do not use the vector"),
    _flag("ModelMismatch", 14, "Consistent", "ModelMismatch",
          "a contributing estimate had MODEL_MISMATCH: covariance not trustworthy"),
    _flag("ParityFault", 15, "Consistent", "ParityFault",
          "parity residual beyond the configured threshold"),
), 1)  # fmt: skip
VECTOR_ACCEL_Y = _vector_accel("Y", 0x01, (), 2)
VECTOR_ACCEL_Z = _vector_accel("Z", 0x02, (), 3)
VECTOR_SIGMA_X = _vector_sigma("X", "XY", 0x03, 4)
VECTOR_SIGMA_Y = _vector_sigma("Y", "YZ", 0x04, 5)
VECTOR_SIGMA_Z = _vector_sigma("Z", "ZX", 0x05, 6)
VECTOR_PARITY = CanMessageSpec(
    "ART_VectorParity", 0x06, 8, False, "HOST",
    _E2E + (
        CanSignal("ParityNorm", 16, 32, is_float=True, unit="m/s^2",
                  comment="norm of the parity residual; 0 with 3 sensors"),
        CanSignal("VectorSequence", 48, 16, comment="low 16 bits of the vector counter"),
    ),
    "Vector, part 7 of 8.", VECTOR_DATA_ID_BASE + 0x06,
)  # fmt: skip
VECTOR_STATUS = CanMessageSpec(
    "ART_VectorStatus", 0x07, 8, False, "HOST",
    _E2E + (
        _flag("Isolated", 12, "NoneIsolated", "Isolated",
              "IsolatedSensor names the inconsistent sensor"),
        CanSignal("SampleIndex", 16, 16,
                  comment="low 16 bits of the reference sensor's sample index"),
        CanSignal("SensorMask", 32, 16, comment="contributing sensors, bit k = sensor k"),
        CanSignal("IsolatedSensor", 48, 8, comment="0-15, valid with Isolated; else 0"),
        CanSignal("ReferenceSensor", 56, 8, comment="the sensor whose sample index SampleIndex is"),
    ),
    "Vector, part 8 of 8.", VECTOR_DATA_ID_BASE + 0x07,
)  # fmt: skip
#: The Vector block's messages, in id order (offsets from the vector base id).
VECTOR_MESSAGES: tuple[CanMessageSpec, ...] = (
    VECTOR_ACCEL_X, VECTOR_ACCEL_Y, VECTOR_ACCEL_Z, VECTOR_SIGMA_X, VECTOR_SIGMA_Y,
    VECTOR_SIGMA_Z, VECTOR_PARITY, VECTOR_STATUS,
)  # fmt: skip
_VECTOR_BY_OFFSET = {m.offset: m for m in VECTOR_MESSAGES}

_BY_OFFSET = {m.offset: m for m in CAN_MESSAGES}
#: Offsets 0x00-0x0F are reserved for this protocol.
OFFSET_SPAN = 0x10
#: Ids the sensor sends: their E2E counters restart at 0 when it reboots.
_SENSOR_OFFSETS = tuple(m.offset for m in CAN_MESSAGES if m.sender == "SENSOR")
#: Bit of payload byte 1 that carries ART_InfoIdentity.Boot (signal bit 12).
BOOT_BIT = 1 << (INFO_IDENTITY.signal("Boot").start - 8)
#: Range of the int48 Acceleration signal.
ACCEL_MIN, ACCEL_MAX = -(2**47), 2**47 - 1

# Multi-part logical frames: group key = first part's offset.
_GROUPS = {
    OUTPUT_ACCEL.offset: (OUTPUT_ACCEL, OUTPUT_QUALITY, OUTPUT_SWING),
    INFO_IDENTITY.offset: (INFO_IDENTITY, INFO_TIMING, INFO_SCALE),
    HEALTH_LINK.offset: (HEALTH_LINK, HEALTH_SAMPLES, HEALTH_MODEL),
    REQUEST.offset: (REQUEST,),
}
_GROUP_OF = {spec.offset: key for key, parts in _GROUPS.items() for spec in parts}
#: Bit of ART_HealthSamples' byte 1 that announces the ART_HealthModel part.
MODEL_PART_BIT = 1 << (HEALTH_SAMPLES.signal("ModelPart").start - 8)


def _complete(key: int, got: dict[int, dict[str, Any]]) -> bool:
    """Whether the parts ``got`` (by offset) make a whole frame: all of them, except that a
    Health needs its ART_HealthModel part only when ART_HealthSamples announces it (a 1.0
    sender has no such part; a 1.1 receiver cannot know before ModelPart arrives)."""
    if key == HEALTH_LINK.offset:
        samples = got.get(HEALTH_SAMPLES.offset)
        return (
            HEALTH_LINK.offset in got
            and samples is not None
            and (not samples["ModelPart"] or HEALTH_MODEL.offset in got)
        )
    return len(got) == len(_GROUPS[key])


_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")
# Fast paths for samples: one struct call per message.
_CLASSIC = struct.Struct("<BBHi")
_FD = struct.Struct(f"<BBHB3x{CAN_FD_SAMPLES}i")


def e2e_crc(offset: int, data: bytes | bytearray) -> int:
    """E2E CRC-8/AUTOSAR of a payload: DataID byte (the id offset), then bytes 1..n-1."""
    return crc8_autosar(bytes((offset,)) + bytes(data[1:]))


def _finish(offset: int, body: bytearray) -> bytes:
    body[0] = crc8_autosar(bytes((offset,)) + body[1:])
    return bytes(body)


def pack_signals(spec: CanMessageSpec, raw: dict[str, int | float], counter: int) -> bytes:
    """Payload of ``spec`` from raw signal values (floats for float signals), CRC filled."""
    acc = counter & 0x0F
    acc <<= 8
    for sig in spec.signals[2:]:
        value = raw.get(sig.name, 0)
        if sig.is_float:
            value = _U32.unpack(_F32.pack(value))[0]
        elif sig.signed:
            half = 1 << (sig.length - 1)
            if not -half <= value < half:
                raise ValueError(f"{spec.name}.{sig.name} = {value} does not fit int{sig.length}")
            value &= sig.mask
        elif not 0 <= value <= sig.mask:
            raise ValueError(f"{spec.name}.{sig.name} = {value} does not fit uint{sig.length}")
        acc |= int(value) << sig.start
    return _finish(spec.e2e_id, bytearray(acc.to_bytes(spec.length, "little")))


def unpack_signals(spec: CanMessageSpec, data: bytes | bytearray) -> dict[str, int | float]:
    """Raw signal values of a payload (no CRC check)."""
    acc = int.from_bytes(data, "little")
    out: dict[str, int | float] = {}
    for sig in spec.signals:
        value = (acc >> sig.start) & sig.mask
        if sig.is_float:
            out[sig.name] = _F32.unpack(_U32.pack(value))[0]
            continue
        if sig.signed and value >> (sig.length - 1):
            value -= 1 << sig.length
        out[sig.name] = value
    return out


class CanLayout(NamedTuple):
    """Where the protocol lives on a bus: ``base_id + offset``, standard or extended ids."""

    base_id: int = DEFAULT_BASE_ID
    extended_id: bool = False

    def arbitration_id(self, spec: CanMessageSpec) -> int:
        limit = (1 << 29) if self.extended_id else (1 << 11)
        if not 0 <= self.base_id <= limit - OFFSET_SPAN:
            raise ValueError(f"base_id 0x{self.base_id:X} leaves no room for 16 ids")
        return self.base_id + spec.offset

    def spec_for(self, arbitration_id: int, is_extended_id: bool | None = None) -> Any:
        """The message spec of an id, or None for a foreign id."""
        if is_extended_id is not None and is_extended_id != self.extended_id:
            return None
        return _BY_OFFSET.get(arbitration_id - self.base_id)

    def vector_spec_for(self, arbitration_id: int, is_extended_id: bool | None = None) -> Any:
        """The Vector-block message spec of an id when this layout is a vector base id."""
        if is_extended_id is not None and is_extended_id != self.extended_id:
            return None
        return _VECTOR_BY_OFFSET.get(arbitration_id - self.base_id)

    @property
    def id_block(self) -> range:
        """The 16 identifiers this layout reserves (base_id ... base_id + 15): a sensor's
        block, or the Vector block; blocks on one bus must not overlap (SPEC.md §4)."""
        return range(self.base_id, self.base_id + OFFSET_SPAN)


def _as_layout(block: CanLayout | int) -> CanLayout:
    return block if isinstance(block, CanLayout) else CanLayout(int(block))


def can_id_blocks_overlap(blocks: Iterable[CanLayout | int]) -> list[tuple[int, int]]:
    """Pairs (i, j), i < j, of id blocks that share an identifier. ``blocks`` are CanLayouts
    or plain base ids (11-bit); each reserves base_id ... base_id + 15 (SPEC.md §4: one block
    per sensor, one for the Vector). Standard and extended ids are different identifiers:
    an 11-bit and a 29-bit block never overlap.

    >>> can_id_blocks_overlap([0x100, 0x110, 0x118])
    [(1, 2)]
    """
    layouts = [_as_layout(b) for b in blocks]
    out = []
    for i, a in enumerate(layouts):
        for j in range(i + 1, len(layouts)):
            b = layouts[j]
            if a.extended_id == b.extended_id and abs(a.base_id - b.base_id) < OFFSET_SPAN:
                out.append((i, j))
    return out


def check_can_id_blocks(
    blocks: Iterable[CanLayout | int], names: Iterable[str] | None = None
) -> None:
    """Raise ValueError naming the first two blocks that overlap, or a block that does not
    fit its id space (base_id + 15 beyond 0x7FF, or 0x1FFFFFFF extended). ``names`` label
    the blocks in the message (default "block 0", "block 1", ...)."""
    layouts = [_as_layout(b) for b in blocks]
    labels = list(names) if names is not None else [f"block {k}" for k in range(len(layouts))]
    if len(labels) != len(layouts):
        raise ValueError(f"{len(labels)} names for {len(layouts)} CAN id blocks")

    def show(k: int) -> str:
        lay = layouts[k]
        kind = "29-bit" if lay.extended_id else "11-bit"
        return (f"{labels[k]} (base id 0x{lay.base_id:X}: {kind} ids 0x{lay.base_id:X}-"
                f"0x{lay.base_id + OFFSET_SPAN - 1:X})")  # fmt: skip

    for k, lay in enumerate(layouts):
        limit = (1 << 29) if lay.extended_id else (1 << 11)
        if not 0 <= lay.base_id <= limit - OFFSET_SPAN:
            raise ValueError(f"{show(k)}: does not fit the id space (last id 0x{limit - 1:X})")
    pairs = can_id_blocks_overlap(layouts)
    if pairs:
        i, j = pairs[0]
        raise ValueError(f"CAN id blocks overlap: {show(j)} shares ids with {show(i)}; "
                         f"base ids must be at least 0x{OFFSET_SPAN:X} apart")  # fmt: skip


def sensor_base_id(sensor: int, first: int = DEFAULT_BASE_ID) -> int:
    """The recommended base id of sensor ``sensor`` (SPEC.md §4): ``first + 0x10 * sensor``
    (0x100, 0x110, 0x120 ... with the default ``first``)."""
    return first + OFFSET_SPAN * sensor


#: base id 0x100, standard 11-bit ids.
DEFAULT_LAYOUT = CanLayout()
#: The default Vector base id (since 1.2): the last 16-id block below 0x200, after the
#: recommended sensor blocks 0x100, 0x110 ... 0x1E0, so every sensor's samples win
#: arbitration over the vector (SPEC.md §4).
DEFAULT_VECTOR_BASE_ID = 0x1F0
DEFAULT_VECTOR_LAYOUT = CanLayout(DEFAULT_VECTOR_BASE_ID)


class CanFrame(NamedTuple):
    """One CAN message as data: what python-can's Message carries."""

    arbitration_id: int
    data: bytes
    is_fd: bool = False
    is_extended_id: bool = False

    def to_message(self) -> Any:
        return to_can_message(self)


def to_can_message(frame: CanFrame, **kwargs: Any) -> Any:
    """A python-can ``can.Message`` for ``frame`` (extra kwargs, e.g. channel, pass on)."""
    import can  # only needed for this convenience

    return can.Message(
        arbitration_id=frame.arbitration_id,
        data=frame.data,
        is_fd=frame.is_fd,
        is_extended_id=frame.is_extended_id,
        bitrate_switch=frame.is_fd,
        **kwargs,
    )


def from_can_message(message: Any) -> CanFrame:
    """CanFrame from a can.Message-like object (arbitration_id, data, is_fd, ...)."""
    return CanFrame(
        message.arbitration_id,
        bytes(message.data),
        bool(getattr(message, "is_fd", False)),
        bool(getattr(message, "is_extended_id", False)),
    )


def _frame_parts(frame: Frame) -> list[tuple[CanMessageSpec, dict[str, Any]]]:
    if type(frame) is Output:
        f = frame.flags
        accel = frame.acceleration_nms2
        if not ACCEL_MIN <= accel <= ACCEL_MAX:
            # SPEC §4: saturate to int48 and flag the estimate as unusable, never fail
            accel = min(max(accel, ACCEL_MIN), ACCEL_MAX)
            f |= OutputFlags.FAULT
        return [
            (OUTPUT_ACCEL, {
                "WarmingUp": f & 1, "Tracking": f >> 1 & 1, "GapDegraded": f >> 2 & 1,
                "Fault": f >> 3 & 1, "Acceleration": accel,
            }),
            (OUTPUT_QUALITY, {"ModelMismatch": f >> 4 & 1, "Sigma": frame.sigma,
                              "OutputSequence": frame.sequence & 0xFFFF}),
            (OUTPUT_SWING, {"Amplitude": frame.amplitude,
                            "SampleIndex": frame.sample_index & 0xFFFF}),
        ]  # fmt: skip
    if type(frame) is DeviceInfo:
        if frame.sample_format > 0x0F:
            raise ValueError(f"sample_format {frame.sample_format} does not fit CAN's 4 bits")
        return [
            (INFO_IDENTITY, {
                "Boot": frame.flags & 1, "Reply": frame.flags >> 1 & 1,
                "ProtocolMajor": frame.protocol_major, "ProtocolMinor": frame.protocol_minor,
                "DeviceSerial": frame.device_serial,
            }),
            (INFO_TIMING, {
                "SampleFormat": frame.sample_format, "SampleInterval": frame.sample_interval_ns,
                "NextSampleIndex": frame.next_sample_index & 0xFFFF,
            }),
            (INFO_SCALE, {"AngleLsb": frame.angle_lsb_frad, "Sensor": frame.sensor}),
        ]  # fmt: skip
    if type(frame) is Health:
        model = frame.windows_mismatch is not None
        parts = [
            (HEALTH_LINK, {
                "State": frame.state, "FramesOk": frame.frames_ok & 0xFFFF,
                "CrcFailures": frame.crc_failures & 0xFFFF, "Resyncs": frame.resyncs & 0xFFFF,
            }),
            (HEALTH_SAMPLES, {
                "ModelPart": int(model),
                "Gaps": frame.gaps & 0xFFFF, "SamplesLost": frame.samples_lost & 0xFFFF,
                "Duplicates": frame.duplicates & 0xFF, "Resets": frame.resets & 0xFF,
            }),
        ]  # fmt: skip
        if model:  # sent last, in offset order: a priority-ordered TX queue keeps it so
            parts.append((HEALTH_MODEL, {"WindowsMismatch": frame.windows_mismatch}))
        return parts
    if type(frame) is Request:
        return [(REQUEST, {"Command": frame.command})]
    if type(frame) is VectorFrame:
        f = frame.flags
        accel = list(frame.acceleration_nms2)
        for k, a in enumerate(accel):
            if not ACCEL_MIN <= a <= ACCEL_MAX:  # as Output: saturate and flag, never fail
                accel[k] = min(max(a, ACCEL_MIN), ACCEL_MAX)
                f |= VectorFlags.FAULT
        (sx, sy, sz), (rxy, ryz, rzx) = frame.sigma, frame.correlation
        return [
            (VECTOR_ACCEL_X, {"Degraded": f & 1, "Fault": f >> 1 & 1, "ModelMismatch": f >> 2 & 1,
                              "ParityFault": f >> 3 & 1, "AccelX": accel[0]}),
            (VECTOR_ACCEL_Y, {"AccelY": accel[1]}),
            (VECTOR_ACCEL_Z, {"AccelZ": accel[2]}),
            (VECTOR_SIGMA_X, {"SigmaX": sx, "CorrXY": rxy}),
            (VECTOR_SIGMA_Y, {"SigmaY": sy, "CorrYZ": ryz}),
            (VECTOR_SIGMA_Z, {"SigmaZ": sz, "CorrZX": rzx}),
            (VECTOR_PARITY, {"ParityNorm": frame.parity_norm,
                             "VectorSequence": frame.sequence & 0xFFFF}),
            (VECTOR_STATUS, {
                "Isolated": f >> 4 & 1, "SampleIndex": frame.sample_index & 0xFFFF,
                "SensorMask": frame.sensor_mask,
                "IsolatedSensor": 0 if frame.isolated_sensor is None else frame.isolated_sensor,
                "ReferenceSensor": frame.reference_sensor,
            }),
        ]  # fmt: skip
    raise TypeError(f"not a protocol frame: {frame!r}")


def _vector_from_parts(raw: dict[int, dict[str, Any]]) -> VectorFrame | tuple:
    """The VectorFrame of its 8 parts (by offset), or (reason, nbytes, detail)."""
    ax, ay, az = raw[0x00], raw[0x01], raw[0x02]
    sx, sy, sz, par, st = raw[0x03], raw[0x04], raw[0x05], raw[0x06], raw[0x07]
    corr = (sx["CorrXY"], sy["CorrYZ"], sz["CorrZX"])
    if min(corr) < -CORRELATION_SCALE:
        return ErrorReason.BAD_LENGTH, 64, "Vector: correlation -32768 (outside [-1, 1])"
    if st["Isolated"] and st["IsolatedSensor"] >= VECTOR_MAX_SENSORS:
        return ErrorReason.BAD_LENGTH, 64, f"Vector: isolated sensor {st['IsolatedSensor']} > 15"
    flags = (ax["Degraded"] | ax["Fault"] << 1 | ax["ModelMismatch"] << 2 | ax["ParityFault"] << 3
             | st["Isolated"] << 4)  # fmt: skip
    return VectorFrame(
        par["VectorSequence"], st["SampleIndex"], (ax["AccelX"], ay["AccelY"], az["AccelZ"]),
        (sx["SigmaX"], sy["SigmaY"], sz["SigmaZ"]), corr, par["ParityNorm"], st["SensorMask"],
        st["ReferenceSensor"], st["IsolatedSensor"] if st["Isolated"] else None, flags,
    )  # fmt: skip


def _from_parts(key: int, raw: dict[int, dict[str, Any]]) -> Frame:
    if key == OUTPUT_ACCEL.offset:
        a, q, s = raw[OUTPUT_ACCEL.offset], raw[OUTPUT_QUALITY.offset], raw[OUTPUT_SWING.offset]
        flags = (a["WarmingUp"] | a["Tracking"] << 1 | a["GapDegraded"] << 2 | a["Fault"] << 3
                 | q["ModelMismatch"] << 4)  # fmt: skip
        return Output(
            q["OutputSequence"], s["SampleIndex"], a["Acceleration"], q["Sigma"],
            s["Amplitude"], flags,
        )  # fmt: skip
    if key == INFO_IDENTITY.offset:
        i, t, c = raw[INFO_IDENTITY.offset], raw[INFO_TIMING.offset], raw[INFO_SCALE.offset]
        return DeviceInfo(
            i["DeviceSerial"], t["SampleInterval"], c["AngleLsb"], t["SampleFormat"],
            i["Boot"] | i["Reply"] << 1, t["NextSampleIndex"], i["ProtocolMajor"],
            i["ProtocolMinor"], c["Sensor"],
        )  # fmt: skip
    if key == HEALTH_LINK.offset:
        h, s = raw[HEALTH_LINK.offset], raw[HEALTH_SAMPLES.offset]
        model = raw.get(HEALTH_MODEL.offset) if s["ModelPart"] else None
        return Health(
            h["State"], h["FramesOk"], h["CrcFailures"], h["Resyncs"], s["Gaps"],
            s["SamplesLost"], s["Duplicates"], s["Resets"],
            None if model is None else model["WindowsMismatch"],
        )  # fmt: skip
    return Request(raw[REQUEST.offset]["Command"])


def _with_sensor(frame: Any, sensor: int) -> Any:
    """``frame`` with its ``sensor`` field set (frames are frozen)."""
    return dataclasses.replace(frame, sensor=sensor)


def _check_parts(key: int, raw: dict[int, dict[str, Any]]) -> tuple | None:
    """Why a complete multi-part frame is unusable ((reason, nbytes, detail)), or None."""
    if key == INFO_IDENTITY.offset:
        major = raw[INFO_IDENTITY.offset]["ProtocolMajor"]
        if major != PROTOCOL_MAJOR:
            return ErrorReason.UNSUPPORTED_VERSION, 24, f"DeviceInfo: protocol major {major}"
        if not raw[INFO_TIMING.offset]["SampleInterval"] or not raw[INFO_SCALE.offset]["AngleLsb"]:
            return ErrorReason.BAD_LENGTH, 24, "DeviceInfo: zero sample interval or angle LSB"
    return None


def encode_can(
    frame: Frame, counter: int = 0, layout: CanLayout = DEFAULT_LAYOUT, fd: bool = False
) -> list[CanFrame]:
    """Encode one frame as CAN messages with E2E counter ``counter`` (stateless).

    SampleBlocks become one classic message per sample, or (fd=True) 64-byte FD messages
    of up to CAN_FD_SAMPLES samples; the counter advances by one per message. Other frames
    become their parts, all carrying ``counter``. Indices are truncated to 16 bits. An
    Output acceleration outside int48 is saturated and the FAULT flag set; a DeviceInfo
    sample format >= 16 (4 bits on CAN) raises ValueError. A VectorFrame (since 1.2) becomes
    its 8 parts on ``layout``'s ids, ``layout`` being the Vector block (e.g.
    ``CanLayout(DEFAULT_VECTOR_BASE_ID)``). The ``sensor`` of a SampleBlock, Output, Health
    or Request is not on the wire (the base id is the sensor); DeviceInfo's is (Sensor).

    Examples
    --------
    >>> from firmware_protocol import Output
    >>> msgs = encode_can(Output(1, 7, 9_806_650_000, 1e-6, 0.02, 2))
    >>> [hex(m.arbitration_id) for m in msgs]  # ART_OutputAccel, _Quality, _Swing
    ['0x102', '0x103', '0x104']
    """
    ext = layout.extended_id
    if type(frame) is VectorFrame:
        vlimit = (1 << 29) if ext else (1 << 11)
        if not 0 <= layout.base_id <= vlimit - OFFSET_SPAN:
            raise ValueError(f"vector base_id 0x{layout.base_id:X} leaves no room for 16 ids")
        return [
            CanFrame(layout.base_id + spec.offset, pack_signals(spec, values, counter), False, ext)
            for spec, values in _frame_parts(frame)
        ]
    if type(frame) is SampleBlock:
        head = frame.status << 4
        index = frame.first_index
        angles = frame.angles
        out = []
        try:
            if fd:
                can_id = layout.arbitration_id(SAMPLES_FD)
                for k in range(0, len(angles), CAN_FD_SAMPLES):
                    chunk = angles[k : k + CAN_FD_SAMPLES]
                    pad = (0,) * (CAN_FD_SAMPLES - len(chunk))
                    body = bytearray(
                        _FD.pack(0, head | (counter & 0x0F), (index + k) & 0xFFFF, len(chunk),
                                 *chunk, *pad)
                    )  # fmt: skip
                    out.append(CanFrame(can_id, _finish(SAMPLES_FD.offset, body), True, ext))
                    counter += 1
            else:
                can_id = layout.arbitration_id(SAMPLES)
                for k, angle in enumerate(angles):
                    body = bytearray(
                        _CLASSIC.pack(0, head | (counter & 0x0F), (index + k) & 0xFFFF, angle)
                    )
                    out.append(CanFrame(can_id, _finish(SAMPLES.offset, body), False, ext))
                    counter += 1
        except struct.error as exc:
            raise ValueError(f"SampleBlock: {exc}") from exc
        return out
    return [
        CanFrame(layout.arbitration_id(spec), pack_signals(spec, values, counter), spec.is_fd, ext)
        for spec, values in _frame_parts(frame)
    ]


class CanEncoder:
    """Stateful encoder: keeps the E2E counter of every message id (sensor or host side).

    ``fd`` selects FD sample messages (only sample frames differ between classic and FD).
    """

    def __init__(self, layout: CanLayout = DEFAULT_LAYOUT, fd: bool = False) -> None:
        self.layout = layout
        self.fd = fd
        self._counters: dict[int, int] = {}

    def encode(self, frame: Frame) -> list[CanFrame]:
        if type(frame) is SampleBlock:
            key = SAMPLES_FD.offset if self.fd else SAMPLES.offset
        else:  # the DataID: a Vector's (0x20) never shares a counter with the samples' (0)
            key = _frame_parts(frame)[0][0].e2e_id
        counter = self._counters.get(key, 0)
        frames = encode_can(frame, counter, self.layout, self.fd)
        step = len(frames) if type(frame) is SampleBlock else 1
        self._counters[key] = (counter + step) & 0x0F
        return frames

    def encode_messages(self, frame: Frame) -> list[Any]:
        """Like encode(), as python-can Messages."""
        return [to_can_message(f) for f in self.encode(frame)]


class CanDecoder:
    """Decoder for CAN messages of one layout (python-can Message-like input).

    ``feed(message)`` takes anything with ``arbitration_id`` and ``data`` (optionally
    ``is_extended_id``, ``is_remote_frame``, ``is_error_frame``) and returns a list of
    frames and, under ErrorPolicy.COUNT, DecodeError events. Ids outside the layout are
    counted as foreign and skipped silently (a shared bus is normal). Counter jumps are
    reported after the frame they precede has been delivered. The first message on an id
    is not counter-checked, nor is any sensor message after an ART_InfoIdentity with Boot
    (the device restarted its counters at 0). A DeviceInfo whose protocol major is not
    PROTOCOL_MAJOR is dropped and reported as UNSUPPORTED_VERSION. ``sensor`` (since 1.2)
    is the sensor this base id belongs to: SampleBlock, Output, Health and Request frames
    carry it (DeviceInfo carries the Sensor signal the device sends).

    Examples
    --------
    >>> from firmware_protocol import Output, encode_can
    >>> dec = CanDecoder()
    >>> out = []
    >>> for m in encode_can(Output(1, 7, 9_806_650_000, 1e-6, 0.02, 2)):
    ...     out += dec.feed(m)
    >>> out[0].acceleration_nms2, out[0].flags  # the Output again, from its 3 parts
    (9806650000, 2)
    """

    def __init__(
        self,
        layout: CanLayout = DEFAULT_LAYOUT,
        policy: ErrorPolicy = ErrorPolicy.COUNT,
        *,
        sensor: int = 0,
    ) -> None:
        if not 0 <= sensor <= 0xFF:
            raise ValueError(f"sensor = {sensor} out of range [0, 255]")
        self.layout = layout
        self.policy = policy
        #: stamped on the SampleBlock, Output, Health and Request frames of this base id
        #: (CAN does not carry it: the base id is the sensor); DeviceInfo has its own.
        self.sensor = sensor
        self.stats = CanDecoderStats()
        self._last_counter: dict[int, int] = {}
        self._pending: dict[int, tuple[int, dict[int, dict[str, Any]]]] = {}

    def reset(self) -> None:
        """Forget counters and partial frames (e.g. after a reconnect). A device reboot
        announced by DeviceInfo with BOOT needs no reset: the decoder handles it."""
        self._last_counter.clear()
        self._pending.clear()

    def account_foreign(self, messages: int = 1) -> None:
        """Count messages a bulk reader skipped as not for this decoder (foreign ids,
        remote and error frames), as ``feed`` counts them."""
        self.stats.messages_in += messages
        self.stats.foreign_ids += messages

    def account_samples(
        self,
        messages: int,
        frames_ok: int,
        samples_ok: int,
        *,
        bad_crc: int = 0,
        bad_length: int = 0,
        counter_jumps: int = 0,
        counter_repeats: int = 0,
    ) -> None:
        """Count sample messages a bulk decoder decoded itself (replay's vectorized path:
        E2E CRC, counter and sample count checked there), as ``feed`` would have counted
        them one by one."""
        stats = self.stats
        stats.messages_in += messages
        stats.frames_ok += frames_ok
        stats.samples_ok += samples_ok
        stats.bad_crc += bad_crc
        stats.bad_length += bad_length
        stats.counter_jumps += counter_jumps
        stats.counter_repeats += counter_repeats

    def _counter_jump(self, offset: int, counter: int) -> int:
        """Messages missed before this one of ``offset`` by its 4-bit E2E counter (0 for
        the first one seen, and for a repeat, which is counted as such; a jump is
        counted too)."""
        last = self._last_counter.get(offset)
        self._last_counter[offset] = counter
        if last is None:
            return 0
        jump = (counter - last - 1) & 0x0F
        if jump == 0x0F:
            self.stats.counter_repeats += 1
            return 0
        if jump:
            self.stats.counter_jumps += 1
        return jump

    def _event(self, out: list[Any], reason: ErrorReason, nbytes: int, detail: str) -> None:
        if self.policy is ErrorPolicy.IGNORE:
            return
        event = DecodeError(reason, nbytes, detail)
        if self.policy is ErrorPolicy.RAISE:
            exc = EXCEPTION_BY_REASON[reason](event)
            exc.frames = tuple(out)  # frames this message completed before the error
            raise exc
        out.append(event)

    def feed(self, message: Any) -> list[Any]:
        """Decode one CAN message (can.Message, CanFrame or similar)."""
        if getattr(message, "is_remote_frame", False) or getattr(message, "is_error_frame", False):
            self.stats.messages_in += 1
            self.stats.foreign_ids += 1
            return []
        return self.feed_frame(
            message.arbitration_id, message.data, getattr(message, "is_extended_id", None)
        )

    def feed_frame(
        self, arbitration_id: int, data: bytes | bytearray, is_extended_id: bool | None = None
    ) -> list[Any]:
        """Decode one CAN message given as id and payload; returns frames and events.

        Under ErrorPolicy.RAISE the exception's ``frames`` holds any frame this message
        completed (a counter jump is reported after the frame it precedes).
        """
        stats = self.stats
        stats.messages_in += 1
        out: list[Any] = []
        spec = self.layout.spec_for(arbitration_id, is_extended_id)
        if spec is None:
            stats.foreign_ids += 1
            return out
        offset = spec.offset
        n = len(data)
        if n != spec.length:
            stats.bad_length += 1
            self._event(out, ErrorReason.BAD_LENGTH, n, f"{spec.name}: {n} bytes")
            return out
        if crc8_autosar(bytes((offset,)) + bytes(data[1:])) != data[0]:
            stats.bad_crc += 1
            self._event(out, ErrorReason.BAD_CRC, n, f"{spec.name}: E2E CRC")
            return out
        counter = data[1] & 0x0F
        if offset == INFO_IDENTITY.offset and data[1] & BOOT_BIT:
            # the sensor rebooted: its counters restarted at 0, nothing to compare with
            for sensor_offset in _SENSOR_OFFSETS:
                self._last_counter.pop(sensor_offset, None)
        jump = self._counter_jump(offset, counter)
        if offset == SAMPLES.offset or offset == SAMPLES_FD.offset:
            if offset == SAMPLES.offset:
                _, head, index, angle = _CLASSIC.unpack(data)
                angles: tuple[int, ...] = (angle,)
            else:
                _, head, index, count, *slots = _FD.unpack(data)
                if not 1 <= count <= CAN_FD_SAMPLES:
                    stats.bad_length += 1
                    self._event(out, ErrorReason.BAD_LENGTH, n, f"SampleCount {count}")
                    return out
                angles = tuple(slots[:count])
            stats.frames_ok += 1
            stats.samples_ok += len(angles)
            out.append(SampleBlock(index, angles, (head >> 4) & 0x07, None, self.sensor))
        else:
            key = _GROUP_OF[offset]
            parts = _GROUPS[key]
            pending = self._pending.get(key)
            abandoned = pending is not None and pending[0] != counter
            if pending is None or abandoned:
                pending = (counter, {})
                self._pending[key] = pending
            pending[1][offset] = unpack_signals(spec, data)
            if abandoned:
                stats.incomplete += 1
                self._event(out, ErrorReason.INCOMPLETE, 0, f"{parts[0].name}: part missing")
            if _complete(key, pending[1]):
                del self._pending[key]
                problem = _check_parts(key, pending[1])
                if problem is None:
                    stats.frames_ok += 1
                    frame = _from_parts(key, pending[1])
                    if self.sensor and type(frame) is not DeviceInfo:
                        frame = _with_sensor(frame, self.sensor)
                    out.append(frame)
                elif problem[0] is ErrorReason.UNSUPPORTED_VERSION:
                    stats.unsupported_version += 1
                    self._event(out, *problem)
                else:
                    stats.bad_length += 1
                    self._event(out, *problem)
        if jump:
            self._event(out, ErrorReason.COUNTER_JUMP, n, f"{spec.name}: {jump} lost")
        return out


class CanVectorDecoder(CanDecoder):
    """Decoder of the Vector block (since 1.2) on ``layout`` (the vector base id).

    ``feed(message)`` returns VectorFrames (all 8 parts with one counter, in any order) and,
    under ErrorPolicy.COUNT, DecodeError events, counted as CanDecoder counts them: other
    ids foreign, a wrong length bad_length, an E2E mismatch bad_crc (DataID 0x20 + offset),
    a part missing incomplete, a correlation of -32768 or an isolated sensor > 15
    bad_length, counter jumps per id.

    >>> from firmware_protocol import VectorFrame
    >>> v = VectorFrame(1, 2, (3, 4, 5), (0.5, 0.25, 0.125), (0, 0, 0), 0.0, 0b111)
    >>> dec = CanVectorDecoder()
    >>> [f for m in encode_can(v, 0, DEFAULT_VECTOR_LAYOUT) for f in dec.feed(m)] == [v]
    True
    """

    def __init__(
        self, layout: CanLayout = DEFAULT_VECTOR_LAYOUT, policy: ErrorPolicy = ErrorPolicy.COUNT
    ) -> None:
        super().__init__(layout, policy)

    def feed_frame(
        self, arbitration_id: int, data: bytes | bytearray, is_extended_id: bool | None = None
    ) -> list[Any]:
        stats = self.stats
        stats.messages_in += 1
        out: list[Any] = []
        spec = self.layout.vector_spec_for(arbitration_id, is_extended_id)
        if spec is None:
            stats.foreign_ids += 1
            return out
        n = len(data)
        if n != spec.length:
            stats.bad_length += 1
            self._event(out, ErrorReason.BAD_LENGTH, n, f"{spec.name}: {n} bytes")
            return out
        if crc8_autosar(bytes((spec.e2e_id,)) + bytes(data[1:])) != data[0]:
            stats.bad_crc += 1
            self._event(out, ErrorReason.BAD_CRC, n, f"{spec.name}: E2E CRC")
            return out
        offset = spec.offset
        counter = data[1] & 0x0F
        jump = self._counter_jump(offset, counter)
        pending = self._pending.get(0)
        abandoned = pending is not None and pending[0] != counter
        if pending is None or abandoned:
            pending = (counter, {})
            self._pending[0] = pending
        pending[1][offset] = unpack_signals(spec, data)
        if abandoned:
            stats.incomplete += 1
            self._event(out, ErrorReason.INCOMPLETE, 0, "ART_VectorAccelX: part missing")
        if len(pending[1]) == len(VECTOR_MESSAGES):
            del self._pending[0]
            frame = _vector_from_parts(pending[1])
            if type(frame) is VectorFrame:
                stats.frames_ok += 1
                out.append(frame)
            else:
                stats.bad_length += 1
                self._event(out, *frame)
        if jump:
            self._event(out, ErrorReason.COUNTER_JUMP, n, f"{spec.name}: {jump} lost")
        return out


class CanDeviceScanner:
    """Finds the sensors of a bus from their DeviceInfo (SPEC.md §4.1, "Discovery"), for a
    host that does not know the base ids yet (plug and play).

    ``feed(message)`` returns ``[(CanLayout(base, extended), DeviceInfo), ...]`` for every
    DeviceInfo the message completes: an 8-byte message at id b + 5, b + 6 or b + 7 whose E2E
    CRC checks with that DataID (0x05, 0x06, 0x07) is taken as a part of a DeviceInfo of the
    block at base b; three parts with one counter and protocol major 1 announce a sensor
    there. Anything else is ignored (never an error: the bus carries foreign traffic).
    Partial candidates are bounded (``max_pending``, the oldest dropped).

    >>> from firmware_protocol import DeviceInfo, encode_can
    >>> scan = CanDeviceScanner()
    >>> [(hex(lay.base_id), d.device_serial) for m in encode_can(DeviceInfo(7, sensor=1), 0,
    ...  CanLayout(0x110)) for lay, d in scan.feed(m)]
    [('0x110', 7)]
    """

    _PARTS = (INFO_IDENTITY, INFO_TIMING, INFO_SCALE)

    def __init__(self, max_pending: int = 1024) -> None:
        self.max_pending = max_pending
        self._pending: dict[tuple[bool, int], tuple[int, dict[int, dict[str, Any]]]] = {}

    def feed(self, message: Any) -> list[tuple[CanLayout, DeviceInfo]]:
        if getattr(message, "is_remote_frame", False) or getattr(message, "is_error_frame", False):
            return []
        data = bytes(message.data)
        if len(data) != 8:
            return []
        ext = bool(getattr(message, "is_extended_id", False))
        limit = (1 << 29) if ext else (1 << 11)
        out = []
        for spec in self._PARTS:
            base = message.arbitration_id - spec.offset
            if not 0 <= base <= limit - OFFSET_SPAN or e2e_crc(spec.offset, data) != data[0]:
                continue
            key, counter = (ext, base), data[1] & 0x0F
            pending = self._pending.get(key)
            if pending is None or pending[0] != counter:
                pending = (counter, {})
                self._pending.pop(key, None)
                self._pending[key] = pending
                while len(self._pending) > self.max_pending:
                    del self._pending[next(iter(self._pending))]  # the oldest candidate
            pending[1][spec.offset] = unpack_signals(spec, data)
            if len(pending[1]) == len(self._PARTS):
                del self._pending[key]
                if _check_parts(INFO_IDENTITY.offset, pending[1]) is None:
                    info = _from_parts(INFO_IDENTITY.offset, pending[1])
                    out.append((CanLayout(base, ext), info))
        return out
