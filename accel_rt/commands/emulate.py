"""``accel-rt emulate``: run the emulated accelerometer on a pty, slcan-on-pty or a CAN bus.

The device plays a scenario (``--scenario F``, TOML; see ``accel_rt.emulator.scenario``)
on the instrument of ``--config F``. It prints the path the host must open, e.g.::

    serial-pty: open /dev/pts/7 (pyserial)
    slcan-pty:  can.Bus(interface="slcan", channel="/dev/pts/7", sleep_after_open=0)

The device powers up when the host opens the port (``--no-wait`` starts at once). With
``--link PATH`` a symlink at PATH always points at the current pty, so a host can reopen
it after a scenario's disconnect fault. ``--truth FILE`` (.npz or .csv) records what every
sample really was and every injected fault. Ends after ``--duration`` s (default: the
scenario's), or on Ctrl-C / SIGTERM (within 1 s, waiting or running).

Waiting for the host counts against the duration: a host that has not opened the port
within ``--host-timeout`` s (default: the duration; unbounded with ``--duration 0``)
ends the emulator with "emulate: no host opened PTY within N s" and exit status 1. Once the
host is there the scenario plays in full.

``--transport can`` uses python-can's ``udp_multicast`` bus on 239.74.163.2 by default,
which any other process of this machine can open (``accel-rt run -i udp_multicast -c
239.74.163.2``); python-can's ``virtual`` bus (``--interface virtual``) is in-process
only, and says so.

Exit status: 0 the scenario ended, or a signal stopped the running device; 1 no host
came within the host timeout; 2 a bad option, config or scenario; 130 / 143 SIGINT /
SIGTERM while still waiting for the host (the device never powered up).
"""

from __future__ import annotations

import gc
import math
import os
import signal
import sys
import threading
import time
from dataclasses import replace

from ..config import load_config
from ..emulator import CanBusTransport, Emulator, SerialPty, SlcanPty, Truth, load_scenario

NAME = "emulate"
DEFAULT_INTERFACE = "udp_multicast"  # python-can: UDP multicast, any local process can join
DEFAULT_GROUP = "239.74.163.2"  # python-can's UdpMulticastBus.DEFAULT_GROUP_IPv4
VIRTUAL_CHANNEL = "accel-rt"
NO_HOST = 1  # exit status: no host opened the port within the host timeout
HELP = "run the emulated accelerometer (serial pty, slcan pty or a python-can bus)"


def add_arguments(p):
    p.add_argument("--config", metavar="F", help="instrument TOML (default: built-in)")
    p.add_argument(
        "--scenario",
        metavar="F",
        help="scenario TOML (default: built-in: 1 g, 2° swing, no faults)",
    )
    p.add_argument(
        "--transport",
        choices=("serial-pty", "slcan-pty", "can"),
        default="serial-pty",
        help="serial-pty (default), slcan-pty, or can (python-can: --interface/--channel)",
    )
    p.add_argument(
        "--interface",
        default=None,
        help="python-can interface for --transport "
        f"can (default: {DEFAULT_INTERFACE}, reachable from other processes; "
        "virtual: this process only)",
    )
    p.add_argument(
        "--channel",
        default=None,
        help="python-can channel (default: "
        f"{DEFAULT_GROUP} for udp_multicast, {VIRTUAL_CHANNEL} otherwise)",
    )
    p.add_argument("--fd", action="store_true", help="CAN FD sample messages (14 per message)")
    p.add_argument("--truth", metavar="FILE", help="write the truth here (.npz or .csv)")
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="seconds to run (default: the scenario's; 0 = until stopped); the "
        "wait for the host counts: no host within S s ends it with status 1",
    )
    p.add_argument(
        "--host-timeout",
        type=float,
        metavar="S",
        help="give up (exit 1) when no host opened the port within S s "
        "(default: the duration; 0 = wait until stopped)",
    )
    p.add_argument(
        "--fast", action="store_true", help="as fast as the transport accepts instead of real time"
    )
    p.add_argument("--link", metavar="PATH", help="keep a symlink to the current pty here")
    p.add_argument(
        "--no-wait",
        action="store_true",
        help="start sampling at once instead of when the host opens the port",
    )
    p.add_argument(
        "--linger",
        type=float,
        default=0.0,
        metavar="S",
        help="keep the port open S seconds after the last frame (prints 'end' "
        "first), so a host can drain it before the pty closes",
    )
    p.add_argument("--quiet", action="store_true", help="print only the path line")


