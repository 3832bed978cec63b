"""Transport-independent frame objects and the protocol's constants.

Every frame is a small frozen dataclass; the serial and CAN codecs turn them into bytes and
back. Integer fields are stored as the integers that go on the wire (angle counts,
nano-units), with float convenience properties, so a round trip is exact.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = [
    "PROTOCOL_MAJOR",
    "PROTOCOL_MINOR",
    "DEFAULT_ANGLE_LSB_FRAD",
    "DEFAULT_SAMPLE_INTERVAL_NS",
    "MAX_SERIAL_SAMPLES",
    "CAN_FD_SAMPLES",
    "FrameType",
    "SampleFormat",
    "SampleStatus",
    "InfoFlags",
    "OutputFlags",
    "OUTPUT_FLAGS_MASK",
    "HealthState",
    "RequestCommand",
    "DeviceInfo",
    "SampleBlock",
    "Output",
    "Health",
    "Request",
    "UnknownFrame",
    "Frame",
]

PROTOCOL_MAJOR = 1
#: 1.1: Output flag MODEL_MISMATCH; Health counter windows_mismatch (SPEC.md §12).
PROTOCOL_MINOR = 1
#: Angle LSB is carried in femtoradians per count; 1_000_000 frad = 1 nrad (the default).
DEFAULT_ANGLE_LSB_FRAD = 1_000_000
#: 10 kHz sampling.
DEFAULT_SAMPLE_INTERVAL_NS = 100_000
#: Densest serial sample frame: 256 int32 angles (1036-byte payload).
MAX_SERIAL_SAMPLES = 256
#: Samples carried by one 64-byte CAN FD sample frame.
CAN_FD_SAMPLES = 14

_U16 = 0xFFFF
_U32 = 0xFFFF_FFFF


class FrameType(enum.IntEnum):
    """Serial frame type byte. Values 0x06-0x7F are reserved for the protocol, 0x80-0xFF
    for vendor extensions; receivers skip unknown types (length and CRC still apply)."""

    DEVICE_INFO = 0x01
    SAMPLES = 0x02
    OUTPUT = 0x03
    HEALTH = 0x04
    REQUEST = 0x05


class SampleFormat(enum.IntEnum):
    """Encoding of the angles in sample frames (announced in DeviceInfo)."""

    I32 = 1  # little-endian int32 counts, one status byte per frame


class SampleStatus(enum.IntFlag):
    """Status bits shared by every sample of one sample frame.

    A device starts a new frame whenever the status changes, so per-frame status is as
    precise as per-sample status at the cost of a frame header.
    """

    VALID = 0x01
    SATURATED = 0x02
    SENSOR_FAULT = 0x04


class InfoFlags(enum.IntFlag):
    """DeviceInfo flags."""

    BOOT = 0x01  # first DeviceInfo since power-up/reset: the sample index restarted
    REPLY = 0x02  # sent in answer to a Request


class OutputFlags(enum.IntFlag):
    """Quality flags of a compensated output: exactly one of WARMING_UP, TRACKING,
    GAP_DEGRADED, optionally with FAULT and/or MODEL_MISMATCH (SPEC.md §3.3)."""

    WARMING_UP = 0x01  # estimator window not yet full
    TRACKING = 0x02  # estimate is valid and the estimator is locked
    GAP_DEGRADED = 0x04  # window contains lost or invalid samples
    FAULT = 0x08  # estimate unusable (sensor fault, divergence)
    # since 1.1: the window's chi-square is beyond the configured tail probability, so the
    # model (noise R, basis) does not explain the data and sigma is not trustworthy
    MODEL_MISMATCH = 0x10


#: Every Output flag bit defined (bits 5-7 are reserved, ignored on reception).
OUTPUT_FLAGS_MASK = 0x1F


class HealthState(enum.IntEnum):
    """Host pipeline state reported in Health frames."""

    INIT = 0  # no DeviceInfo seen yet
    WARMING_UP = 1
    TRACKING = 2
    DEGRADED = 3
    NO_DATA = 4  # link silent
    FAULT = 5


class RequestCommand(enum.IntEnum):
    """Host-to-device request codes."""

    SEND_DEVICE_INFO = 1


def _check(name: str, value: int, lo: int, hi: int) -> None:
    if not lo <= value <= hi:
        raise ValueError(f"{name} = {value} out of range [{lo}, {hi}]")


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """Device identity and sampling configuration (sensor -> host).

    Sent at start-up (with ``InfoFlags.BOOT``), about once per second, and in reply to a
    ``Request``. ``next_sample_index`` is the index of the next sample to be sent.
    """

    device_serial: int
    sample_interval_ns: int = DEFAULT_SAMPLE_INTERVAL_NS
    angle_lsb_frad: int = DEFAULT_ANGLE_LSB_FRAD
    sample_format: int = SampleFormat.I32
    flags: int = 0
    next_sample_index: int = 0
    protocol_major: int = PROTOCOL_MAJOR
    protocol_minor: int = PROTOCOL_MINOR

    def __post_init__(self) -> None:
        _check("device_serial", self.device_serial, 0, _U32)
        _check("sample_interval_ns", self.sample_interval_ns, 1, _U32)
        _check("angle_lsb_frad", self.angle_lsb_frad, 1, _U32)
        _check("sample_format", self.sample_format, 0, 0xFF)
        _check("flags", self.flags, 0, 0xFF)
        _check("next_sample_index", self.next_sample_index, 0, _U32)
        _check("protocol_major", self.protocol_major, 0, 0xFF)
        _check("protocol_minor", self.protocol_minor, 0, 0xFF)

    @property
    def angle_lsb_rad(self) -> float:
        """Radians per angle count."""
        return self.angle_lsb_frad * 1e-15

    @property
    def sample_interval_s(self) -> float:
        """Sample interval delta_0 in seconds."""
        return self.sample_interval_ns * 1e-9


@dataclass(frozen=True, slots=True)
class SampleBlock:
    """Consecutive angle samples (sensor -> host).

    ``first_index`` is the sample index of ``angles[0]`` (32 bits on serial, the low 16
    bits on CAN); sample ``k`` has index ``first_index + k``. ``angles`` are signed int32
    counts (multiply by DeviceInfo.angle_lsb_rad). ``device_time_us`` is the device clock
    at the first sample (serial only, modulo 2**32), or None.
    """

    first_index: int
    angles: tuple[int, ...]
    status: int = SampleStatus.VALID
    device_time_us: int | None = None

    def __post_init__(self) -> None:
        # Only the cheap checks: decoders build these at high rate from validated bytes.
        if not self.angles:
            raise ValueError("a SampleBlock needs at least one sample")
        _check("first_index", self.first_index, 0, _U32)
        _check("status", self.status, 0, 0x07)

    @property
    def count(self) -> int:
        return len(self.angles)

    @property
    def next_index(self) -> int:
        """Index of the sample following this block (not wrapped)."""
        return self.first_index + len(self.angles)


@dataclass(frozen=True, slots=True)
class Output:
    """Compensated acceleration estimate (host -> bus).

    ``acceleration_nms2`` is in 1e-9 m/s^2 (int64 on serial, int48 on CAN); ``sigma`` (1-sigma
    uncertainty, m/s^2) and ``amplitude`` (swing amplitude, rad) are float32 on the wire.
    ``sequence`` counts outputs; ``sample_index`` is the index of the newest sample in the
    estimator window (mod 2**32). On CAN both are carried as their low 16 bits, and an
    acceleration outside int48 is sent saturated with FAULT set.
    """

    sequence: int
    sample_index: int
    acceleration_nms2: int
    sigma: float
    amplitude: float
    flags: int = 0

    def __post_init__(self) -> None:
        _check("sequence", self.sequence, 0, _U32)
        _check("sample_index", self.sample_index, 0, _U32)
        _check("acceleration_nms2", self.acceleration_nms2, -(2**63), 2**63 - 1)
        _check("flags", self.flags, 0, OUTPUT_FLAGS_MASK)

    @property
    def acceleration(self) -> float:
        """Acceleration in m/s^2."""
        return self.acceleration_nms2 * 1e-9


@dataclass(frozen=True, slots=True)
class Health:
    """Host link and pipeline health (host -> bus, ~1 Hz).

    Counters are free-running modulo 2**32 on serial and modulo 2**16 (duplicates and
    resets: 2**8) on CAN; consumers use modular differences. ``windows_mismatch`` (since
    1.1: estimates sent with MODEL_MISMATCH, mod 2**32 on both transports) is None for a
    frame without it: encoded so, a frame has the 1.0 layout; a 1.0 frame decodes so.
    """

    state: int
    frames_ok: int = 0
    crc_failures: int = 0
    resyncs: int = 0
    gaps: int = 0
    samples_lost: int = 0
    duplicates: int = 0
    resets: int = 0
    windows_mismatch: int | None = None

    def __post_init__(self) -> None:
        _check("state", self.state, 0, 0x0F)
        for name in HEALTH_COUNTERS:
            _check(name, getattr(self, name), 0, _U32)
        if self.windows_mismatch is not None:
            _check("windows_mismatch", self.windows_mismatch, 0, _U32)


HEALTH_COUNTERS = (
    "frames_ok",
    "crc_failures",
    "resyncs",
    "gaps",
    "samples_lost",
    "duplicates",
    "resets",
)


@dataclass(frozen=True, slots=True)
class Request:
    """Host -> device request (currently only SEND_DEVICE_INFO)."""

    command: int = RequestCommand.SEND_DEVICE_INFO

    def __post_init__(self) -> None:
        _check("command", self.command, 0, 0xFF)


@dataclass(frozen=True, slots=True)
class UnknownFrame:
    """A well-formed serial frame of a type this version does not know (skipped)."""

    frame_type: int
    payload: bytes


Frame = DeviceInfo | SampleBlock | Output | Health | Request
