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
    duration = 0.5             # stall / disconnect / value-fault length, s
    sensor = 1                 # the one sensor it hits [every sensor]; not for LINK_FAULTS
    ...                        # kind-specific keys: see FAULT_KEYS
    [[faults.NAME]]            # an array of tables: the same kind several times (one sensor
    sensor = 2                 #   each, e.g. a bias step on sensor 2 and another on 3)

    [sensors]                  # several sensors on one link (`emulate --sensors N` overrides
    count = 3                  #   count) [1]; sensor k's parameters derive from the scenario
    axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]   # unit input axes in the instrument frame
                               #   [1: direction; 2: direction twice; >= 3: the cone, below]
    direction = [0, 0, 1]      # the direction of [profile]'s scalar a(t) in the instrument
                               #   frame [DEFAULT_DIRECTION: z tilted 2° towards azimuth 30°]
    frequency_spread = 0.03    # sensor k's f = f·(1 + spread·c_k), c_0 = 0, |c_k| <= 1 [0.03]
    damping_spread = 0.2       # ξ likewise [0.2]
    noise_spread = 0.25        # the [noise] sigmas likewise [0.25]
    can_base_ids = [0x100, 0x120, 0x140]   # [protocol.can_base_id + 0x10·k]

    [[phases]]                 # scoring phases [split at the profile's steps and ramps]
    name = "rest"
    start = 0.0
    end = 5.0

The instrument-frame acceleration is A(t) = a(t)·direction + V(t), with a(t) from
``[profile]`` (value, steps, ramps, csv) and V(t) from ``[profile]`` ``vector = [x, y, z]``,
``vector_steps = [[t, dx, dy, dz]]``, ``vector_ramps = [[t0, t1, dx, dy, dz]]`` (default 0);
sensor k measures its axis · A(t) (:func:`sensor_scenario`; A itself:
:func:`accel_rt.emulator.physics.acceleration_vector`). The default axes of N >= 3 sensors
lie on the cone of half-angle arccos(1/√3) about the instrument's z axis, equally spaced
in azimuth from x: an orthonormal (skewed) triad for 3, and for any N an isotropic
information matrix HᵀH = (N/3)·I. The default ``direction`` stands 2° off z (an instrument
not quite level), so the sensors of the cone read different components of g.

Validation errors name the key, the value and the reason, like the instrument config.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config import DEFAULT, Config, ConfigError, from_dict, read_toml

__all__ = [
    "FAULT_KINDS",
    "FAULT_KEYS",
    "FRAME_FAULTS",
    "LINK_FAULTS",
    "VALUE_FAULTS",
    "DEFAULT_DIRECTION",
    "Sensors",
    "default_axes",
    "sensor_axes",
    "sensor_scenario",
    "sensor_seed",
    "spread_coefficient",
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
#: Faults of the sensing element: the frames stay intact, the values are wrong.
VALUE_FAULTS = ("bias_step", "stuck", "noise_burst")
#: Every fault the emulator injects.
FAULT_KINDS = FRAME_FAULTS + ("garbage", "reboot", "stall", "disconnect", "silence") + VALUE_FAULTS
#: Faults of the shared link, not of one sensor (no ``sensor`` key).
LINK_FAULTS = ("garbage", "disconnect")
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
    # the sensor sends nothing (no samples, no DeviceInfo) for `duration` s; it keeps
    # sampling, so its index runs on and the host sees a gap
    "silence": {"duration": 1.0},
    # the angle gains `bias` (m/s² equivalent: bias/K_α rad) for `duration` s (inf: for good)
    "bias_step": {"bias": 1e-3, "duration": math.inf},
    # the angle holds its value at the onset for `duration` s
    "stuck": {"duration": 1.0},
    # extra white noise of `sigma` rad for `duration` s
    "noise_burst": {"sigma": 1e-5, "duration": 0.5},
}
#: Option keys that may be negative (every other numeric option must be > 0).
_SIGNED_OPTIONS = {("bias_step", "bias")}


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
    # the instrument-frame vector part V(t), added to a(t)·[sensors].direction
    vector: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vector_steps: tuple[tuple[float, ...], ...] = ()  # (t, dx, dy, dz)
    vector_ramps: tuple[tuple[float, ...], ...] = ()  # (t0, t1, dx, dy, dz)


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
    sensor: int | None = None  # the one sensor it hits; None: every sensor (or the link)
    position: int = -1  # its place in the scenario's list (seeds a link fault's schedule)

    def option(self, key):
        return self.options.get(key, FAULT_KEYS[self.kind][key])

    def hits(self, sensor: int) -> bool:
        return self.sensor is None or self.sensor == sensor


