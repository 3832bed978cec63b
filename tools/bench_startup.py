"""Start-up of the command line: wall time and peak memory of fresh processes
(docs/RUNTIME.md, "Start-up").

Each case runs ``--n`` times in a fresh subprocess; printed: best and median wall time
(``time.perf_counter`` around the process), the median CPU time (the child's user +
system time: what load on a shared machine changes least) and the largest peak RSS (the
child's own ``ru_maxrss`` from ``os.wait4``). Cases: the interpreter alone, ``import numpy, can,
serial`` (a reference), ``import accel_rt``, ``accel-rt --version``, ``--help``, ``run
--help``, and ``accel-rt run``'s own
start on a pseudo-terminal: the time from launching it until it has the port open (the pty
stops reporting a hang-up) and until its first bytes arrive (the DeviceInfo request it
sends once the port is open, as its reader thread starts), and on a python-can
``udp_multicast`` bus until its first message (the same request): on a bus, what is sent
before it is open never reaches it.

``--repo DIR`` (repeatable) measures other checkouts in the same run (``PYTHONPATH=DIR``;
the first is the default: this script's repository), so figures are compared under one
load. ``accel-rt`` is the console script beside the interpreter, or ``python -m
accel_rt.cli``.

    python tools/bench_startup.py --n 9
    python tools/bench_startup.py --n 5 --repo . --repo /tmp/before
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def _accel_rt() -> list[str]:
    script = Path(sys.executable).with_name("accel-rt")
    return [str(script)] if script.exists() else [sys.executable, "-m", "accel_rt.cli"]


def _env(repo: Path) -> dict:
    return dict(os.environ, PYTHONPATH=str(repo))


def one(cmd: list[str], env: dict) -> tuple[float, float, int]:
    """Wall seconds, CPU seconds (user + system) and peak RSS (bytes) of one fresh
    process running ``cmd``."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    dt = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    err = p.stderr.read().decode(errors="replace")
    p.stderr.close()
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit status {p.returncode}\n{err}")
    return dt, usage.ru_utime + usage.ru_stime, usage.ru_maxrss * 1024


def run_start(env: dict, timeout: float = 60.0) -> tuple[float, float]:
    """Seconds from launching ``accel-rt run --serial PTY`` until the port is open, and
    until the first bytes it sends arrive on our side."""
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(slave)  # a hang-up on the master until the host opens the port
    poll = select.poll()
    poll.register(master, select.POLLIN)
    cmd = [*_accel_rt(), "run", "--serial", path, "--no-status", "--duration", "60"]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t_open = t_bytes = None
    try:
        while time.perf_counter() - t0 < timeout:
            ev = poll.poll(2)
            if p.poll() is not None:
                raise SystemExit(f"accel-rt run ended early:\n{p.stderr.read().decode()}")
            hup = any(e & select.POLLHUP for _, e in ev)
            if t_open is None:
                if hup:
                    time.sleep(0.002)  # poll returns at once while hung up: no busy loop
                    continue
                t_open = time.perf_counter() - t0
            if t_open is not None and any(e & select.POLLIN for _, e in ev):
                if os.read(master, 4096):
                    t_bytes = time.perf_counter() - t0
                    break
        if t_bytes is None:
            raise SystemExit("accel-rt run sent nothing within the timeout")
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        p.stderr.close()
        os.close(master)
    return t_open, t_bytes


def run_start_can(env: dict, timeout: float = 60.0) -> float:
    """Seconds from launching ``accel-rt run -i udp_multicast -c GROUP`` until its first
    message (the DeviceInfo request, sent once the bus is open, as the reader starts)."""
    import can

    group = f"239.74.163.{100 + os.getpid() % 100}"
    bus = can.Bus(interface="udp_multicast", channel=group, receive_own_messages=False)
    cmd = [
        *_accel_rt(),
        "run",
        "-i",
        "udp_multicast",
        "-c",
        group,
        "--no-status",
        "--duration",
        "60",
    ]
    try:
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            while time.perf_counter() - t0 < timeout:
                if bus.recv(0.005) is not None:
                    return time.perf_counter() - t0
                if p.poll() is not None:
                    raise SystemExit(f"accel-rt run ended early:\n{p.stderr.read().decode()}")
            raise SystemExit("accel-rt run sent nothing on the bus within the timeout")
        finally:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            p.stderr.close()
    finally:
        bus.shutdown()


CASES = [
    ("python -c pass", [sys.executable, "-c", "pass"]),
    ("import numpy, can, serial", [sys.executable, "-c", "import numpy, can, serial"]),
    ("import accel_rt", [sys.executable, "-c", "import accel_rt"]),
    ("accel-rt --version", [*_accel_rt(), "--version"]),
    ("accel-rt --help", [*_accel_rt(), "--help"]),
    ("accel-rt run --help", [*_accel_rt(), "run", "--help"]),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=7, help="runs per case (7)")
    ap.add_argument(
        "--repo",
        action="append",
        type=Path,
        help="a checkout to measure (repeatable; default: this one)",
    )
    ap.add_argument("--no-run", action="store_true", help="skip accel-rt run's start")
    a = ap.parse_args()
    repos = a.repo or [HERE]
    print(
        f"# {a.n} fresh processes per case; load average "
        f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}; {os.cpu_count()} CPUs"
    )
    print("| checkout | case | best s | median s | median CPU s | max RSS MB |")
    print("| --- | --- | ---: | ---: | ---: | ---: |")
    for repo in repos:
        env = _env(repo.resolve())
        for name, cmd in CASES:
            runs = [one(cmd, env) for _ in range(a.n)]
            ts = [t for t, _, _ in runs]
            cpu = statistics.median(c for _, c, _ in runs)
            print(
                f"| {repo} | {name} | {min(ts):.3f} | {statistics.median(ts):.3f} | "
                f"{cpu:.3f} | {max(m for _, _, m in runs) / 2**20:.0f} |",
                flush=True,
            )
        if not a.no_run:
            starts = [run_start(env) for _ in range(a.n)]
            cans = [run_start_can(env) for _ in range(a.n)]
            for what, ts in (
                ("run --serial PTY: port open", [s[0] for s in starts]),
                ("run --serial PTY: first bytes sent", [s[1] for s in starts]),
                ("run -i udp_multicast: first message sent", cans),
            ):
                print(
                    f"| {repo} | {what} | {min(ts):.3f} | {statistics.median(ts):.3f} | | |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