def _can_bus(args, fd: bool):
    """The bus for ``--transport can`` and the sentences that tell a host how to attach."""
    import can

    interface = args.interface or DEFAULT_INTERFACE
    channel = args.channel or (DEFAULT_GROUP if interface == "udp_multicast" else VIRTUAL_CHANNEL)
    notes = []
    try:
        bus = can.Bus(interface=interface, channel=channel, fd=fd)
    except (can.CanError, OSError, ImportError, ValueError) as exc:
        if args.interface is not None:  # asked for: say why it cannot be opened
            raise ValueError(
                f"--interface {interface} --channel {channel}: cannot open the bus ({exc})"
            ) from None
        notes.append(
            f"emulate: python-can's {interface} bus is unavailable here ({exc}); "
            f"falling back to the virtual bus"
        )
        interface, channel = "virtual", args.channel or VIRTUAL_CHANNEL
        bus = can.Bus(interface=interface, channel=channel, fd=fd)
    hint = f"can: python-can {interface} channel {channel}"
    if interface == "virtual":
        notes.append(
            f"emulate: python-can's virtual bus is in-process only: no other process "
            f"can open channel {channel!r}. To attach from another process use "
            f"--interface {DEFAULT_INTERFACE} (then: accel-rt run -i "
            f"{DEFAULT_INTERFACE} -c {DEFAULT_GROUP}; needs msgpack) or --transport "
            f"slcan-pty (then: accel-rt run -i slcan -c PTY)"
        )
    else:
        hint += f"; attach with: accel-rt run -i {interface} -c {channel}"
    return bus, hint, notes


def run(args) -> int:
    config = load_config(args.config)
    scenario = load_scenario(args.scenario, config)
    if args.fd:
        config = replace(config, protocol=replace(config.protocol, can_fd=True))
        scenario = replace(scenario, config=config)
    if args.duration is not None:
        if not args.duration >= 0 or math.isinf(args.duration):
            raise ValueError(
                f"--duration {args.duration}: must be a finite number ≥ 0 (0: until stopped)"
            )
        scenario = replace(scenario, duration=args.duration or math.inf)
    if args.host_timeout is not None and not (
        args.host_timeout >= 0 and math.isfinite(args.host_timeout)
    ):
        raise ValueError(
            f"--host-timeout {args.host_timeout}: must be a finite number ≥ 0 "
            "(0: wait until stopped)"
        )
    if args.truth and math.isinf(scenario.duration):
        raise ValueError("--truth needs a bounded --duration (the truth is kept in memory)")
    host_timeout = (
        scenario.duration if args.host_timeout is None else (args.host_timeout or math.inf)
    )
    # from here on SIGINT and SIGTERM only ask the device to stop (it ends within 1 s,
    # waiting for the host or running), so nothing is left half done
    stop = threading.Event()
    caught: list[int] = []

    def _stop(signum, _frame):
        caught.append(signum)
        stop.set()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _emulate(args, scenario, host_timeout, stop, caught)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _about_to_exit()


def _about_to_exit() -> None:
    """When this command is the process (``accel-rt emulate``), spare the interpreter's
    last collection over numba's and scipy's object graphs at exit (≈ 0.4 s on a loaded
    machine), so that a signal ends the process well within 1 s. Not when called in a
    longer-lived process (tests): its objects stay collectable there."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if (spec is not None and spec.name == "accel_rt.cli") or os.path.basename(
        sys.argv[0] if sys.argv else ""
    ) == "accel-rt":
        gc.freeze()


def _emulate(args, scenario, host_timeout: float, stop: threading.Event, caught: list) -> int:
    fd = scenario.config.protocol.can_fd
    bus = None
    notes: list[str] = []
    if args.transport == "serial-pty":
        tr = SerialPty(link=args.link)
        hint = f"serial-pty: open {tr.path} (pyserial)"
    elif args.transport == "slcan-pty":
        tr = SlcanPty(link=args.link, fd=fd)
        hint = f'slcan-pty: can.Bus(interface="slcan", channel="{tr.path}", sleep_after_open=0)'
    else:
        bus, hint, notes = _can_bus(args, fd)
        tr = CanBusTransport(bus, fd=fd)
    print(hint, flush=True)
    for n in notes:
        print(n, file=sys.stderr, flush=True)
    truth = Truth(scenario, record=bool(args.truth))
    em = Emulator(
        scenario,
        tr,
        pacing="fast" if args.fast else "realtime",
        truth=truth,
        wait_for_host=0 if args.no_wait else host_timeout,
        give_up=True,
    )
    try:
        rep = em.run(stop)
        if rep.started and args.linger > 0 and not rep.stopped:
            print("end", flush=True)
            t_end = time.monotonic() + args.linger
            while not stop.is_set() and time.monotonic() < t_end:
                stop.wait(min(0.05, t_end - time.monotonic()))
    finally:
        tr.close()
        if bus is not None:
            bus.shutdown()
    if not rep.started:
        if rep.stopped:  # a signal while waiting: nothing was emulated
            sig = caught[0] if caught else signal.SIGTERM
            if not args.quiet:
                print(
                    f"emulate: stopped by {signal.Signals(sig).name} while waiting for "
                    f"the host on {tr.path}",
                    file=sys.stderr,
                )
            return 128 + int(sig)
        print(f"emulate: no host opened {tr.path} within {host_timeout:g} s", file=sys.stderr)
        return NO_HOST
    if args.truth:
        path = truth.save(args.truth)
        if not args.quiet:
            print(f"truth: {path}", file=sys.stderr)
    if not args.quiet:
        print(f"emulate: {rep.summary()}", file=sys.stderr)
    return 0