#: The default direction of ``[profile]``'s a(t) in the instrument frame: z, tilted 2°
#: towards azimuth 30° (so a cone's sensors read different parts of it).
DEFAULT_DIRECTION = (
    math.sin(math.radians(2.0)) * math.cos(math.radians(30.0)),
    math.sin(math.radians(2.0)) * math.sin(math.radians(30.0)),
    math.cos(math.radians(2.0)),
)


@dataclass(frozen=True)
class Sensors:
    """``[sensors]``: how many sensors share the link, and how they differ."""

    count: int = 1
    axes: tuple[tuple[float, float, float], ...] = ()  # (): the default for the count
    direction: tuple[float, float, float] = DEFAULT_DIRECTION
    frequency_spread: float = 0.03
    damping_spread: float = 0.2
    noise_spread: float = 0.25
    can_base_ids: tuple[int, ...] = ()  # (): protocol.can_base_id + 0x10·k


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
    sensors: Sensors = Sensors()
    sensor: int = 0  # which sensor of the link this scenario describes (sensor_scenario)
    link_seed: int | None = None  # the link's seed (link faults); None: seed

    @property
    def device_serial(self) -> int:
        return (
            self.device.serial
            if self.device.serial is not None
            else self.config.instrument.device_serial
        )

    def fault(self, kind: str) -> FaultSpec | None:
        return next((f for f in self.faults if f.kind == kind), None)

    def with_sensors(self, count: int) -> Scenario:
        """The scenario with ``count`` sensors (``emulate --sensors N``), validated."""
        sens = replace(self.sensors, count=count)
        _check_sensors(sens, self.faults, "--sensors")
        return replace(self, sensors=sens)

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
    top = {"scenario", "config", "device", "profile", "swing", "noise", "faults", "phases",
           "sensors"}  # fmt: skip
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
    p = _table(
        "profile",
        data.get("profile", {}),
        ("value", "steps", "ramps", "csv", "vector", "vector_steps", "vector_ramps"),
    )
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
        _vec3("profile.vector", p.get("vector", [0.0, 0.0, 0.0])),
        _rows("profile.vector_steps", p.get("vector_steps", []), 4),
        _rows("profile.vector_ramps", p.get("vector_ramps", []), 5),
    )
    for r in prof.vector_ramps:
        if not r[1] > r[0]:
            raise _err("profile.vector_ramps", list(r), "need t_end > t_start")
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
    for kind, specs in f_all.items():
        many = isinstance(specs, list)
        for j, spec in enumerate(specs if many else [specs]):
            fs = _fault(f"faults.{kind}" + (f"[{j}]" if many else ""), kind, spec)
            faults.append(replace(fs, position=len(faults)))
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
    sensors = _sensors(data.get("sensors", {}))
    _check_sensors(sensors, faults, "sensors.count")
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
        sensors,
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


