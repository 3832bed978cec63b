"""``accel-rt demo``: the emulated instrument and the streaming runtime, end to end.

No hardware, no arguments needed. The emulator (``accel_rt.emulator``, on a thread) plays
the sensor — the exact nonlinear damped pendulum with a 2° swing, white + AR(1) sensor
noise, an acceleration step and a kick, and a few line faults — and writes real serial
frames (``firmware_protocol``) into a pseudo-terminal (or slcan on a pty, ``--transport
slcan-pty``). The host side is the streaming runtime of ``accel-rt run``
(``accel_rt.stream.Runtime`` on the main thread, with the same ``SerialSource`` /
``CanSource`` driver and ``Pipeline``): it opens that pty with pyserial (or python-can's
stock ``slcan`` interface), decodes, estimates and publishes Output frames at 100 Hz; a
live line shows samples/s, acceleration ± σ, swing amplitude, gaps and CRC errors once a
second. The run ends with the published vs true acceleration (bias, RMS, max per phase),
latency, every counter, and the accounting of every injected fault.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from dataclasses import replace

from firmware_protocol import HealthState

from .. import __version__
from ..config import check_memory, from_dict, load_config
from ..dashboard import add_dashboard_argument, parse_address
from ..drivers import CanSource, LinkError, SerialSource
from ..drivers.slcan import open_can_bus
from ..emulator import Emulator, SerialPty, SlcanPty, Truth, load_scenario
from ..emulator.scenario import FaultSpec, Profile, Swing
from ..emulator.scoring import RecordingSink, faults_accounted, format_report, score
from ..stream import Pipeline
from ..stream.runtime import Runtime
from ._common import add_memory_budget_argument, check_number

G = 9.80665
NAME = "demo"
HELP = "run the emulated instrument and the estimator end to end, and score it"


def add_arguments(d):
    d.add_argument("--duration", type=float, default=10.0, help="seconds, real time (10)")
    d.add_argument("--config", metavar="F", help="instrument TOML (default: built-in)")
    d.add_argument("--scenario", metavar="F", help="scenario TOML instead of the demo's own")
    d.add_argument("--transport", choices=("serial-pty", "slcan-pty"), default="serial-pty")
    d.add_argument("--frequency", type=float, help="swing frequency f, Hz (config: 5)")
    d.add_argument("--window", type=int, help="window K, samples (config: 2000)")
    d.add_argument("--xi", type=float, help="damping ξ (config: 1e-3)")
    d.add_argument(
        "--compensation",
        choices=("none", "paper", "refined"),
        help="compensation mode (config: refined)",
    )
    d.add_argument("--sigma-white", type=float, help="sensor noise σ_AS, rad (config: 1e-6)")
    d.add_argument("--amplitude", type=float, default=2.0, help="initial swing, degrees (2)")
    d.add_argument("--g", type=float, default=1.0, help="true acceleration in g (1)")
    d.add_argument("--clean", action="store_true", help="no line faults")
    d.add_argument("--fast", action="store_true", help="as fast as the pty accepts")
    d.add_argument("--seed", type=int, default=1)
    add_memory_budget_argument(d)
    add_dashboard_argument(d, "the demo")


def _scenario(args):
    cfg = load_config(args.config)
    over = {}
    for key, section, name in (
        ("frequency", "instrument", "frequency_hz"),
        ("xi", "instrument", "xi"),
        ("window", "estimator", "window"),
        ("compensation", "estimator", "compensation"),
        ("sigma_white", "noise", "sigma_white"),
    ):
        v = getattr(args, key)
        if v is not None:
            over.setdefault(section, {})[name] = v
    if over:
        cfg = from_dict(over, "command line", base=cfg)
    if args.scenario:
        return replace(load_scenario(args.scenario, cfg), duration=args.duration)
    sc = load_scenario(None, cfg)
    T = args.duration
    faults = (
        ()
        if args.clean
        else (
            FaultSpec("bit_flip", probability=0.005),
            FaultSpec("duplicate_frame", at=(0.45 * T,)),
            FaultSpec("garbage", rate=0.5, options={"min_bytes": 1, "max_bytes": 40}),
        )
    )
    return replace(
        sc,
        name="demo",
        duration=T,
        seed=args.seed,
        profile=Profile(value=G * args.g, steps=((0.5 * T, 0.01),)),
        swing=Swing(amplitude_deg=args.amplitude, kicks=((0.92 * T, 1.0),)),
        faults=faults,
    )


def _source(kind: str, path: str, cfg):
    if kind == "serial":
        return SerialSource(path)
    layout = cfg.protocol.can_layout()

    def bus():
        try:
            return open_can_bus(interface="slcan", channel=path, sleep_after_open=0)
        except Exception as exc:  # noqa: BLE001 - python-can raises many kinds
            raise LinkError(f"cannot open slcan adapter {path}: {exc}") from None

    return CanSource(bus, layout, False, describe=f"slcan {path}")


def check_options(args) -> None:
    """The numeric options in their ranges (the instrument's go through the config's)."""
    check_number("--duration", args.duration, lo=0, lo_open=True, hi=1e6, unit="s")
    check_number("--amplitude", args.amplitude, lo=0, lo_open=True, hi=90, unit="degrees")
    check_number("--g", args.g, lo=-1000, hi=1000, unit="g")
    check_number("--seed", args.seed, lo=0, hi=2**63 - 1)
    check_number("--memory-budget", args.memory_budget, lo=0, lo_open=True, hi=1e7, unit="MB")
    if args.dashboard:
        parse_address(args.dashboard)


def run(args) -> int:
    check_options(args)
    sc = _scenario(args)
    cfg = sc.config
    check_memory(cfg)
    K = cfg.estimator.window
    delta0 = cfg.instrument.delta0
    if args.duration < 1.5 * K * delta0:
        raise ValueError(
            f"--duration {args.duration} s is shorter than 1.5 windows "
            f"({1.5 * K * delta0:g} s): nothing to score; use a longer duration"
        )
    dash = None
    if args.dashboard:  # before the emulator: a port in use is refused at once
        from ..dashboard import start_dashboard

        dash = start_dashboard(
            args.dashboard,
            delta0=delta0,
            window=K,
            meta={"title": f"accel-rt {__version__} demo", "source": "emulated instrument"},
            say=lambda m: print(m, flush=True),
            prog="accel-rt demo",
        )
    tr = SerialPty() if args.transport == "serial-pty" else SlcanPty()
    kind = "serial" if args.transport == "serial-pty" else "slcan"
    truth = Truth(sc)
    em = Emulator(
        sc, tr, pacing="fast" if args.fast else "realtime", truth=truth, wait_for_host=10.0
    )
    i = cfg.instrument
    hop = max(1, round(0.01 / delta0))  # 100 outputs/s
    print(
        f"accel-rt {__version__} demo: emulated instrument on {tr.path} ({args.transport}), "
        f"f = {i.frequency_hz:g} Hz, δ0 = {delta0 * 1e3:g} ms, K = {K}, ξ = {i.xi:g}, "
        f"swing {sc.swing.amplitude_deg:g}°, compensation = {cfg.estimator.compensation}, "
        f"{len(sc.faults)} fault kinds; host: the streaming runtime (accel-rt run), "
        f"hop {hop}",
        flush=True,
    )
    source = _source(kind, tr.path, cfg)
    pipeline = Pipeline(
        cfg.build_estimator(),
        hop=hop,
        max_gap=cfg.estimator.max_gap,
        index_bits=source.index_bits,
        angle_lsb=i.angle_lsb,
    )
    from ..jit import warm_estimator

    warm_estimator()  # a cold numba cache compiles now (one line says so), not mid-stream

    def live(frame, info, sink):
        rate = info.get("rate_hz", math.nan)
        est = sink.last
        if pipeline.sliding.warming_up or est is None or not len(est):
            have = min(pipeline.sliding.filled, K)
            a = f"{HealthState(frame.state).name.lower().replace('_', ' ')} ({have}/{K} samples)"
        else:
            a = (
                f"a = {est.acceleration[-1]:.7f} ± {est.sigma_acceleration[-1]:.1e} m/s²  "
                f"swing {math.degrees(est.amplitude[-1]):.3f}°"
            )
        rate_s = f"{rate:7.0f}" if math.isfinite(rate) else "      —"
        print(
            f"  {rate_s} samples/s  {a}  gaps {info.get('gaps', 0)}  CRC errors "
            f"{info.get('crc_failures', 0)}  resets {info.get('resets', 0)}",
            flush=True,
        )

    sink = RecordingSink(on_health=live)
    rt = Runtime(
        source,
        pipeline,
        [sink] if dash is None else [sink, dash],
        health_period=1.0,
        max_lag=2.0,
        log=lambda m: print(f"  host: {m}", flush=True),
    )
    pacing = {}
    dev_stop = threading.Event()

    def device():
        try:
            pacing["r"] = em.run(dev_stop)
        finally:
            time.sleep(0.5)  # the runtime drains the last frames
            rt.stop()

    dev = threading.Thread(target=device, name="emulator", daemon=True)

    def interrupt(*_):
        dev_stop.set()
        rt.stop()

    old = {s: signal.signal(s, interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # as accel-rt run: the reader thread gets the GIL quickly
    dev.start()
    try:
        summary = rt.run()
    except LinkError as exc:
        print(f"accel-rt demo: the host could not open the device: {exc}", file=sys.stderr)
        return 1
    finally:
        dev_stop.set()
        dev.join(timeout=5.0)
        sys.setswitchinterval(switch)
        for s, h in old.items():
            signal.signal(s, h)
        tr.close()
        if dash is not None:
            dash.close()  # the runtime closed it already, unless it never ran
    rep = score(truth.data(), sink.record(summary, source.index_bits), sc, K)
    print(format_report(rep))
    if "r" in pacing:
        print(f"  device: {pacing['r'].summary()}")
    print(f"  every injected fault accounted for: {'yes' if faults_accounted(rep) else 'NO'}")
    if dash is not None:
        print(f"  {dash.summary_line()}")
    return 0
