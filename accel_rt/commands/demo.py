"""``accel-rt demo``: the emulated instrument and the estimator, end to end, in one process.

No hardware, no arguments needed. The emulator (``accel_rt.emulator``) plays the sensor —
the exact nonlinear damped pendulum with a 2° swing, white + AR(1) sensor noise, an
acceleration step and a kick, and a few line faults — and writes real serial frames
(``firmware_protocol``) into a pseudo-terminal (or slcan on a pty, ``--transport
slcan-pty``). The host side opens that pty with pyserial (or python-can's stock ``slcan``
interface), decodes the frames, runs the estimator and publishes Output frames; a live line
shows samples/s, acceleration ± σ, swing amplitude, gaps and CRC errors once a second.
The run ends with the estimated vs true acceleration (bias, RMS, max) and every counter.

The host side is one call, ``accel_rt.emulator.run_host`` (the interim host until the
demo is switched to the streaming runtime of ``accel-rt run``).
"""

from __future__ import annotations

import math
import sys
import threading
from dataclasses import replace

from .. import __version__
from ..config import from_dict, load_config
from ..emulator import Emulator, SerialPty, SlcanPty, Truth, load_scenario, run_host
from ..emulator.scenario import FaultSpec, Profile, Swing
from ..emulator.scoring import format_report, score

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
    d.add_argument("--compensation", choices=("none", "paper", "refined"),
                   help="compensation mode (config: refined)")
    d.add_argument("--sigma-white", type=float, help="sensor noise σ_AS, rad (config: 1e-6)")
    d.add_argument("--amplitude", type=float, default=2.0, help="initial swing, degrees (2)")
    d.add_argument("--g", type=float, default=1.0, help="true acceleration in g (1)")
    d.add_argument("--clean", action="store_true", help="no line faults")
    d.add_argument("--fast", action="store_true", help="as fast as the pty accepts")
    d.add_argument("--seed", type=int, default=1)


def _scenario(args):
    cfg = load_config(args.config)
    over = {}
    for key, section, name in (("frequency", "instrument", "frequency_hz"),
                               ("xi", "instrument", "xi"), ("window", "estimator", "window"),
                               ("compensation", "estimator", "compensation"),
                               ("sigma_white", "noise", "sigma_white")):
        v = getattr(args, key)
        if v is not None:
            over.setdefault(section, {})[name] = v
    if over:
        cfg = from_dict(over, "command line", base=cfg)
    if args.scenario:
        return replace(load_scenario(args.scenario, cfg), duration=args.duration)
    sc = load_scenario(None, cfg)
    T = args.duration
    faults = () if args.clean else (
        FaultSpec("bit_flip", probability=0.005),
        FaultSpec("duplicate_frame", at=(0.45 * T,)),
        FaultSpec("garbage", rate=0.5, options={"min_bytes": 1, "max_bytes": 40}),
    )
    return replace(sc, name="demo", duration=T, seed=args.seed,
                   profile=Profile(value=G * args.g, steps=((0.5 * T, 0.01),)),
                   swing=Swing(amplitude_deg=args.amplitude, kicks=((0.92 * T, 1.0),)),
                   faults=faults)


def run(args) -> int:
    if not args.duration > 0:
        raise ValueError(f"--duration {args.duration}: must be > 0 seconds")
    sc = _scenario(args)
    cfg = sc.config
    K = cfg.estimator.window
    delta0 = cfg.instrument.delta0
    if args.duration < 1.5 * K * delta0:
        raise ValueError(f"--duration {args.duration} s is shorter than 1.5 windows "
                         f"({1.5 * K * delta0:g} s): nothing to score; use a longer duration")
    tr = SerialPty() if args.transport == "serial-pty" else SlcanPty()
    kind = "serial" if args.transport == "serial-pty" else "slcan"
    truth = Truth(sc)
    em = Emulator(sc, tr, pacing="fast" if args.fast else "realtime", truth=truth,
                  wait_for_host=10.0)
    i = cfg.instrument
    print(f"accel-rt {__version__} demo: emulated instrument on {tr.path} ({args.transport}), "
          f"f = {i.frequency_hz:g} Hz, δ0 = {delta0 * 1e3:g} ms, K = {K}, ξ = {i.xi:g}, "
          f"swing {sc.swing.amplitude_deg:g}°, compensation = {cfg.estimator.compensation}, "
          f"{len(sc.faults)} fault kinds", flush=True)
    stop = threading.Event()
    pacing = {}
    dev_stop = threading.Event()
    dev = threading.Thread(target=lambda: pacing.update(r=em.run(dev_stop)), name="emulator",
                           daemon=True)
    last = {"samples": 0, "t": None}

    def live(host):
        c = host.c
        now = host.last_arrival or 0.0
        rate = 0.0
        if last["t"] is not None and now > last["t"]:
            rate = (c["samples_ok"] - last["samples"]) / (now - last["t"])
        last.update(samples=c["samples_ok"], t=now)
        o = host.out
        if o["accel"] and math.isfinite(o["sigma"][-1]):
            a = f"a = {o['accel'][-1]:.7f} ± {o['sigma'][-1]:.1e} m/s²  swing " \
                f"{math.degrees(o['amp'][-1]):.3f}°"
        else:
            have = min(host.buf.size, K)
            a = f"warming up ({have}/{K} samples)"
        print(f"  {rate:7.0f} samples/s  {a}  gaps {c['gaps']}  CRC errors "
              f"{c['crc_failures']}  resets {c['resets']}", flush=True)

    dev.start()
    host_result = {}

    def host_side():
        host_result["h"] = run_host((kind, tr.path), cfg, stop, on_tick=live)

    ht = threading.Thread(target=host_side, name="host", daemon=True)
    ht.start()
    try:
        while dev.is_alive():
            dev.join(timeout=0.2)
    except KeyboardInterrupt:
        dev_stop.set()
        dev.join(timeout=2.0)
    stop.set()
    ht.join(timeout=5.0)
    tr.close()
    if "h" not in host_result:
        print("accel-rt demo: the host side did not finish", file=sys.stderr)
        return 1
    h = host_result["h"]
    rep = score(truth.data(), h, sc, K)
    print(format_report(rep))
    if "r" in pacing:
        print(f"  device: {pacing['r'].summary()}")
    ok = rep["faults"]["lost_samples"]["ok"] and all(
        row.get("ok", True) for k, row in rep["faults"].items() if k != "lost_samples")
    print(f"  every injected fault accounted for: {'yes' if ok else 'NO'}")
    return 0
