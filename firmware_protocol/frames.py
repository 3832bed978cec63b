"""Transport-independent frame objects and the protocol's constants.

Every frame is a small frozen dataclass; the serial and CAN codecs turn them into bytes and
back. Integer fields are stored as the integers that go on the wire (angle counts,
nano-units), with float convenience properties, so a round trip is exact.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Sequence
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
    "MAX_SENSOR",
    "SENSOR_TYPE_BIT",
    "VECTOR_MAX_SENSORS",
    "CORRELATION_SCALE",
    "VectorFlags",
    "VECTOR_FLAGS_MASK",
    "VectorFrame",
]

PROTOCOL_MAJOR = 1
#: 1.1: Output flag MODEL_MISMATCH; Health counter windows_mismatch. 1.2: a sensor id on
#: every serial data frame (several sensors on one link) and the Vector frame (SPEC.md §12).
PROTOCOL_MINOR = 2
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
#: Sensor ids are one byte: 0 (the single-sensor default, every 1.0/1.1 frame) to 255.
MAX_SENSOR = 0xFF
#: Serial frame type bit that announces the sensor id in header byte 3 (SPEC.md §3.1):
#: 0x41-0x45 are DeviceInfo ... Request of the sensor named there.
SENSOR_TYPE_BIT = 0x40
#: A Vector frame names its sensors in a 16-bit mask: sensors 0-15 only.
VECTOR_MAX_SENSORS = 16
#: Correlations are int16 counts of 1/32767 (SPEC.md §3.3 Vector): ±32767 = ±1.
CORRELATION_SCALE = 32767


class FrameType(enum.IntEnum):
    """Serial frame type byte. Values 0x06-0x7F are reserved for the protocol, 0x80-0xFF
    for vendor extensions; receivers skip unknown types (length and CRC still apply)."""

    DEVICE_INFO = 0x01
    SAMPLES = 0x02
    OUTPUT = 0x03
    HEALTH = 0x04
    REQUEST = 0x05
    VECTOR = 0x06  # since 1.2: host -> bus, the least-squares acceleration vector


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


class VectorFlags(enum.IntFlag):
    """Quality flags of a Vector frame (since 1.2, SPEC.md §3.3 Vector)."""

    DEGRADED = 0x01  # a contributing estimate was GAP_DEGRADED, or a configured sensor is left out
    FAULT = 0x02  # do not use: < 3 sensors, a singular geometry, or a contributing estimate FAULT
    MODEL_MISMATCH = 0x04  # a contributing estimate had MODEL_MISMATCH: covariance not trustworthy
    PARITY_FAULT = 0x08  # parity residual beyond the configured threshold: the sensors disagree
    ISOLATED = 0x10  # isolated_sensor names the inconsistent sensor (set iff it is not None)


#: Every Vector flag bit defined (bits 5-7 are reserved, ignored on reception).
VECTOR_FLAGS_MASK = 0x1F


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """Device identity and sampling configuration (sensor -> host).

    Sent at start-up (with ``InfoFlags.BOOT``), about once per second, and in reply to a
    ``Request``. ``next_sample_index`` is the index of the next sample to be sent.
    ``sensor`` (since 1.2) is the sensor of the link this DeviceInfo describes (0: the
    single-sensor default, what every 1.0/1.1 frame decodes to).
    """

    device_serial: int
    sample_interval_ns: int = DEFAULT_SAMPLE_INTERVAL_NS
    angle_lsb_frad: int = DEFAULT_ANGLE_LSB_FRAD
    sample_format: int = SampleFormat.I32
    flags: int = 0
    next_sample_index: int = 0
    protocol_major: int = PROTOCOL_MAJOR
    protocol_minor: int = PROTOCOL_MINOR
    sensor: int = 0

    def __post_init__(self) -> None:
        _check("sensor", self.sensor, 0, MAX_SENSOR)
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
    at the first sample (serial only, modulo 2**32), or None. ``sensor`` (since 1.2): the
    sensor of the link the samples come from (0 for every 1.0/1.1 frame).
    """

    first_index: int
    angles: tuple[int, ...]
    status: int = SampleStatus.VALID
    device_time_us: int | None = None
    sensor: int = 0

    def __post_init__(self) -> None:
        # Only the cheap checks: decoders build these at high rate from validated bytes.
        if not self.angles:
            raise ValueError("a SampleBlock needs at least one sample")
        _check("first_index", self.first_index, 0, _U32)
        _check("status", self.status, 0, 0x07)
        if not 0 <= self.sensor <= 0xFF:  # MAX_SENSOR, as a literal on the hot path
            raise ValueError(f"sensor = {self.sensor} out of range [0, {MAX_SENSOR}]")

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
    acceleration outside int48 is sent saturated with FAULT set. ``sensor`` (since 1.2): the
    sensor the estimate is for (0 for every 1.0/1.1 frame; on CAN the base id says it).
    """

    sequence: int
    sample_index: int
    acceleration_nms2: int
    sigma: float
    amplitude: float
    flags: int = 0
    sensor: int = 0

    def __post_init__(self) -> None:
        _check("sensor", self.sensor, 0, MAX_SENSOR)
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
    ``sensor`` (since 1.2): the sensor whose pipeline this Health reports (0 for every
    1.0/1.1 frame; on CAN the base id says it).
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
    sensor: int = 0

    def __post_init__(self) -> None:
        _check("sensor", self.sensor, 0, MAX_SENSOR)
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
    """Host -> device request (currently only SEND_DEVICE_INFO); ``sensor`` (since 1.2):
    the sensor of the link it is addressed to (0 for every 1.0/1.1 frame)."""

    command: int = RequestCommand.SEND_DEVICE_INFO
    sensor: int = 0

    def __post_init__(self) -> None:
        _check("command", self.command, 0, 0xFF)
        _check("sensor", self.sensor, 0, MAX_SENSOR)


@dataclass(frozen=True, slots=True)
class UnknownFrame:
    """A well-formed serial frame of a type this version does not know (skipped)."""

    frame_type: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class VectorFrame:
    """Least-squares acceleration vector of N >= 3 sensors (host -> bus, since 1.2).

    The vector in the instrument frame (x, y, z) in 1e-9 m/s^2 (int64 on serial, int48 on
    CAN, saturated there with FAULT like Output); its 3x3 covariance as the three 1-sigma
    uncertainties ``sigma`` (m/s^2, float32) and the three correlations ``correlation``
    (rho_xy, rho_yz, rho_zx as int16 counts of 1/CORRELATION_SCALE: +-32767 = +-1);
    ``parity_norm`` the norm of the parity residual (m/s^2, float32; 0 with N = 3: no
    redundancy); ``sensor_mask`` the contributing sensors (bit k = sensor k, sensors 0-15);
    ``isolated_sensor`` the sensor the parity test isolates as inconsistent, or None (the
    ISOLATED flag is set exactly when it is not None). ``sample_index`` is the index of the
    newest sample of ``reference_sensor``'s estimate the vector combines (mod 2**32; CAN: low
    16 bits), ``sequence`` counts Vector frames (CAN: low 16 bits). ``from_estimate`` builds
    one from floats and a covariance matrix; ``covariance`` gives the matrix back.
    """

    sequence: int
    sample_index: int
    acceleration_nms2: tuple[int, int, int]
    sigma: tuple[float, float, float]
    correlation: tuple[int, int, int] = (0, 0, 0)
    parity_norm: float = 0.0
    sensor_mask: int = 0
    reference_sensor: int = 0
    isolated_sensor: int | None = None
    flags: int = 0

    def __post_init__(self) -> None:
        _check("sequence", self.sequence, 0, _U32)
        _check("sample_index", self.sample_index, 0, _U32)
        for name in ("acceleration_nms2", "sigma", "correlation"):
            if len(getattr(self, name)) != 3:
                raise ValueError(
                    f"{name} needs 3 components (x, y, z), not {getattr(self, name)!r}"
                )
        for a in self.acceleration_nms2:
            _check("acceleration_nms2", a, -(2**63), 2**63 - 1)
        for r in self.correlation:
            _check("correlation", r, -CORRELATION_SCALE, CORRELATION_SCALE)
        _check("sensor_mask", self.sensor_mask, 0, (1 << VECTOR_MAX_SENSORS) - 1)
        _check("reference_sensor", self.reference_sensor, 0, MAX_SENSOR)
        _check("flags", self.flags, 0, VECTOR_FLAGS_MASK)
        if self.isolated_sensor is not None:
            _check("isolated_sensor", self.isolated_sensor, 0, VECTOR_MAX_SENSORS - 1)
        if bool(self.flags & VectorFlags.ISOLATED) != (self.isolated_sensor is not None):
            raise ValueError(
                f"flag ISOLATED ({bool(self.flags & VectorFlags.ISOLATED)}) and isolated_sensor"
                f" ({self.isolated_sensor}) disagree: the flag is set exactly when a sensor is"
                " named"
            )

    @classmethod
    def from_estimate(
        cls,
        sequence: int,
        sample_index: int,
        acceleration: Sequence[float],
        covariance: Sequence[Sequence[float]],
        *,
        parity_norm: float = 0.0,
        sensors: Iterable[int] = (),
        reference_sensor: int = 0,
        isolated_sensor: int | None = None,
        flags: int = 0,
    ) -> VectorFrame:
        """The frame of a vector in m/s^2 and its 3x3 covariance in (m/s^2)^2: rounded to
        the wire's 1e-9 m/s^2, sigma = sqrt(diagonal), correlation = C_ij / (sigma_i sigma_j)
        rounded to 1/32767 (0 where a sigma is 0). ISOLATED follows ``isolated_sensor``."""
        c = [[float(covariance[i][j]) for j in range(3)] for i in range(3)]
        sig = [math.sqrt(c[i][i]) if c[i][i] > 0 else 0.0 for i in range(3)]
        rho = []
        for i, j in ((0, 1), (1, 2), (2, 0)):
            den = sig[i] * sig[j]
            r = c[i][j] / den if den > 0 else 0.0
            rho.append(int(round(min(1.0, max(-1.0, r)) * CORRELATION_SCALE)))
        mask = 0
        for k in sensors:
            _check("sensor", k, 0, VECTOR_MAX_SENSORS - 1)
            mask |= 1 << k
        flags &= ~VectorFlags.ISOLATED
        if isolated_sensor is not None:
            flags |= VectorFlags.ISOLATED
        return cls(
            sequence, sample_index, tuple(int(round(a * 1e9)) for a in acceleration),
            tuple(sig), tuple(rho), float(parity_norm), mask, reference_sensor,
            isolated_sensor, int(flags),
        )  # fmt: skip

    @property
    def acceleration(self) -> tuple[float, float, float]:
        """The vector in m/s^2."""
        x, y, z = self.acceleration_nms2
        return x * 1e-9, y * 1e-9, z * 1e-9

    @property
    def correlations(self) -> tuple[float, float, float]:
        """rho_xy, rho_yz, rho_zx as floats in [-1, 1]."""
        return tuple(r / CORRELATION_SCALE for r in self.correlation)  # type: ignore[return-value]

    @property
    def covariance(self) -> tuple[tuple[float, float, float], ...]:
        """The 3x3 covariance (m/s^2)^2 the frame carries: C_ii = sigma_i^2,
        C_ij = rho_ij sigma_i sigma_j."""
        s = self.sigma
        rxy, ryz, rzx = self.correlations
        rho = ((1.0, rxy, rzx), (rxy, 1.0, ryz), (rzx, ryz, 1.0))
        return tuple(tuple(rho[i][j] * s[i] * s[j] for j in range(3)) for i in range(3))

    @property
    def sensors(self) -> tuple[int, ...]:
        """The contributing sensors, ascending."""
        return tuple(k for k in range(VECTOR_MAX_SENSORS) if self.sensor_mask >> k & 1)

    @property
    def sensor_count(self) -> int:
        """N, the number of contributing sensors."""
        return bin(self.sensor_mask).count("1")


Frame = DeviceInfo | SampleBlock | Output | Health | Request | VectorFrame
