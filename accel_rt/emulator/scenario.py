"""Scenario files: what the emulated device does, on top of the instrument config.

A scenario is a TOML file; every table and key is optional (defaults in brackets)::

    [scenario]
    name = "acceleration steps"
    duration = 20.0            # s of device time [10]
    seed = 1                   # every random choice derives from it [1]
    transport = "serial-pty"   # the HIL bench's default: serial-pty | slcan-pty

    [config]                   # overlay on the instrument config (same sections/keys as
    instrument = { xi = 0.01 } #   accel_rt.config); applied to device and host alike

    [device]
    serial = 0x1234            # DeviceInfo serial [instrument.device_serial]
    samples_per_frame = 10     # SampleBlock batching (serial ≤ 256; CAN FD ≤ 14; classic 1)
    info_period = 1.0          # DeviceInfo repeat period, s [1]
    clock_ppm = 0.0            # device clock error: samples come δ0/(1+ppm·1e-6) apart [0]
    boot_time = 0.05           # silence after a reboot, s [0.05]
    timestamps = true          # fill Samples.device_time_us (serial) [true]

    [profile]                  # acceleration a(t), m/s²
    value = 9.80665            # base value [9.80665]
    steps = [[5.0, 0.01]]      # (t s, Δa)
    ramps = [[8.0, 9.0, 0.02]] # (t_start, t_end, Δa)
    csv = "recorded.csv"       # optional table t,a added to the above (linear interpolation;
                               #   path relative to the scenario file)

    [swing]
    amplitude_deg = 2.0        # initial swing [2]
    phase = 0.3                # rad [0.3]
    kicks = [[3.0, 1.5]]       # scheduled kicks (t s, ±amplitude °): Δθ' = ω·A
    kick_rate = 0.0            # random kicks per second (Poisson) [0]
    kick_max_deg = 2.0         # random kick amplitude ~ U(0, max), random sign [2]

    [noise]                    # the device's sensor noise [the instrument config's noise]
    sigma_white = 1e-6
    sigma_ar1 = 5e-7
    rho = 0.95
    harmonics = [[50.0, 2e-7, 0.0]]   # disturbances (f Hz, amplitude rad, phase rad)
    quantize = true            # round to instrument.angle_lsb [true]

    [faults.NAME]              # NAME in FAULT_KINDS; give probability, rate and/or at
    probability = 0.01         # per sample frame (frame faults)
    rate = 0.5                 # per second (Poisson)
    at = [2.0, 7.5]            # scheduled, s of device time
    duration = 0.5             # stall / disconnect length, s
    ...                        # kind-specific keys: see FAULT_KEYS

    [[phases]]                 # scoring phases [split at the profile's steps and ramps]
    name = "rest"
    start = 0.0
    end = 5.0

Validation errors name the key, the value and the reason, like the instrument config.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..config import DEFAULT, Config, ConfigError, from_dict, read_toml

__all__ = [
    "FAULT_KINDS",
    "FAULT_KEYS",
    "FRAME_FAULTS",
    "Device",
    "Profile",
    "Swing",
    "SensorNoise",
    "FaultSpec",
    "Phase",
    "Scenario",
    "load_scenario",
    "scenario_from_dict",
]

#: Faults applied to one sample frame (or CAN message) each.
FRAME_FAULTS = ("bit_flip", "dropped_bytes", "drop_frame", "duplicate_frame")
#: Every fault the emulator injects.
FAULT_KINDS = FRAME_FAULTS + ("garbage", "reboot", "stall", "disconnect")
#: Extra keys per fault kind, with defaults.
FAULT_KEYS: dict[str, dict[str, float | int | bool]] = {
    "bit_flip": {"bits": 1},
    "dropped_bytes": {"max_bytes": 3},
    "drop_frame": {},
    "duplicate_frame": {},
    "garbage": {"min_bytes": 1, "max_bytes": 64},
    "reboot": {},
    "stall": {"duration": 0.2, "lose": False},
    "disconnect": {"duration": 1.0, "reboot": False},
}


@dataclass(frozen=True)
class Device:
    serial: int | None = None
    samples_per_frame: int = 10
    info_period: float = 1.0
    clock_ppm: float = 0.0
    boot_time: float = 0.05
    timestamps: bool = True


@dataclass(frozen=True)
class Profile:
    value: float = 9.80665
    steps: tuple[tuple[float, float], ...] = ()
    ramps: tuple[tuple[float, float, float], ...] = ()
    csv: str = ""
    table: tuple[tuple[float, ...], tuple[float, ...]] | None = None  # loaded from csv


@dataclass(frozen=True)
class Swing:
    amplitude_deg: float = 2.0
    phase: float = 0.3
    kicks: tuple[tuple[float, float], ...] = ()
    kick_rate: float = 0.0
    kick_max_deg: float = 2.0


@dataclass(frozen=True)
class SensorNoise:
    sigma_white: float = 1e-6
    sigma_ar1: float = 5e-7
    rho: float = 0.95
    harmonics: tuple[tuple[float, float, float], ...] = ()
    quantize: bool = True


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    probability: float = 0.0
    rate: float = 0.0
    at: tuple[float, ...] = ()
    options: dict = field(default_factory=dict)

    def option(self, key):
        return self.options.get(key, FAULT_KEYS[self.kind][key])


@dataclass(frozen=True)
class Phase:
    name: str
    start: float
    end: float


@dataclass(frozen=True)
class Scenario:
    name: str = "default"
    description: str = ""
    duration: float = 10.0
    seed: int = 1
    config: Config = DEFAULT
    device: Device = Device()
    profile: Profile = Profile()
    swing: Swing = Swing()
    noise: SensorNoise = SensorNoise()
    faults: tuple[FaultSpec, ...] = ()
    phases: tuple[Phase, ...] = ()
    source: str = "<built-in>"
    transport: str = "serial-pty"  # the bench's default transport for this scenario

    @property
    def device_serial(self) -> int:
        return (
            self.device.serial
            if self.device.serial is not None
            else self.config.instrument.device_serial
        )

    def fault(self, kind: str) -> FaultSpec | None:
        return next((f for f in self.faults if f.kind == kind), None)

    def scoring_phases(self) -> tuple[Phase, ...]:
        """The [[phases]] given, or phases split at every step and ramp corner."""
        if self.phases:
            return self.phases
        cuts = sorted(
            {t for t, _ in self.profile.steps} | {t for r in self.profile.ramps for t in r[:2]}
        )
        cuts = [c for c in cuts if 0 < c < self.duration]
        edges = [0.0, *cuts, self.duration]
        return tuple(
            Phase(f"{a:g}–{b:g} s", a, b) for a, b in zip(edges, edges[1:], strict=False) if b > a
        )

    def with_config(self, config: Config) -> Scenario:
        """The scenario on another instrument config (noise follows unless overridden)."""
        return replace(self, config=config)


def _err(key, value, reason):
    return ConfigError(f"{key} = {value!r}: {reason}")


def _num(key, v, *, lo=None, hi=None, lo_open=False, integer=False):
    if (
        isinstance(v, bool)
        or not isinstance(v, int | float)
        or (integer and not isinstance(v, int))
    ):
        raise _err(key, v, "must be an integer" if integer else "must be a number")
    if not math.isfinite(v):
        raise _err(key, v, "must be finite")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise _err(key, v, f"must be {'>' if lo_open else '≥'} {lo:g}")
    if hi is not None and v > hi:
        raise _err(key, v, f"must be ≤ {hi:g}")
    return v if integer else float(v)


def _rows(key, v, width):
    if not isinstance(v, list) or not all(
        isinstance(r, list)
        and len(r) == width
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in r)
        for r in v
    ):
        raise _err(key, v, f"must be a list of [{', '.join(['number'] * width)}] rows")
    return tuple(tuple(float(x) for x in r) for r in v)


def _table(name, data, known):
    if not isinstance(data, dict):
        raise _err(name, data, f"must be a table ([{name}])")
    for k in data:
        if k not in known:
            raise ConfigError(f"{name}.{k}: unknown key (known: {', '.join(known)})")
    return data


def _read_csv(path: Path, key: str):
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{key} = {str(path)!r}: no such file") from None
    t, a = [], []
    for row in csv.reader(text.splitlines()):
        if not row or row[0].lstrip().startswith("#"):
            continue
        try:
            t.append(float(row[0]))
            a.append(float(row[1]))
        except (ValueError, IndexError):
            if t:  # a header is allowed only on the first line
                raise _err(key, str(path), f"bad row {row!r}: need t,acceleration") from None
    if len(t) < 2 or any(b <= a_ for a_, b in zip(t, t[1:], strict=False)):
        raise _err(key, str(path), "need at least two rows with increasing t")
    return tuple(t), tuple(a)


def scenario_from_dict(
    data: dict, source: str = "<dict>", base_dir: Path | None = None, config: Config = DEFAULT
) -> Scenario:
    """Build and validate a Scenario from a parsed TOML document."""
    top = {"scenario", "config", "device", "profile", "swing", "noise", "faults", "phases"}
    for k in data:
        if k not in top:
            raise ConfigError(f"{k}: unknown section in {source} (known: {', '.join(sorted(top))})")
    s = _table(
        "scenario",
        data.get("scenario", {}),
        ("name", "description", "duration", "seed", "transport"),
    )
    transport = s.get("transport", "serial-pty")
    if transport not in ("serial-pty", "slcan-pty"):
        raise _err("scenario.transport", transport, "choose serial-pty or slcan-pty")
    name = s.get("name", Path(source).stem if source.endswith(".toml") else "default")
    duration = _num("scenario.duration", s.get("duration", 10.0), lo=0, lo_open=True)
    seed = _num("scenario.seed", s.get("seed", 1), lo=0, integer=True)
    if "config" in data:
        config = from_dict(
            _table("config", data["config"], ("instrument", "noise", "estimator", "protocol")),
            f"{source} [config]",
            base=config,
        )
    d = _table("device", data.get("device", {}), Device.__dataclass_fields__)
    dev = Device(
        serial=None
        if "serial" not in d
        else _num("device.serial", d["serial"], lo=0, hi=2**32 - 1, integer=True),
        samples_per_frame=_num(
            "device.samples_per_frame", d.get("samples_per_frame", 10), lo=1, hi=256, integer=True
        ),
        info_period=_num("device.info_period", d.get("info_period", 1.0), lo=0, lo_open=True),
        clock_ppm=_num("device.clock_ppm", d.get("clock_ppm", 0.0), lo=-1e5, hi=1e5),
        boot_time=_num("device.boot_time", d.get("boot_time", 0.05), lo=0),
        timestamps=bool(d.get("timestamps", True)),
    )
    p = _table("profile", data.get("profile", {}), ("value", "steps", "ramps", "csv"))
    ramps = _rows("profile.ramps", p.get("ramps", []), 3)
    for r in ramps:
        if not r[1] > r[0]:
            raise _err("profile.ramps", list(r), "need t_end > t_start")
    table = None
    if p.get("csv"):
        path = Path(p["csv"])
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        table = _read_csv(path, "profile.csv")
    prof = Profile(
        _num("profile.value", p.get("value", 9.80665)),
        _rows("profile.steps", p.get("steps", []), 2),
        ramps,
        p.get("csv", ""),
        table,
    )
    w = _table("swing", data.get("swing", {}), Swing.__dataclass_fields__)
    swing = Swing(
        _num("swing.amplitude_deg", w.get("amplitude_deg", 2.0), lo=0, hi=30),
        _num("swing.phase", w.get("phase", 0.3)),
        _rows("swing.kicks", w.get("kicks", []), 2),
        _num("swing.kick_rate", w.get("kick_rate", 0.0), lo=0),
        _num("swing.kick_max_deg", w.get("kick_max_deg", 2.0), lo=0, hi=30),
    )
    n = _table("noise", data.get("noise", {}), SensorNoise.__dataclass_fields__)
    cn = config.noise
    noise = SensorNoise(
        _num("noise.sigma_white", n.get("sigma_white", cn.sigma_white), lo=0),
        _num("noise.sigma_ar1", n.get("sigma_ar1", cn.sigma_ar1), lo=0),
        _num("noise.rho", n.get("rho", cn.rho), lo=-1, lo_open=True, hi=0.999999),
        _rows("noise.harmonics", n.get("harmonics", []), 3),
        bool(n.get("quantize", True)),
    )
    faults = []
    f_all = _table("faults", data.get("faults", {}), FAULT_KINDS)
    for kind, spec in f_all.items():
        key = f"faults.{kind}"
        extra = FAULT_KEYS[kind]
        spec = _table(key, spec, ("probability", "rate", "at", *extra))
        at = spec.get("at", [])
        if not isinstance(at, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) and x >= 0 for x in at
        ):
            raise _err(f"{key}.at", at, "must be a list of times ≥ 0 (s)")
        opts = {}
        for k2, default in extra.items():
            if k2 in spec:
                v = spec[k2]
                if isinstance(default, bool):
                    if not isinstance(v, bool):
                        raise _err(f"{key}.{k2}", v, "must be true or false")
                    opts[k2] = v
                else:
                    opts[k2] = _num(
                        f"{key}.{k2}", v, lo=0, lo_open=True, integer=isinstance(default, int)
                    )
        fs = FaultSpec(
            kind,
            _num(f"{key}.probability", spec.get("probability", 0.0), lo=0, hi=1),
            _num(f"{key}.rate", spec.get("rate", 0.0), lo=0),
            tuple(float(x) for x in sorted(at)),
            opts,
        )
        if kind in ("garbage",) and fs.option("min_bytes") > fs.option("max_bytes"):
            raise _err(f"{key}.min_bytes", fs.option("min_bytes"), "must be ≤ max_bytes")
        if not (fs.probability or fs.rate or fs.at):
            raise ConfigError(f"{key}: give probability, rate or at (the fault never fires)")
        if kind not in FRAME_FAULTS and fs.probability:
            raise _err(
                f"{key}.probability",
                fs.probability,
                "only frame faults have a per-frame probability; use rate or at",
            )
        faults.append(fs)
    phases = []
    ph = data.get("phases", [])
    if not isinstance(ph, list):
        raise _err("phases", ph, "must be an array of tables ([[phases]])")
    for k, item in enumerate(ph):
        item = _table(f"phases[{k}]", item, ("name", "start", "end"))
        start = _num(f"phases[{k}].start", item.get("start", 0.0), lo=0)
        end = _num(f"phases[{k}].end", item.get("end", duration), lo=0)
        if end <= start:
            raise _err(f"phases[{k}].end", end, f"must be > start = {start:g}")
        phases.append(Phase(str(item.get("name", f"phase {k + 1}")), start, end))
    scen = Scenario(
        str(name),
        str(s.get("description", "")),
        duration,
        seed,
        config,
        dev,
        prof,
        swing,
        noise,
        tuple(faults),
        tuple(phases),
        source,
        transport,
    )
    _check_device(scen)
    return scen


def _check_device(s: Scenario) -> None:
    inst = s.config.instrument
    ns = inst.delta0 * 1e9
    if abs(ns - round(ns)) > 1e-6 * ns or round(ns) >= 2**32:
        raise _err(
            "instrument.delta0", inst.delta0, "the device sends δ0 in whole nanoseconds (uint32)"
        )
    fr = inst.angle_lsb * 1e15
    if abs(fr - round(fr)) > 1e-6 * fr or not 1 <= round(fr) < 2**32:
        raise _err(
            "instrument.angle_lsb",
            inst.angle_lsb,
            "the device sends the LSB in whole femtoradians (uint32)",
        )


def load_scenario(path: str | Path | None, config: Config = DEFAULT) -> Scenario:
    """Read a scenario TOML file on top of ``config``; None gives the built-in default."""
    if path is None:
        return Scenario(config=config, noise=_noise_of(config))
    path = Path(path)
    return scenario_from_dict(read_toml(path, "scenario"), str(path), path.parent, config)


def _noise_of(config: Config) -> SensorNoise:
    n = config.noise
    return SensorNoise(n.sigma_white, n.sigma_ar1, n.rho)