def _fault(key: str, kind: str, spec) -> FaultSpec:
    extra = FAULT_KEYS[kind]
    spec = _table(key, spec, ("probability", "rate", "at", "sensor", *extra))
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
            elif (kind, k2) in _SIGNED_OPTIONS:
                opts[k2] = _num(f"{key}.{k2}", v)
            else:
                opts[k2] = _num(
                    f"{key}.{k2}", v, lo=0, lo_open=True, integer=isinstance(default, int)
                )
    sensor = None
    if "sensor" in spec:
        if kind in LINK_FAULTS:
            raise _err(
                f"{key}.sensor",
                spec["sensor"],
                f"{kind} is a fault of the shared link, not of one sensor",
            )
        sensor = _num(f"{key}.sensor", spec["sensor"], lo=0, hi=255, integer=True)
    fs = FaultSpec(
        kind,
        _num(f"{key}.probability", spec.get("probability", 0.0), lo=0, hi=1),
        _num(f"{key}.rate", spec.get("rate", 0.0), lo=0),
        tuple(float(x) for x in sorted(at)),
        opts,
        sensor,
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
    return fs


def _vec3(key, v) -> tuple[float, float, float]:
    if not (
        isinstance(v, list)
        and len(v) == 3
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
    ):
        raise _err(key, v, "must be a vector [x, y, z] of numbers")
    if not all(math.isfinite(x) for x in v):
        raise _err(key, v, "must be finite")
    return (float(v[0]), float(v[1]), float(v[2]))


def _unit(key, v) -> tuple[float, float, float]:
    x = _vec3(key, v)
    norm = math.sqrt(sum(c * c for c in x))
    if abs(norm - 1.0) > 1e-3:
        raise _err(key, v, f"must be a unit vector (its norm is {norm:.6g})")
    return x if norm == 1.0 else (x[0] / norm, x[1] / norm, x[2] / norm)


def _sensors(d) -> Sensors:
    d = _table("sensors", d, Sensors.__dataclass_fields__)
    axes = d.get("axes", [])
    if not isinstance(axes, list):
        raise _err("sensors.axes", axes, "must be a list of unit vectors [x, y, z]")
    axes = tuple(_unit(f"sensors.axes[{k}]", a) for k, a in enumerate(axes))
    count = _num("sensors.count", d.get("count", len(axes) or 1), lo=1, hi=256, integer=True)
    bases = d.get("can_base_ids", [])
    if not isinstance(bases, list):
        raise _err("sensors.can_base_ids", bases, "must be a list of CAN base ids")
    bases = tuple(
        _num(f"sensors.can_base_ids[{k}]", b, lo=0, hi=(1 << 29) - 0x10, integer=True)
        for k, b in enumerate(bases)
    )
    return Sensors(
        count,
        axes,
        _unit("sensors.direction", d["direction"]) if "direction" in d else DEFAULT_DIRECTION,
        _num("sensors.frequency_spread", d.get("frequency_spread", 0.03), lo=0, hi=0.5),
        _num("sensors.damping_spread", d.get("damping_spread", 0.2), lo=0, hi=0.9),
        _num("sensors.noise_spread", d.get("noise_spread", 0.25), lo=0, hi=0.9),
        bases,
    )


def _check_sensors(sens: Sensors, faults, key: str) -> None:
    n = sens.count
    if not 1 <= n <= 256:
        raise _err(key, n, "sensor ids are one byte: 1 … 256 sensors")
    if sens.axes and len(sens.axes) != n:
        raise _err(key, n, f"sensors.axes gives {len(sens.axes)} axes: give one per sensor")
    if sens.can_base_ids and len(sens.can_base_ids) != n:
        raise _err(
            key, n, f"sensors.can_base_ids gives {len(sens.can_base_ids)}: give one per sensor"
        )
    seen = set()
    for f in faults:
        if f.sensor is not None and f.sensor >= n:
            raise _err(f"faults.{f.kind}.sensor", f.sensor, f"there are {n} sensors (0 … {n - 1})")
        for k in range(n) if f.sensor is None else (f.sensor,):
            if (f.kind, k) in seen:
                raise ConfigError(
                    f"faults.{f.kind}: sensor {k} has two {f.kind} faults (one per kind and sensor)"
                )
            seen.add((f.kind, k))


# -- several sensors: sensor k's scenario ---------------------------------------------------

_CONE_COS = 1.0 / math.sqrt(3.0)


def spread_coefficient(k: int) -> float:
    """c_k in [−1, 1] for sensor k: 0, +1, −1, +1/2, −1/2, +3/4, −3/4, +1/4, −1/4, …
    (± the van der Corput sequence), so sensor k's parameters do not depend on the count."""
    if k <= 0:
        return 0.0
    j = (k + 1) // 2
    if j == 1:
        v = 1.0
    else:  # van der Corput (base 2) of j − 1, in (0, 1)
        v, f, m = 0.0, 0.5, j - 1
        while m:
            v += f * (m & 1)
            m >>= 1
            f *= 0.5
    return v if k % 2 else -v


def default_axes(count: int, direction=DEFAULT_DIRECTION) -> tuple[tuple[float, ...], ...]:
    """1 sensor: ``direction``; 2: a redundant pair on it; N >= 3: the cone of half-angle
    arccos(1/√3) about the instrument's z axis, azimuths 2πk/N from x (HᵀH = (N/3)·I)."""
    d = tuple(float(x) for x in direction)
    if count <= 2:
        return (d,) * count
    s = math.sqrt(1.0 - _CONE_COS**2)
    return tuple(
        (
            s * math.cos(2.0 * math.pi * k / count),
            s * math.sin(2.0 * math.pi * k / count),
            _CONE_COS,
        )
        for k in range(count)
    )


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def sensor_axes(scenario: Scenario) -> tuple[tuple[float, float, float], ...]:
    """The input axis of every sensor of the scenario's link (given, or the default)."""
    s = scenario.sensors
    return s.axes or default_axes(s.count, s.direction)


def sensor_seed(seed: int, sensor: int) -> int:
    """Sensor k's seed: the scenario's for sensor 0, a derived one (uint32) for k > 0."""
    if sensor == 0:
        return seed
    return int(np.random.SeedSequence([seed, 0x5E45, sensor]).generate_state(1)[0])


def sensor_scenario(scenario: Scenario, sensor: int) -> Scenario:
    """Sensor ``sensor``'s own scenario: its frequency, damping and noise spread by c_k
    (sensor 0 keeps the scenario's), its acceleration the projection of A(t) on its axis,
    its own seed, serial (+k), swing phase (+0.7·k rad) and the faults that hit it."""
    if not 0 <= sensor < scenario.sensors.count:
        raise ValueError(f"sensor {sensor}: the scenario has {scenario.sensors.count}")
    s = scenario.sensors
    axis = sensor_axes(scenario)[sensor]
    c_f, c_x, c_n = (spread_coefficient(sensor + j) if sensor else 0.0 for j in (0, 1, 2))
    inst = scenario.config.instrument
    inst = replace(
        inst,
        frequency_hz=inst.frequency_hz * (1.0 + s.frequency_spread * c_f),
        xi=inst.xi * (1.0 + s.damping_spread * c_x),
    )
    nz = scenario.noise
    g = 1.0 + s.noise_spread * c_n
    noise = replace(
        nz,
        sigma_white=nz.sigma_white * g,
        sigma_ar1=nz.sigma_ar1 * g,
        harmonics=tuple((f, a * g, ph) for f, a, ph in nz.harmonics),
    )
    profile = _projected_profile(scenario.profile, axis, s.direction)
    swing = replace(scenario.swing, phase=scenario.swing.phase + 0.7 * sensor)
    serial = scenario.device_serial
    device = replace(scenario.device, serial=(serial + sensor) & 0xFFFF_FFFF)
    faults = tuple(f for f in scenario.faults if f.hits(sensor))
    return replace(
        scenario,
        config=replace(scenario.config, instrument=inst),
        noise=noise,
        profile=profile,
        swing=swing,
        device=device if sensor else scenario.device,
        faults=faults,
        seed=sensor_seed(scenario.seed, sensor),
        sensor=sensor,
        link_seed=scenario.seed if scenario.link_seed is None else scenario.link_seed,
    )


def _projected_profile(p: Profile, axis, direction) -> Profile:
    """axis · (a(t)·direction + V(t)) as a scalar Profile (exactly ``p`` along direction)."""
    c = _dot(axis, direction)
    has_vector = any(p.vector) or p.vector_steps or p.vector_ramps
    if abs(c - 1.0) < 1e-15 and not has_vector:  # along the direction: a(t) itself
        return p
    steps = [(t, c * da) for t, da in p.steps] + [(r[0], _dot(axis, r[1:])) for r in p.vector_steps]
    ramps = [(a, b, c * da) for a, b, da in p.ramps] + [
        (r[0], r[1], _dot(axis, r[2:])) for r in p.vector_ramps
    ]
    table = None
    if p.table is not None:
        table = (p.table[0], tuple(c * a for a in p.table[1]))
    return Profile(
        c * p.value + _dot(axis, p.vector),
        tuple(sorted(steps)),
        tuple(ramps),
        p.csv,
        table,
    )
