"""Instrument configuration: one TOML file for the instrument, the estimator and the bus.

Every command takes ``--config FILE``; with none, :data:`DEFAULT` (the built-in emulated
instrument) applies. A file only needs the keys it changes::

    [instrument]
    frequency_hz = 5.0        # swing frequency f (ω = 2πf); or omega = 31.4159 (rad/s)
    xi = 1e-3                 # damping ξ
    delta0 = 1e-3             # sample interval δ0, s
    k_alpha = 100.0           # K_α, m/s² per rad (a = K_α·α_0H)
    angle_lsb = 1e-9          # rad per count of the angle sensor
    device_serial = 1         # DeviceInfo serial number (uint32) of the device

    [noise]                   # R = σ_AS²·I + σ_d²·ρ^|i−j| (eq. 5)
    sigma_white = 1e-6        # σ_AS, rad
    sigma_ar1 = 5e-7          # σ_d, rad (0: no AR(1) term)
    rho = 0.95                # ρ
    # autocovariance = [..]   # optional: a measured sequence (rad², lag 0 first) instead

    [estimator]
    window = 2000             # K
    basis = "damped"          # "linear" | "damped"
    compensation = "refined"  # "none" | "paper" | "refined"
    delta_omega = 0.0         # Δω used by "paper", rad/s
    nuisance_hz = []          # known disturbance frequencies
    drift = false
    robust = true             # absorb first-order errors in ω and ξ (≈0.7 % more noise)
    hop = 1                   # emit every hop-th window
    max_gap = 50              # gaps up to this many samples are masked, longer restart
    mismatch_p = 1e-4         # χ² tail probability beyond which a window is MODEL_MISMATCH
    inflate_sigma = false     # true: σ of a mismatched window × √(χ²/dof)

    [protocol]
    can_base_id = 0x100
    can_extended_id = false
    can_fd = false

    [vector]                  # the acceleration vector of the [[sensor]] set
    enabled = false
    parity_p = 1e-4           # false-alarm probability per epoch of the parity test
    can_base_id = 0x1F0       # the Vector frame's CAN block (apart from every sensor's)

    [[sensor]]                # one table per sensor of a multi-sensor instrument
    name = "x"                # required, unique; [A-Za-z][A-Za-z0-9_-]{0,31}
    sensor = 0                # serial sensor id 0 … 254 (default: the table's index)
    can_base_id = 0x100       # default protocol.can_base_id + 0x10·sensor; blocks apart
    axis = [1, 0, 0]          # input axis in the instrument frame (normalised)
    [sensor.instrument]       # (and [sensor.noise], [sensor.estimator]): overrides of
    frequency_hz = 5.02       # the top-level keys, key by key; the rest is inherited

Without ``[[sensor]]`` tables :attr:`Config.sensors` is empty and each sensor that
announces itself takes :meth:`Config.for_discovered_sensor` (the top-level values, named
``s<id>``). docs/SENSORS.md has the multi-sensor keys and the vector.

Validation errors name the key, the value and the reason, e.g.
``estimator.window = 3: need at least 4 samples to identify 3 unknowns``, and the sensor
of a [[sensor]] table: ``sensor[1] 'y': instrument.xi = 1.5: damping must satisfy 0 ≤ ξ < 1``.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from functools import cached_property
from pathlib import Path

from firmware_protocol import CanLayout
from firmware_protocol.can_codec import OFFSET_SPAN

from .estimation import (
    COMPENSATIONS,
    AR1Noise,
    AutocovarianceNoise,
    NoiseModel,
    WhiteNoise,
    WindowEstimator,
)
from .estimation.design import BASES
from .estimation.vector import GeometryError, VectorCombiner, check_geometry
from .files import InputFileError, check_input_file

__all__ = [
    "ConfigError",
    "Instrument",
    "Noise",
    "Estimator",
    "Protocol",
    "Vector",
    "SensorTable",
    "SensorConfig",
    "Config",
    "DEFAULT",
    "load_config",
]


class ConfigError(ValueError):
    """A configuration value is wrong; the message names key, value and reason."""


@dataclass(frozen=True)
class Instrument:
    frequency_hz: float = 5.0
    xi: float = 1e-3
    delta0: float = 1e-3
    k_alpha: float = 100.0
    angle_lsb: float = 1e-9
    device_serial: int = 1

    @property
    def omega(self) -> float:
        return 2 * math.pi * self.frequency_hz


@dataclass(frozen=True)
class Noise:
    sigma_white: float = 1e-6
    sigma_ar1: float = 5e-7
    rho: float = 0.95
    autocovariance: tuple[float, ...] = ()

    def model(self) -> NoiseModel:
        if self.autocovariance:
            return AutocovarianceNoise(self.autocovariance)
        model: NoiseModel = WhiteNoise(self.sigma_white)
        if self.sigma_ar1 > 0:
            model = model + AR1Noise(self.sigma_ar1, self.rho)
        return model


@dataclass(frozen=True)
class Estimator:
    window: int = 2000
    basis: str = "damped"
    compensation: str = "refined"
    delta_omega: float = 0.0
    nuisance_hz: tuple[float, ...] = ()
    drift: bool = False
    robust: bool = True
    hop: int = 1
    max_gap: int = 50
    mismatch_p: float = 1e-4
    inflate_sigma: bool = False


@dataclass(frozen=True)
class Protocol:
    can_base_id: int = 0x100
    can_extended_id: bool = False
    can_fd: bool = False

    def can_layout(self) -> CanLayout:
        """The protocol's CAN identifiers (``can_base_id``, ``can_extended_id``)."""
        return CanLayout(self.can_base_id, self.can_extended_id)


