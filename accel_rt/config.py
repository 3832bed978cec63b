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

    [protocol]
    can_base_id = 0x100
    can_extended_id = false
    can_fd = false

Validation errors name the key, the value and the reason, e.g.
``estimator.window = 3: need at least 4 samples to identify 3 unknowns``.
"""

from __future__ import annotations

import math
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

__all__ = ["ConfigError", "Instrument", "Noise", "Estimator", "Protocol", "Config", "DEFAULT",
           "load_config"]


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
        """The WindowEstimator these settings describe (keyword overrides win)."""
        i, e = self.instrument, self.estimator
        kwargs = dict(
            omega=i.omega, delta0=i.delta0, window=e.window, noise=self.noise.model(),
            xi=i.xi, basis=e.basis, compensation=e.compensation, delta_omega=e.delta_omega,
            k_alpha=i.k_alpha, nuisance_hz=e.nuisance_hz, drift=e.drift, robust=e.robust,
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

_SECTIONS = {"instrument": Instrument, "noise": Noise, "estimator": Estimator,
             "protocol": Protocol}


def _coerce(section, key, value, default):
    name = f"{section}.{key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{name} = {value!r}: must be true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} = {value!r}: must be an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{name} = {value!r}: must be a number")
        if not math.isfinite(value):
            raise ConfigError(f"{name} = {value!r}: must be finite")
        return float(value)
    if isinstance(default, tuple):
        if not isinstance(value, list) or not all(
                isinstance(x, int | float) and not isinstance(x, bool) for x in value):
            raise ConfigError(f"{name} = {value!r}: must be a list of numbers")
        return tuple(float(x) for x in value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{name} = {value!r}: must be a string")
        return value
    raise AssertionError(name)  # pragma: no cover


def _validate(cfg: Config) -> Config:
    i, n, e, p = cfg.instrument, cfg.noise, cfg.estimator, cfg.protocol
    checks = [
        (i.frequency_hz > 0, "instrument.frequency_hz", i.frequency_hz, "must be > 0"),
        (i.delta0 > 0, "instrument.delta0", i.delta0, "must be > 0 (seconds)"),
        (0 <= i.xi < 1, "instrument.xi", i.xi, "damping must satisfy 0 ≤ ξ < 1"),
        (i.k_alpha != 0, "instrument.k_alpha", i.k_alpha, "must be a non-zero scale factor"),
        (i.angle_lsb > 0, "instrument.angle_lsb", i.angle_lsb, "must be > 0 (rad per count)"),
        (0 <= i.device_serial < 2**32, "instrument.device_serial", i.device_serial,
         "must fit the protocol's uint32 serial number"),
        (n.sigma_white >= 0, "noise.sigma_white", n.sigma_white, "must be ≥ 0"),
        (n.sigma_ar1 >= 0, "noise.sigma_ar1", n.sigma_ar1, "must be ≥ 0"),
        (-1 < n.rho < 1, "noise.rho", n.rho, "must lie strictly between −1 and 1"),
        (n.sigma_white > 0 or n.sigma_ar1 > 0 or n.autocovariance, "noise.sigma_white",
         n.sigma_white, "the noise model has zero variance; set sigma_white or sigma_ar1"),
        (e.window >= 4, "estimator.window", e.window,
         "need at least 4 samples to identify 3 unknowns"),
        (e.basis in BASES, "estimator.basis", e.basis, f"choose one of {BASES}"),
        (e.compensation in COMPENSATIONS, "estimator.compensation", e.compensation,
         f"choose one of {COMPENSATIONS}"),
        (e.hop >= 1, "estimator.hop", e.hop, "must be ≥ 1"),
        (e.max_gap >= 0, "estimator.max_gap", e.max_gap, "must be ≥ 0"),
        (0 <= p.can_base_id < (1 << (29 if p.can_extended_id else 11)) - 0x10,
         "protocol.can_base_id", p.can_base_id,
         "must leave room for 16 ids below the top of the 11-bit (or 29-bit) id space"),
    ]
    for ok, key, value, reason in checks:
        if not ok:
            raise ConfigError(f"{key} = {value!r}: {reason}")
    w = i.omega * i.delta0
    if w >= math.pi:
        raise ConfigError(
            f"instrument.frequency_hz = {i.frequency_hz!r}: ω·δ0 = {w:.3g} ≥ π, the swing is "
            "above the Nyquist frequency of the sampling")
    return cfg


def from_dict(data: dict, source: str = "<dict>", base: Config = DEFAULT) -> Config:
    """Overlay a parsed TOML document on ``base``; unknown keys are errors (typos)."""
    sections = {}
    for section, value in data.items():
        if section not in _SECTIONS:
            raise ConfigError(f"{section}: unknown section in {source} (known: "
                              f"{', '.join(_SECTIONS)})")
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
                raise ConfigError(f"{section}.{key}: unknown key in {source} (known: "
                                  f"{', '.join(known)})")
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
    """The TOML table in ``path``; ConfigError ("no such {what} file", "not valid TOML")."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what} file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
