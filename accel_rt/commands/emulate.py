"""``accel-rt emulate``: run the emulated accelerometer on a pty, slcan-on-pty or a CAN bus.

The device plays a scenario (``--scenario F``, TOML; see ``accel_rt.emulator.scenario``)
on the instrument of ``--config F``. It prints the path the host must open, e.g.::

    serial-pty: open /dev/pts/7 (pyserial)
    slcan-pty:  can.Bus(interface="slcan", channel="/dev/pts/7", sleep_after_open=0)

The device powers up when the host opens the port (``--no-wait`` starts at once). With
``--link PATH`` a symlink at PATH always points at the current pty, so a host can reopen
it after a scenario's disconnect fault. ``--truth FILE`` (.npz or .csv) records what every
sample really was and every injected fault. Ends after ``--duration`` s (default: the
scenario's), or on Ctrl-C / SIGTERM.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from dataclasses import replace

from ..config import load_config
from ..emulator import CanBusTransport, Emulator, SerialPty, SlcanPty, Truth, load_scenario

NAME = "emulate"
HELP = "run the emulated accelerometer (serial pty, slcan pty or a python-can bus)"


def add_arguments(p):
    p.add_argument("--config", metavar="F", help="instrument TOML (default: built-in)")
    p.add_argument("--scenario", metavar="F", help="scenario TOML (default: built-in: 1 g, 2° "
                   "swing, no faults)")
    p.add_argument("--transport", choices=("serial-pty", "slcan-pty", "can"),
                   default="serial-pty", help="serial-pty (default), slcan-pty, or can "
                   "(python-can: --interface/--channel)")
    p.add_argument("--interface", default="virtual", help="python-can interface for --transport "
                   "can (virtual)")
    p.add_argument("--channel", default="accel-rt", help="python-can channel (accel-rt)")
    p.add_argument("--fd", action="store_true", help="CAN FD sample messages (14 per message)")
    p.add_argument("--truth", metavar="FILE", help="write the truth here (.npz or .csv)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="seconds to run (default: the scenario's; 0 = until stopped)")
    p.add_argument("--fast", action="store_true", help="as fast as the transport accepts "
                   "instead of real time")
    p.add_argument("--link", metavar="PATH", help="keep a symlink to the current pty here")
    p.add_argument("--no-wait", action="store_true",
                   help="start sampling at once instead of when the host opens the port")
    p.add_argument("--linger", type=float, default=0.0, metavar="S",
                   help="keep the port open S seconds after the last frame (prints 'end' "
                   "first), so a host can drain it before the pty closes")
    p.add_argument("--quiet", action="store_true", help="print only the path line")


def run(args) -> int:
    config = load_config(args.config)
    scenario = load_scenario(args.scenario, config)
    if args.fd:
        config = replace(config, protocol=replace(config.protocol, can_fd=True))
        scenario = replace(scenario, config=config)
    if args.duration is not None:
        if args.duration < 0:
            raise ValueError(f"--duration {args.duration}: must be ≥ 0 (0: until stopped)")
        scenario = replace(scenario, duration=args.duration or math.inf)
    if args.truth and math.isinf(scenario.duration):
        raise ValueError("--truth needs a bounded --duration (the truth is kept in memory)")
    fd = scenario.config.protocol.can_fd
    if args.transport == "serial-pty":
        tr = SerialPty(link=args.link)
        hint = f"serial-pty: open {tr.path} (pyserial)"
    elif args.transport == "slcan-pty":
        tr = SlcanPty(link=args.link, fd=fd)
        hint = (f'slcan-pty: can.Bus(interface="slcan", channel="{tr.path}", '
                "sleep_after_open=0)")
    else:
        import can

        bus = can.Bus(interface=args.interface, channel=args.channel, fd=fd)
        tr = CanBusTransport(bus, fd=fd)
        hint = f"can: python-can {args.interface} channel {args.channel}"
    print(hint, flush=True)
    truth = Truth(scenario, record=bool(args.truth))
    em = Emulator(scenario, tr, pacing="fast" if args.fast else "realtime", truth=truth,
                  wait_for_host=0 if args.no_wait else 3600.0)
    stop = threading.Event()

    stop_external = threading.Event()

    def _stop(*_):
        stop_external.set()
        stop.set()

    old = signal.signal(signal.SIGTERM, _stop)
    try:
        rep = em.run(stop)
    except KeyboardInterrupt:
        stop.set()
        rep = em.report
    finally:
        signal.signal(signal.SIGTERM, old)
        if args.linger > 0 and not stop_external.is_set():
            print("end", flush=True)
            time.sleep(args.linger)
        tr.close()
        if args.transport == "can":
            bus.shutdown()
    if args.truth:
        path = truth.save(args.truth)
        if not args.quiet:
            print(f"truth: {path}", file=sys.stderr)
    if not args.quiet:
        print(f"emulate: {rep.summary()}", file=sys.stderr)
    return 0