@dataclass(frozen=True)
class Vector:
    """The acceleration vector of the [[sensor]] set (accel_rt/estimation/vector.py)."""

    enabled: bool = False
    #: the parity test's false-alarm probability per epoch (χ² tail, N − 3 dof)
    parity_p: float = 1e-4
    #: the Vector frame's own CAN block (SPEC §4.3: default 0x1F0, after 15 sensor blocks)
    can_base_id: int = 0x1F0


#: the Vector frame names its sensors in a 16-bit mask by serial sensor id (SPEC §3.3):
#: a vector's sensors have ids 0 … 15
VECTOR_MAX_SENSOR_ID = 15


#: the sections a [[sensor]] table may override, key by key
SENSOR_SECTIONS = ("instrument", "noise", "estimator")
#: a [[sensor]] table's own keys, beside its SENSOR_SECTIONS sub-tables
SENSOR_KEYS = ("name", "sensor", "can_base_id", "axis")
#: serial sensor ids 0 … 254 (the frames' uint8; 255 is left to the protocol)
MAX_SENSOR_ID = 254
#: a sensor's name: a letter, then up to 31 letters, digits, '_' or '-' (it is used as
#: is in file names and CSV fields)
SENSOR_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,31}")


@dataclass(frozen=True)
class SensorTable:
    """One ``[[sensor]]`` table as written: its own keys and its overrides of the
    top-level sections (``((section, ((key, value), …)), …)``, values checked); every key it
    does not set is the top-level one (resolved by :attr:`Config.sensors`). ``can_base_id``
    None: the default block ``protocol.can_base_id + 0x10·sensor``."""

    name: str
    sensor: int
    can_base_id: int | None = None
    #: as written (the resolved :attr:`SensorConfig.axis` is normalised)
    axis: tuple[float, float, float] | None = None
    overrides: tuple[tuple[str, tuple[tuple[str, object], ...]], ...] = ()


