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

Validation errors name the key, the value and the reason, e.g.
``estimator.window = 3: need at least 4 samples to identify 3 unknowns``.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from firmware_protocol import CanLayout

from .estimation import (
    COMPENSATIONS,
    AR1Noise,
    AutocovarianceNoise,
    NoiseModel,
    WhiteNoise,
    WindowEstimator,
)
from .estimation.design import BASES
from .files import InputFileError, check_input_file

__all__ = [
    "ConfigError",
    "Instrument",
    "Noise",
    "Estimator",
    "Protocol",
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
class Config:
    instrument: Instrument = field(default_factory=Instrument)
    noise: Noise = field(default_factory=Noise)
    estimator: Estimator = field(default_factory=Estimator)
    protocol: Protocol = field(default_factory=Protocol)
    source: str = "<built-in defaults>"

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
        return "\n".join(out)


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

_SECTIONS = {"instrument": Instrument, "noise": Noise, "estimator": Estimator, "protocol": Protocol}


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
    name = f"{section}.{key}"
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
            0 <= p.can_base_id < (1 << (29 if p.can_extended_id else 11)) - 0x10,
            "protocol.can_base_id",
            p.can_base_id,
            "must leave room for 16 ids below the top of the 11-bit (or 29-bit) id space",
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
    period = 2 * math.pi / (i.omega * i.delta0)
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
    """ConfigError when the estimator would need more than the memory budget."""
    budget = memory_budget_mb() if budget_mb is None else budget_mb
    need = estimator_memory_bytes(cfg)
    if need <= budget * 1e6:
        return
    e = cfg.estimator
    culprit = "estimator.hop" if e.hop > 2 * e.window and e.hop > 4096 else "estimator.window"
    value = e.hop if culprit == "estimator.hop" else e.window
    raise ConfigError(
        f"{culprit} = {value} would need about {_size(need)} for the "
        f"estimator's weights and buffers (budget {budget:g} MB): lower "
        f"{culprit} or raise --memory-budget"
    )


def _size(n: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= scale:
            return f"{n / scale:.2g} {unit}" if n / scale < 10 else f"{n / scale:.0f} {unit}"
    return f"{n / 1e3:.0f} kB"


def from_dict(data: dict, source: str = "<dict>", base: Config = DEFAULT) -> Config:
    """Overlay a parsed TOML document on ``base``; unknown keys are errors (typos)."""
    sections = {}
    for section, value in data.items():
        if section not in _SECTIONS:
            raise ConfigError(
                f"{section}: unknown section in {source} (known: {', '.join(_SECTIONS)})"
            )
        if not isinstance(value, dict):
            raise ConfigError(f"{section} = {value!r}: must be a table ([{section}])")
        current = getattr(base, section)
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
        sections[section] = replace(current, **updates)
    return _validate(replace(base, source=source, **sections))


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
