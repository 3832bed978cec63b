#!/usr/bin/env python3
"""HIL bench: a scenario end to end, the emulator and ``accel-rt run`` in separate processes.

For each scenario file the bench starts ``accel-rt emulate`` in its own process on a pty
(serial) or slcan-on-pty, behind a ``--link`` symlink (so the host can reopen it after a
disconnect), with ``--truth``; then the host, ``accel-rt run`` in its own process, on that
link (``--serial LINK``, or ``-i slcan -c LINK`` for CAN scenarios), publishing its Output
and Health frames on a second pty the bench holds (``--publish serial:PTY``) and writing
``--summary-json``. The bench reads the publish pty (decoding with ``firmware_protocol``,
each frame stamped with its arrival time), stops the host with SIGINT once the emulator
is done, and scores the outputs against the truth: accuracy per phase, latency (sample →
output frame readable by the bench), degraded outputs, and the accounting of every
injected fault against the host's counters (summary JSON and Health frames).

    python tools/hil_bench.py tools/scenarios/steps.toml
    python tools/hil_bench.py --all --duration 10 --json /tmp/bench.json
    python tools/hil_bench.py tools/scenarios/bit_errors.toml --transport slcan-pty

Exit status 1 when a scenario's faults are not all accounted for.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from accel_rt.config import load_config  # noqa: E402
from accel_rt.emulator import load_scenario, load_truth, raw_pty  # noqa: E402
from accel_rt.emulator.scoring import (  # noqa: E402
    HostRecord,
    faults_accounted,
    format_report,
    score,
)

SCENARIOS = ROOT / "tools" / "scenarios"


class _PublishPty:
    """A pty the host publishes on: its slave path for ``--publish serial:PATH``, the
    master read here on a thread, every chunk stamped with time.monotonic()."""

    def __init__(self) -> None:
        self.master, slave, self.path = raw_pty()
        self._slave = slave  # kept open: the master never sees EOF/EIO between host opens
        self.chunks: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._loop, daemon=True)
        self._th.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self.master], [], [], 0.05)
            if r:
                try:
                    data = os.read(self.master, 65536)
                except OSError:
                    break
                if data:
                    self.chunks.append((time.monotonic(), data))

    def close(self) -> None:
        time.sleep(0.1)
        self._stop.set()
        self._th.join(timeout=2)
        os.close(self.master)
        os.close(self._slave)


def run_scenario(
    path: Path, transport: str | None, duration: float | None, config: str | None, workdir: Path
) -> dict:
    cfg = load_config(config)
    sc = load_scenario(path, cfg)
    if duration is not None:
        sc = replace(sc, duration=duration)
    transport = transport or sc.transport
    link = workdir / f"{sc.name}.pty"
    truth_path = workdir / f"{sc.name}.truth.npz"
    summary_path = workdir / f"{sc.name}.summary.json"
    host_cfg = workdir / f"{sc.name}.config.toml"  # the scenario's instrument, for the host
    host_cfg.write_text(sc.config.to_toml())
    cmd = [
        sys.executable,
        "-m",
        "accel_rt.cli",
        "emulate",
        "--scenario",
        str(path),
        "--transport",
        transport,
        "--link",
        str(link),
        "--truth",
        str(truth_path),
        "--duration",
        str(sc.duration),
        "--linger",
        "1.0",
        "--host-timeout",
        "120",
    ]  # the host process may take a while to start
    if config:
        cmd += ["--config", config]
    delta0 = sc.config.instrument.delta0
    hop = max(1, round(0.01 / delta0))  # 100 outputs/s
    t0 = time.monotonic()
    emu = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    first = emu.stdout.readline()
    if not first:
        raise RuntimeError(f"emulator failed: {emu.stderr.read()}")
    pub = _PublishPty()
    src = (
        ["--serial", str(link)]
        if transport == "serial-pty"
        else ["-i", "slcan", "-c", str(link), "--bus-kwargs", "sleep_after_open=0"]
    )
    host_cmd = [
        sys.executable,
        "-m",
        "accel_rt.cli",
        "run",
        *src,
        "--hop",
        str(hop),
        "--max-gap",
        str(sc.config.estimator.max_gap),
        "--publish",
        f"serial:{pub.path}",
        "--summary-json",
        str(summary_path),
        "--health-period",
        "0.1",
        "--no-status",
    ]
    host_cmd += ["--config", str(host_cfg)]
    host = subprocess.Popen(
        host_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT
    )
    deadline = time.monotonic() + sc.duration + 60
    while time.monotonic() < deadline:  # "end": the device is done, the port still open
        line = emu.stdout.readline()
        if not line or line.strip() == "end":
            break
    time.sleep(0.3)  # the host drains the last bytes
    host.send_signal(signal.SIGINT)
    try:
        _, host_err = host.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        host.kill()
        _, host_err = host.communicate()
    _, err = emu.communicate(timeout=30)
    pub.close()
    wall = time.monotonic() - t0
    if emu.returncode != 0:
        raise RuntimeError(f"emulator exited {emu.returncode}: {err}")
    if host.returncode != 0 or not summary_path.exists():
        raise RuntimeError(f"accel-rt run exited {host.returncode}: {host_err}")
    summary = json.loads(summary_path.read_text())
    truth = load_truth(truth_path)
    bits = 32 if transport == "serial-pty" else 16
    rec = HostRecord.from_chunks(pub.chunks, summary, bits)
    rep = score(truth, rec, sc, sc.config.estimator.window)
    rep["transport"] = transport
    rep["wall_s"] = wall
    rep["pacing"] = truth.meta.get("pacing", {})
    rep["emulator_log"] = err.strip().splitlines()[-1] if err.strip() else ""
    rep["host_log"] = host_err.strip().splitlines()[-1] if host_err.strip() else ""
    rep["host_command"] = "accel-rt " + " ".join(host_cmd[3:])
    rep["faults_accounted"] = faults_accounted(rep)
    return rep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenarios", nargs="*", type=Path, help="scenario TOML files")
    ap.add_argument("--all", action="store_true", help="every file in tools/scenarios/")
    ap.add_argument(
        "--transport", choices=("serial-pty", "slcan-pty"), help="override the scenario's transport"
    )
    ap.add_argument("--duration", type=float, help="override the scenarios' duration, s")
    ap.add_argument("--config", help="instrument TOML")
    ap.add_argument("--json", type=Path, help="write all reports here")
    args = ap.parse_args(argv)
    paths = list(args.scenarios)
    if args.all:
        paths += sorted(SCENARIOS.glob("*.toml"))
    if not paths:
        ap.error("give scenario files or --all")
    reports = []
    failed = []
    with tempfile.TemporaryDirectory(prefix="hil-") as tmp:
        for p in paths:
            rep = run_scenario(p, args.transport, args.duration, args.config, Path(tmp))
            reports.append(rep)
            print(format_report(rep))
            pc = rep["pacing"]
            if pc:
                print(
                    f"  emulator pacing: {pc.get('achieved_rate', 0):.3f}/s vs "
                    f"{pc.get('nominal_rate', 0):.3f}/s, lateness p50 "
                    f"{pc.get('p50', 0) * 1e6:.0f} µs, p99 {pc.get('p99', 0) * 1e6:.0f} µs, "
                    f"max {pc.get('max', 0) * 1e6:.0f} µs ({rep['transport']})"
                )
            print(f"  faults accounted: {'yes' if rep['faults_accounted'] else 'NO'}\n")
            print(f"  host: {rep['host_log']}")
            if not rep["faults_accounted"]:
                failed.append(rep["scenario"])
    if args.json:
        args.json.write_text(json.dumps(reports, indent=1, default=float))
    if failed:
        print(f"unaccounted faults in: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