@dataclass(frozen=True)
class Config:
    instrument: Instrument = field(default_factory=Instrument)
    noise: Noise = field(default_factory=Noise)
    estimator: Estimator = field(default_factory=Estimator)
    protocol: Protocol = field(default_factory=Protocol)
    source: str = "<built-in defaults>"
    vector: Vector = field(default_factory=Vector)
    #: the [[sensor]] tables as written (empty: one sensor, or plug and play)
    sensor_tables: tuple[SensorTable, ...] = ()

    @cached_property
    def sensors(self) -> tuple[SensorConfig, ...]:
        """One resolved :class:`SensorConfig` per ``[[sensor]]`` table, in file order: the
        top-level values with the table's overrides, key by key. Empty without tables
        (then the runtime adopts each sensor that announces itself:
        :meth:`for_discovered_sensor`)."""
        return tuple(
            _resolve_sensor(self, t, _sensor_label(i, t.name))
            for i, t in enumerate(self.sensor_tables)
        )

    def for_discovered_sensor(self, sensor: int, can_base_id: int | None = None) -> SensorConfig:
        """The configuration of a sensor not in any [[sensor]] table that announced itself
        (DeviceInfo) with serial sensor id ``sensor`` (or on CAN at ``can_base_id``): the
        top-level values, named ``s<sensor>`` (``s0``, ``s1``, …), no axis; its CAN block
        by default ``protocol.can_base_id + 0x10·sensor``. ConfigError for an id outside
        0 … 254 or a block outside the id space."""
        label = f"discovered sensor {sensor!r}"
        if isinstance(sensor, bool) or not isinstance(sensor, int):
            raise ConfigError(f"{label}: a sensor id must be an integer")
        if not 0 <= sensor <= MAX_SENSOR_ID:
            raise ConfigError(f"{label}: a sensor id must lie in [0, {MAX_SENSOR_ID}]")
        return _resolve_sensor(self, SensorTable(f"s{sensor}", sensor, can_base_id), label)

    def vector_combiner(self) -> VectorCombiner | None:
        """The :class:`VectorCombiner` of the sensors' axes (in :attr:`sensors` order) at
        ``vector.parity_p``; None when ``vector.enabled`` is false."""
        if not self.vector.enabled:
            return None
        return VectorCombiner([s.axis for s in self.sensors], self.vector.parity_p)

    def build_estimator(self, **overrides) -> WindowEstimator:
        """The WindowEstimator these settings describe (keyword overrides win); a
        ConfigError when it would need more memory than the budget (:func:`check_memory`)."""
        i, e = self.instrument, self.estimator
        if "window" not in overrides:
            check_memory(self)
        kwargs = dict(
            omega=i.omega,
            delta0=i.delta0,
            window=e.window,
            noise=self.noise.model(),
            xi=i.xi,
            basis=e.basis,
            compensation=e.compensation,
            delta_omega=e.delta_omega,
            k_alpha=i.k_alpha,
            nuisance_hz=e.nuisance_hz,
            drift=e.drift,
            robust=e.robust,
            mismatch_p=e.mismatch_p,
            inflate_sigma=e.inflate_sigma,
        )
        kwargs.update(overrides)
        return WindowEstimator(**kwargs)

    def to_toml(self) -> str:
        """The configuration as a TOML document that :func:`load_config` reads back."""
        out = []
        for section in ("instrument", "noise", "estimator", "protocol"):
            out.append(f"[{section}]")
            for k, v in asdict(getattr(self, section)).items():
                if section == "noise" and k == "autocovariance" and not v:
                    continue
                out.append(f"{k} = {_toml_value(v, k)}")
            out.append("")
        if self.vector != Vector():
            out.append("[vector]")
            out += [f"{k} = {_toml_value(v, k)}" for k, v in asdict(self.vector).items()]
            out.append("")
        for t in self.sensor_tables:
            out += ["[[sensor]]", f'name = "{t.name}"', f"sensor = {t.sensor}"]
            if t.can_base_id is not None:
                out.append(f"can_base_id = {_toml_value(t.can_base_id, 'can_base_id')}")
            if t.axis is not None:
                out.append(f"axis = {_toml_value(t.axis, 'axis')}")
            for section, items in t.overrides:
                out += ["", f"[sensor.{section}]"]
                out += [f"{k} = {_toml_value(v, k)}" for k, v in items]
            out.append("")
        return "\n".join(out)


@dataclass(frozen=True)
class SensorConfig(Config):
    """One sensor's full configuration (a :class:`Config`: what the single-sensor runtime
    takes, ``protocol.can_base_id`` its CAN block) and its identity in the instrument."""

    name: str = "s0"
    #: the serial sensor id (frames' ``sensor`` field)
    sensor: int = 0
    #: the unit input axis in the instrument frame (normalised), None if not given
    axis: tuple[float, float, float] | None = None

    @property
    def can_base_id(self) -> int:
        return self.protocol.can_base_id


def _toml_value(v, key):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int) and key == "can_base_id":
        return f"0x{v:X}"
    if isinstance(v, tuple | list):
        return "[" + ", ".join(repr(float(x)) for x in v) + "]"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


DEFAULT = Config()

_SECTIONS = {
    "instrument": Instrument,
    "noise": Noise,
    "estimator": Estimator,
    "protocol": Protocol,
    "vector": Vector,
}


#: a TOML configuration or scenario larger than this is refused unread (not a config?)
_MAX_TOML_BYTES = 16 << 20
#: the longest list a key takes (noise.autocovariance: lags; estimator.nuisance_hz)
_MAX_LIST = 1_000_000
#: estimator.hop and estimator.max_gap (samples): the ring buffer grows with the hop
MAX_HOP = MAX_GAP = 1_000_000
#: estimator.window: an absolute cap (the memory budget usually binds first)
MAX_WINDOW = 100_000_000
#: estimator.nuisance_hz: two model columns each
MAX_NUISANCE = 16
#: the DeviceInfo frame carries δ0 in ns and the angle LSB in fRad, both uint32
DELTA0_RANGE = (1e-9, 4.294967295)
ANGLE_LSB_RANGE = (1e-15, 4.294967295e-6)
#: noise standard deviations (rad), when not zero; a variance below 1e-30 rad² underflows
SIGMA_RANGE = (1e-15, 1.0)
#: the memory the estimator may take (MB) unless --memory-budget or this variable says
DEFAULT_MEMORY_BUDGET_MB = 512.0
MEMORY_BUDGET_ENV = "ACCEL_RT_MEMORY_BUDGET_MB"


