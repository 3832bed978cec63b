#!/usr/bin/env python3
"""HIL bench: a scenario end to end, emulator and host in separate processes, scored.

For each scenario file the bench starts ``accel-rt emulate`` in its own process on a pty
(serial) or slcan-on-pty, behind a ``--link`` symlink so that the host can reopen it after
a disconnect, with ``--truth``; the host side (``accel_rt.emulator.run_host`` — the interim
host until this bench is switched to ``accel-rt run``) opens the link with pyserial or
python-can's stock slcan interface and publishes Output frames. When the emulator exits,
the bench decodes the Output frames with ``firmware_protocol`` and scores them against the
truth: accuracy per phase, latency, degraded outputs, and the fault accounting.

    python tools/hil_bench.py tools/scenarios/steps.toml
    python tools/hil_bench.py --all --duration 10 --json /tmp/bench.json
    python tools/hil_bench.py tools/scenarios/bit_errors.toml --transport slcan-pty

Exit status 1 when a scenario's faults are not all accounted for.
"""

from __future__ import annotations

import argparse
import json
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
from accel_rt.emulator import format_report, load_scenario, load_truth, run_host, score  # noqa: E402

SCENARIOS = ROOT / "tools" / "scenarios"


def run_scenario(path: Path, transport: str | None, duration: float | None, config: str | None,
                 workdir: Path) -> dict:
    cfg = load_config(config)
    sc = load_scenario(path, cfg)
    if duration is not None:
        sc = replace(sc, duration=duration)
    transport = transport or sc.transport
    link = workdir / f"{sc.name}.pty"
    truth_path = workdir / f"{sc.name}.truth.npz"
    cmd = [sys.executable, "-m", "accel_rt.cli", "emulate", "--scenario", str(path),
           "--transport", transport, "--link", str(link), "--truth", str(truth_path),
           "--duration", str(sc.duration), "--linger", "1.0"]
    if config:
        cmd += ["--config", config]
    t0 = time.monotonic()
    emu = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           cwd=ROOT)
    first = emu.stdout.readline()
    if not first:
        raise RuntimeError(f"emulator failed: {emu.stderr.read()}")
    stop = threading.Event()
    result = {}
    kind = "serial" if transport == "serial-pty" else "slcan"

    def host():
        result["host"] = run_host((kind, str(link)), sc.config, stop)

    th = threading.Thread(target=host, daemon=True)
    th.start()
    deadline = time.monotonic() + sc.duration + 60
    while time.monotonic() < deadline:  # "end": the device is done, the port still open
        line = emu.stdout.readline()
        if not line or line.strip() == "end":
            break
    time.sleep(0.3)  # the host drains the last bytes
    stop.set()
    th.join(timeout=10)
    _, err = emu.communicate(timeout=30)
    wall = time.monotonic() - t0
    if emu.returncode != 0:
        raise RuntimeError(f"emulator exited {emu.returncode}: {err}")
    truth = load_truth(truth_path)
    rep = score(truth, result["host"], sc, sc.config.estimator.window)
    rep["transport"] = transport
    rep["wall_s"] = wall
    rep["pacing"] = truth.meta.get("pacing", {})
    rep["emulator_log"] = err.strip().splitlines()[-1] if err.strip() else ""
    ok = rep["faults"]["lost_samples"]["ok"] and all(
        row["ok"] for k, row in rep["faults"].items() if k != "lost_samples")
    rep["faults_accounted"] = bool(ok)
    return rep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenarios", nargs="*", type=Path, help="scenario TOML files")
    ap.add_argument("--all", action="store_true", help="every file in tools/scenarios/")
    ap.add_argument("--transport", choices=("serial-pty", "slcan-pty"),
                    help="override the scenario's transport")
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
                print(f"  emulator pacing: {pc.get('achieved_rate', 0):.3f}/s vs "
                      f"{pc.get('nominal_rate', 0):.3f}/s, lateness p50 "
                      f"{pc.get('p50', 0) * 1e6:.0f} µs, p99 {pc.get('p99', 0) * 1e6:.0f} µs, "
                      f"max {pc.get('max', 0) * 1e6:.0f} µs ({rep['transport']})")
            print(f"  faults accounted: {'yes' if rep['faults_accounted'] else 'NO'}\n")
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