def _finite(x) -> float | None:
    """float(x) when finite (a huge TOML integer overflows: None), else None."""
    try:
        v = float(x)
    except OverflowError:
        return None
    return v if math.isfinite(v) else None


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _coerce(section, key, value, default):
    name = f"{section}.{key}" if section else key  # no section: a [[sensor]] table's own key
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{name} = {_short(value)}: must be true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} = {_short(value)}: must be an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{name} = {value!r}: must be a number")
        v = _finite(value)
        if v is None:
            raise ConfigError(f"{name} = {_short(value)}: must be a finite number")
        return v
    if isinstance(default, tuple):
        if not isinstance(value, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in value
        ):
            raise ConfigError(f"{name} = {_short(value)}: must be a list of numbers")
        if len(value) > _MAX_LIST:
            raise ConfigError(f"{name}: {len(value)} values, at most {_MAX_LIST} allowed")
        out = tuple(_finite(x) for x in value)
        if None in out:
            bad = value[out.index(None)]
            raise ConfigError(f"{name} contains {_short(bad)}: every value must be a finite number")
        return out
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{name} = {_short(value)}: must be a string")
        return value
    raise AssertionError(name)  # pragma: no cover


_CAN_BLOCK_REASON = "must leave room for 16 ids below the top of the 11-bit (or 29-bit) id space"


def _can_block_fits(base_id: int, extended: bool) -> bool:
    """Whether a sensor's 16 CAN ids (base + 0x00 … 0x0F) fit the id space."""
    return 0 <= base_id < (1 << (29 if extended else 11)) - OFFSET_SPAN


#: The longest swing period (samples) the refined compensation's bias map follows.
MAX_REFINED_PERIOD = 1e6


def _validate(cfg: Config) -> Config:
    i, n, e, p = cfg.instrument, cfg.noise, cfg.estimator, cfg.protocol
    # δ0 = 0 is refused by its own check below; the list is built first, so no 1/0 here
    nyquist = 0.5 / i.delta0 if i.delta0 else math.inf
    d_lo, d_hi = DELTA0_RANGE
    l_lo, l_hi = ANGLE_LSB_RANGE
    s_lo, s_hi = SIGMA_RANGE
    acov = n.autocovariance
    checks = [
        (
            0 < i.frequency_hz <= 1e6,
            "instrument.frequency_hz",
            i.frequency_hz,
            "must be > 0 and ≤ 1e6 Hz",
        ),
        (
            d_lo <= i.delta0 <= d_hi,
            "instrument.delta0",
            i.delta0,
            f"must lie in [{d_lo:g}, {d_hi:g}] s (the DeviceInfo frame carries it in ns, uint32)",
        ),
        (0 <= i.xi < 1, "instrument.xi", i.xi, "damping must satisfy 0 ≤ ξ < 1"),
        (
            1e-9 <= abs(i.k_alpha) <= 1e9,
            "instrument.k_alpha",
            i.k_alpha,
            "must be a non-zero scale factor with 1e-9 ≤ |K_α| ≤ 1e9 m/s² per rad",
        ),
        (
            l_lo <= i.angle_lsb <= l_hi,
            "instrument.angle_lsb",
            i.angle_lsb,
            f"must lie in [{l_lo:g}, {l_hi:g}] rad per count (the DeviceInfo frame carries it "
            "in fRad, uint32)",
        ),
        (
            0 <= i.device_serial < 2**32,
            "instrument.device_serial",
            i.device_serial,
            "must fit the protocol's uint32 serial number",
        ),
        (
            n.sigma_white == 0 or s_lo <= n.sigma_white <= s_hi,
            "noise.sigma_white",
            n.sigma_white,
            f"must be 0 or in [{s_lo:g}, {s_hi:g}] rad",
        ),
        (
            n.sigma_ar1 == 0 or s_lo <= n.sigma_ar1 <= s_hi,
            "noise.sigma_ar1",
            n.sigma_ar1,
            f"must be 0 or in [{s_lo:g}, {s_hi:g}] rad",
        ),
        (-1 < n.rho < 1, "noise.rho", n.rho, "must lie strictly between −1 and 1"),
        (
            n.sigma_white > 0 or n.sigma_ar1 > 0 or acov,
            "noise.sigma_white",
            n.sigma_white,
            "the noise model has zero variance; set sigma_white or sigma_ar1",
        ),
        (
            not acov or s_lo**2 <= acov[0] <= s_hi**2,
            "noise.autocovariance[0]",
            acov[0] if acov else None,
            f"the variance must lie in [{s_lo**2:g}, {s_hi**2:g}] rad²",
        ),
        (
            not acov or max(abs(v) for v in acov) <= acov[0],
            "noise.autocovariance",
            list(acov),
            "no lag may exceed lag 0 (the variance) in magnitude",
        ),
        (
            e.window >= 4,
            "estimator.window",
            e.window,
            "need at least 4 samples to identify 3 unknowns",
        ),
        (e.window <= MAX_WINDOW, "estimator.window", e.window, f"must be ≤ {MAX_WINDOW} samples"),
        (e.basis in BASES, "estimator.basis", e.basis, f"choose one of {BASES}"),
        (
            e.compensation in COMPENSATIONS,
            "estimator.compensation",
            e.compensation,
            f"choose one of {COMPENSATIONS}",
        ),
        (
            abs(e.delta_omega) <= 0.5 * i.omega,
            "estimator.delta_omega",
            e.delta_omega,
            f"|Δω| must be ≤ ω/2 = {0.5 * i.omega:.6g} rad/s (a first-order frequency error)",
        ),
        (
            len(e.nuisance_hz) <= MAX_NUISANCE,
            "estimator.nuisance_hz",
            list(e.nuisance_hz),
            f"at most {MAX_NUISANCE} frequencies",
        ),
        (
            all(0 < f < nyquist for f in e.nuisance_hz),
            "estimator.nuisance_hz",
            list(e.nuisance_hz),
            f"each frequency must lie in (0, 1/(2·δ0)) = (0, {nyquist:g}) Hz",
        ),
        (1 <= e.hop <= MAX_HOP, "estimator.hop", e.hop, f"must be in [1, {MAX_HOP}]"),
        (
            0 <= e.max_gap <= MAX_GAP,
            "estimator.max_gap",
            e.max_gap,
            f"must be in [0, {MAX_GAP}] samples",
        ),
        (
            0.0 < e.mismatch_p < 0.5,
            "estimator.mismatch_p",
            e.mismatch_p,
            "a tail probability must lie in (0, 0.5), e.g. 1e-4",
        ),
        (
            _can_block_fits(p.can_base_id, p.can_extended_id),
            "protocol.can_base_id",
            p.can_base_id,
            _CAN_BLOCK_REASON,
        ),
        (
            _can_block_fits(cfg.vector.can_base_id, p.can_extended_id),
            "vector.can_base_id",
            cfg.vector.can_base_id,
            _CAN_BLOCK_REASON,
        ),
        (
            0.0 < cfg.vector.parity_p < 0.5,
            "vector.parity_p",
            cfg.vector.parity_p,
            "a tail probability must lie in (0, 0.5), e.g. 1e-4",
        ),
    ]
    for ok, key, value, reason in checks:
        if not ok:
            raise ConfigError(f"{key} = {_short(value)}: {reason}")
    w = i.omega * i.delta0
    if w >= math.pi:
        raise ConfigError(
            f"instrument.frequency_hz = {i.frequency_hz!r}: ω·δ0 = {w:.3g} ≥ π, the swing is "
            "above the Nyquist frequency of the sampling"
        )
    if w == 0:  # a subnormal frequency_hz: ω·δ0 underflows (found by the sensor fuzzer)
        raise ConfigError(
            f"instrument.frequency_hz = {i.frequency_hz!r}: ω·δ0 underflows to 0, no swing "
            "the sampling can resolve"
        )
    period = 2 * math.pi / w
    if e.compensation == "refined" and period > MAX_REFINED_PERIOD:
        # its bias map follows the estimator over one full swing period, sample by sample
        raise ConfigError(
            f"instrument.frequency_hz = {i.frequency_hz!r}: a swing period of {period:.3g} "
            f"samples is longer than the refined compensation can map (≤ "
            f"{MAX_REFINED_PERIOD:g}); check frequency_hz and delta0, or use estimator."
            'compensation = "paper" or "none"'
        )
    if (i.omega + abs(e.delta_omega)) * i.delta0 >= math.pi:
        raise ConfigError(
            f"estimator.delta_omega = {e.delta_omega!r}: ω + |Δω| is above the Nyquist "
            "frequency of the sampling"
        )
    return cfg


def memory_budget_mb() -> float:
    """The estimator's memory budget (MB): ``--memory-budget`` (which sets
    ``ACCEL_RT_MEMORY_BUDGET_MB`` for the command and its worker processes) or 512."""
    raw = os.environ.get(MEMORY_BUDGET_ENV)
    if raw is None or raw == "":
        return DEFAULT_MEMORY_BUDGET_MB
    v = _finite(raw) if _is_number(raw) else None
    if v is None or v <= 0:
        raise ConfigError(f"{MEMORY_BUDGET_ENV} = {raw!r}: must be a number of MB > 0")
    return v


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


#: bytes per window sample (fixed part, per model column) and per ring-buffer slot;
#: fitted to tracemalloc + RSS of ``build_estimator`` + ``pipeline_for`` (docs/EXIT_STATUS.md)
_BYTES_FIXED, _BYTES_PER_K, _BYTES_PER_K_COLUMN, _BYTES_PER_SLOT = 5e6, 400.0, 100.0, 100.0
#: compensation = "refined": its table of pendulum swings through the weights, per sample
_BYTES_PER_K_REFINED = 1300.0
#: noise.autocovariance up to this K is solved densely: K×K matrices (noise._DENSE_MAX_K)
_DENSE_MAX_K, _DENSE_COPIES = 3000, 2.0


def estimator_memory_bytes(cfg: Config) -> float:
    """About how many bytes the estimator and the pipeline's buffers take for ``cfg``
    (the weights' precompute and the ring buffer; the formula is in docs/EXIT_STATUS.md)."""
    e = cfg.estimator
    K = e.window
    p = 3 + 2 * len(e.nuisance_hz) + int(e.drift) + 2 * int(e.robust)
    capacity = max(2 * K, K + 4096, 2 * K + e.hop)
    per_k = _BYTES_PER_K + _BYTES_PER_K_COLUMN * p
    if e.compensation == "refined":
        per_k += _BYTES_PER_K_REFINED
    total = _BYTES_FIXED + K * per_k + _BYTES_PER_SLOT * capacity
    if cfg.noise.autocovariance and K <= _DENSE_MAX_K:
        total += _DENSE_COPIES * 8.0 * K * K
    return total


def check_memory(cfg: Config, budget_mb: float | None = None) -> None:
    """ConfigError when the estimator would need more than the memory budget; with
    [[sensor]] tables, when the sensors' estimators together would (the error names the
    sensor that needs most)."""
    budget = memory_budget_mb() if budget_mb is None else budget_mb
    parts = cfg.sensors or (cfg,)
    each = [estimator_memory_bytes(c) for c in parts]
    need = sum(each)
    if need <= budget * 1e6:
        return
    k = max(range(len(each)), key=each.__getitem__)
    e = parts[k].estimator
    culprit = "estimator.hop" if e.hop > 2 * e.window and e.hop > 4096 else "estimator.window"
    value = e.hop if culprit == "estimator.hop" else e.window
    who, whose = "", "estimator's"
    if cfg.sensors:
        who = f"{_sensor_label(k, parts[k].name)}: "
        whose = f"{len(parts)} sensors' estimators'"
    raise ConfigError(
        f"{who}{culprit} = {value} would need about {_size(need)} for the "
        f"{whose} weights and buffers (budget {budget:g} MB): lower "
        f"{culprit} or raise --memory-budget"
    )


def _size(n: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= scale:
            return f"{n / scale:.2g} {unit}" if n / scale < 10 else f"{n / scale:.0f} {unit}"
    return f"{n / 1e3:.0f} kB"


def _section_updates(section: str, value, current, source: str) -> dict:
    """The checked values of one section's table (``current`` gives the keys and types);
    unknown keys are errors (typos)."""
    if not isinstance(value, dict):
        raise ConfigError(f"{section} = {_short(value)}: must be a table ([{section}])")
    known = {f.name: getattr(current, f.name) for f in fields(current)}
    updates = {}
    for key, v in value.items():
        if section == "instrument" and key == "omega":
            updates["frequency_hz"] = _coerce(section, key, v, 0.0) / (2 * math.pi)
            continue
        if key not in known:
            raise ConfigError(
                f"{section}.{key}: unknown key in {source} (known: {', '.join(known)})"
            )
        updates[key] = _coerce(section, key, v, known[key])
    return updates


def from_dict(data: dict, source: str = "<dict>", base: Config = DEFAULT) -> Config:
    """Overlay a parsed TOML document on ``base``; unknown keys are errors (typos). A
    ``sensor`` array of tables replaces ``base``'s; without one, ``base``'s tables are kept
    and inherit the new top-level values (a command-line override reaches every sensor
    that does not set that key itself)."""
    sections = {}
    tables = base.sensor_tables
    for section, value in data.items():
        if section == "sensor":
            tables = _sensor_tables(value, source)
            continue
        if section not in _SECTIONS:
            known = ", ".join([*_SECTIONS, "sensor"])
            raise ConfigError(f"{section}: unknown section in {source} (known: {known})")
        current = getattr(base, section)
        sections[section] = replace(current, **_section_updates(section, value, current, source))
    cfg = _validate(replace(base, source=source, sensor_tables=tables, **sections))
    _validate_sensors(cfg)
    return cfg


def _hex(v: int) -> str:
    """A CAN id as users write it (0x7F8), shortened when absurdly long."""
    return _short(f"{'-' if v < 0 else ''}0x{abs(v):X}").strip("'")


def _sensor_label(index: int, name: str) -> str:
    return f"sensor[{index}] {name!r}"


def _sensor_tables(value, source: str) -> tuple[SensorTable, ...]:
    """The [[sensor]] tables of a document, each checked on its own (names and serial ids
    unique; the resolved values and the set are checked by :func:`_validate_sensors`)."""
    if isinstance(value, dict):
        raise ConfigError(
            "sensor: a single [sensor] table; write [[sensor]] (an array of tables, one per sensor)"
        )
    if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
        raise ConfigError(
            f"sensor = {_short(value)}: must be an array of tables ([[sensor]]), one per sensor"
        )
    if len(value) > MAX_SENSOR_ID + 1:
        raise ConfigError(f"sensor: {len(value)} tables, at most {MAX_SENSOR_ID + 1} sensors")
    out: list[SensorTable] = []
    names: dict[str, int] = {}
    ids: dict[int, int] = {}
    for index, t in enumerate(value):
        name = t.get("name")
        if name is None:
            raise ConfigError(
                f"sensor[{index}]: name is missing (every [[sensor]] needs a unique name, "
                'e.g. name = "x")'
            )
        if not isinstance(name, str) or not SENSOR_NAME.fullmatch(name):
            raise ConfigError(
                f"sensor[{index}]: name = {_short(name)}: must be a letter, then up to 31 "
                "letters, digits, '_' or '-' (it names the sensor's files and CSV rows)"
            )
        label = _sensor_label(index, name)
        if name in names:
            raise ConfigError(
                f"{label}: name = {name!r}: already the name of sensor[{names[name]}]; "
                "names must be unique"
            )
        names[name] = index
        try:
            table = _sensor_table(t, index, name, source)
        except ConfigError as exc:
            raise ConfigError(f"{label}: {exc}") from None
        if table.sensor in ids:
            raise ConfigError(
                f"{label}: sensor = {table.sensor}: already the sensor id of "
                f"{_sensor_label(ids[table.sensor], out[ids[table.sensor]].name)} (by default "
                "a table's index); serial sensor ids must be unique"
            )
        ids[table.sensor] = index
        out.append(table)
    return tuple(out)


def _sensor_table(t: dict, index: int, name: str, source: str) -> SensorTable:
    for key in t:
        if key not in SENSOR_KEYS and key not in SENSOR_SECTIONS:
            hint = (
                " — the bus settings are the top-level [protocol]; a sensor's CAN block is "
                "its can_base_id"
                if key == "protocol"
                else ""
            )
            known = ", ".join([*SENSOR_KEYS, *SENSOR_SECTIONS])
            raise ConfigError(f"{key}: unknown key in {source} (known: {known}){hint}")
    sensor = _coerce("", "sensor", t.get("sensor", index), 0)
    if not 0 <= sensor <= MAX_SENSOR_ID:
        raise ConfigError(f"sensor = {sensor}: a serial sensor id must lie in [0, {MAX_SENSOR_ID}]")
    can_base_id = t.get("can_base_id")
    if can_base_id is not None:
        can_base_id = _coerce("", "can_base_id", can_base_id, 0)
    axis = t.get("axis")
    if axis is not None:
        _unit_axis(axis)  # checked here; kept as written (normalising twice is not exact)
        axis = _coerce("", "axis", axis, ())
    overrides = []
    for section in SENSOR_SECTIONS:
        if section in t:
            current = _SECTIONS[section]()  # the keys and types; values come from the top
            updates = _section_updates(section, t[section], current, source)
            if updates:
                overrides.append((section, tuple(updates.items())))
    return SensorTable(name, sensor, can_base_id, axis, tuple(overrides))


def _unit_axis(value) -> tuple[float, float, float]:
    """``axis = [x, y, z]`` (a list or tuple of numbers) normalised; ConfigError for
    anything else."""
    v = _coerce("", "axis", list(value) if isinstance(value, tuple) else value, ())
    if len(v) != 3:
        raise ConfigError(
            f"axis = {_short(value)}: must be 3 numbers [x, y, z] (the input axis in the "
            "instrument frame)"
        )
    norm = math.hypot(*v)
    if not math.isfinite(norm):  # components near the float maximum
        big = max(abs(x) for x in v)
        v = tuple(x / big for x in v)
        norm = math.hypot(*v)
    if norm == 0:
        raise ConfigError(f"axis = {_short(value)}: a zero-length axis has no direction")
    return tuple(x / norm for x in v)


def _resolve_sensor(cfg: Config, t: SensorTable, label: str) -> SensorConfig:
    """The top-level values of ``cfg`` with the table's overrides, checked like a top-level
    configuration (errors prefixed with the sensor's label)."""
    sections = {sec: replace(getattr(cfg, sec), **dict(items)) for sec, items in t.overrides}
    p = cfg.protocol
    base = t.can_base_id if t.can_base_id is not None else p.can_base_id + OFFSET_SPAN * t.sensor
    if not _can_block_fits(base, p.can_extended_id):
        given = (
            f"can_base_id = {_hex(base)}"
            if t.can_base_id is not None
            else f"can_base_id (by default protocol.can_base_id + 0x10·sensor = {_hex(base)})"
        )
        fix = "" if t.can_base_id is not None else "; give can_base_id"
        raise ConfigError(f"{label}: {given}: {_CAN_BLOCK_REASON}{fix}")
    out = SensorConfig(
        instrument=sections.get("instrument", cfg.instrument),
        noise=sections.get("noise", cfg.noise),
        estimator=sections.get("estimator", cfg.estimator),
        protocol=replace(p, can_base_id=base),
        source=cfg.source,
        name=t.name,
        sensor=t.sensor,
        axis=None if t.axis is None else _unit_axis(t.axis),
    )
    try:
        return _validate(out)
    except ConfigError as exc:
        raise ConfigError(f"{label}: {exc}") from None


def _validate_sensors(cfg: Config) -> None:
    """Every sensor resolved and checked; their CAN blocks apart; the vector observable."""
    sensors = cfg.sensors  # resolves (and checks) each
    by_base = sorted(range(len(sensors)), key=lambda k: sensors[k].can_base_id)
    for lo, hi in zip(by_base, by_base[1:], strict=False):
        a, b = sensors[lo], sensors[hi]
        if b.can_base_id - a.can_base_id < OFFSET_SPAN:
            raise ConfigError(
                f"{_sensor_label(hi, b.name)}: can_base_id = {_hex(b.can_base_id)} overlaps "
                f"{_sensor_label(lo, a.name)} ({_hex(a.can_base_id)}): each sensor takes 16 ids "
                "(base + 0x00 … 0x0F), so base ids must differ by at least 0x10"
            )
    if not cfg.vector.enabled:
        return
    vb = cfg.vector.can_base_id
    for k, s in enumerate(sensors):
        if abs(s.can_base_id - vb) < OFFSET_SPAN:
            raise ConfigError(
                f"vector.can_base_id = {_hex(vb)} overlaps {_sensor_label(k, s.name)} "
                f"({_hex(s.can_base_id)}): the Vector block takes 16 ids too, so base ids "
                "must differ by at least 0x10"
            )
        if s.sensor > VECTOR_MAX_SENSOR_ID:
            raise ConfigError(
                f"vector.enabled = true: {_sensor_label(k, s.name)} has sensor = {s.sensor}: "
                f"the Vector frame names its sensors 0 … {VECTOR_MAX_SENSOR_ID} (a 16-bit mask)"
            )
    if len(sensors) < 3:
        raise ConfigError(
            f"vector.enabled = true: the vector needs at least 3 [[sensor]] tables with an "
            f"axis = [x, y, z] each (found {len(sensors)})"
        )
    for k, s in enumerate(sensors):
        if s.axis is None:
            raise ConfigError(
                f"vector.enabled = true: {_sensor_label(k, s.name)} has no axis = [x, y, z] "
                "(its input axis in the instrument frame)"
            )
    try:
        check_geometry([s.axis for s in sensors])
    except GeometryError as exc:
        names = ", ".join(repr(s.name) for s in sensors)
        raise ConfigError(f"vector.enabled = true: sensors {names}: {exc}") from None


def load_config(path: str | Path | None) -> Config:
    """Read a TOML configuration; None gives the built-in defaults."""
    if path is None:
        return DEFAULT
    path = Path(path)
    return from_dict(read_toml(path, "configuration"), str(path))


def read_toml(path: Path, what: str) -> dict:
    """The TOML table in ``path``; ConfigError for a missing path, a directory, a FIFO or
    device (checked before opening: never blocks), an unreadable or binary file, bad TOML."""
    try:
        check_input_file(path, f"{what} file")
    except InputFileError as exc:
        raise ConfigError(str(exc)) from None
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if len(data) > _MAX_TOML_BYTES:
        raise ConfigError(
            f"{path}: {len(data)} bytes is too large for a TOML {what} file "
            f"(limit {_MAX_TOML_BYTES // (1 << 20)} MiB; not a {what}?)"
        )
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path} is not a UTF-8 text file (not a TOML {what}?)") from None
    if "\x00" in text:
        raise ConfigError(f"{path} is a binary file, not a TOML {what}")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML (nested too deeply)") from None
