"""Soak: `accel-rt run` against the emulator at 10 kHz for minutes — frames lost, RSS
growth, CPU share, capture completeness.

    python tools/bench_soak.py [--minutes 5] [--hop 10] [--scenario tools/scenarios/rate_10khz.toml]

The emulator (accel_rt.emulator, real-time pacing, 10 samples per serial frame, K = 2000
from the scenario's config) runs in this process on a pty; the host is a separate
``accel-rt run --serial PTY --publish serial --capture F --hop N`` process. Every 5 s the
host's RSS (/proc/PID/status VmRSS) and CPU time are sampled; RSS growth is measured from
the first minute's end (estimator, buffers, caches and the allocator's pools settled) to
the end. At the end the host gets SIGTERM; its summary (``--summary-json``) gives what
it received and estimated, and the capture files are decoded independently: capture
complete means every sample the emulator sent is in them, in order.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from accel_rt.drivers import read_capture  # noqa: E402
from accel_rt.emulator import Emulator, SerialPty, Truth, load_scenario  # noqa: E402
from firmware_protocol import SampleBlock, SerialDecoder  # noqa: E402


def proc_stat(pid):
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    cpu = (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")
    rss = 0
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1])
    return cpu, rss


def thread_cpu(pid) -> dict:
    """CPU seconds (user + system) of each of the process's threads (/proc/PID/task/TID/
    stat): "main" (the pipeline, sinks, status), the others by thread id — Python 3.11
    does not name OS threads; the runtime starts the capture writer, then the reader."""
    out: dict = {}
    tck = os.sysconf("SC_CLK_TCK")
    for tid in sorted(os.listdir(f"/proc/{pid}/task"), key=int):
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                parts = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        name = "main" if int(tid) == pid else f"tid {tid}"
        out[name] = (int(parts[11]) + int(parts[12])) / tck
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--hop", type=int, default=10)
    ap.add_argument("--scenario", default=str(ROOT / "tools/scenarios/rate_10khz.toml"))
    ap.add_argument("--capture-max-bytes", type=int, default=8 << 20)
    ap.add_argument("--json", metavar="F", help="also write the figures as JSON")
    ap.add_argument(
        "--host-root",
        metavar="DIR",
        default=str(ROOT),
        help="run the host from another checkout (its PYTHONPATH and cwd): before/after "
        "comparisons in the same hour, e.g. two soaks side by side",
    )
    a = ap.parse_args()
    load_start = os.getloadavg()[0]
    sc = load_scenario(a.scenario)
    duration = a.minutes * 60.0
    sc = replace(sc, duration=duration)
    cfg = sc.config
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "inst.toml").write_text(cfg.to_toml())
        link = tmp / "sensor"
        tr = SerialPty(link=str(link))
        em = Emulator(sc, tr, pacing="realtime", truth=Truth(sc))
        cap = tmp / "cap.artcap"
        summary = tmp / "summary.json"
        cmd = [
            sys.executable,
            "-m",
            "accel_rt.cli",
            "run",
            "--serial",
            str(link),
            "--config",
            str(tmp / "inst.toml"),
            "--hop",
            str(a.hop),
            "--publish",
            "serial",
            "--capture",
            str(cap),
            "--capture-max-bytes",
            str(a.capture_max_bytes),
            "--summary-json",
            str(summary),
            "--no-status",
        ]
        host = subprocess.Popen(
            cmd,
            cwd=a.host_root,
            env=dict(os.environ, PYTHONPATH=a.host_root),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        stop = threading.Event()
        rep_box = {}
        th = threading.Thread(target=lambda: rep_box.setdefault("rep", em.run(stop)), daemon=True)
        th.start()
        samples = []
        threads_at_1min = threads_end = None
        t0 = time.monotonic()
        while th.is_alive():
            th.join(5.0)
            if host.poll() is not None:
                break
            samples.append((time.monotonic() - t0, *proc_stat(host.pid)))
            if samples[-1][0] >= 60.0 and threads_at_1min is None:
                threads_at_1min = (samples[-1][0], thread_cpu(host.pid))
        if host.poll() is None:
            threads_end = (time.monotonic() - t0, thread_cpu(host.pid))
        time.sleep(1.0)
        host.send_signal(signal.SIGTERM)
        out, err = host.communicate(timeout=60)
        rep = rep_box.get("rep")
        s = json.loads(summary.read_text()) if summary.exists() else {}
        files = sorted(tmp.glob("cap*.artcap"), key=lambda p: (len(p.name), p.name))
        dec = SerialDecoder()
        cap_samples = cap_blocks = cap_bytes = 0
        expect = None
        in_order = True
        for p in files:
            for _, data in read_capture(p):
                cap_bytes += len(data)
                for f in dec.feed(data):
                    if isinstance(f, SampleBlock):
                        if expect is not None and f.first_index != expect:
                            in_order = False
                        expect = f.first_index + f.count
                        cap_samples += f.count
                        cap_blocks += 1
    t = np.array([x[0] for x in samples])
    cpu = np.array([x[1] for x in samples])
    rss = np.array([x[2] for x in samples])
    i1 = int(np.searchsorted(t, 60.0)) if t.size and t[-1] > 90 else 0
    growth_kib = int(rss[-1] - rss[i1]) if rss.size else 0
    cpu_share = (cpu[-1] - cpu[i1]) / (t[-1] - t[i1]) if t.size > i1 + 1 else float("nan")
    res = {
        "python": platform.python_version(),
        "cores": os.cpu_count(),
        "load_avg": os.getloadavg()[0],
        "load_avg_start": load_start,
        "minutes": a.minutes,
        "rate_hz": 1 / cfg.instrument.delta0,
        "window": cfg.estimator.window,
        "hop": a.hop,
        "emulator_samples_sent": rep.samples_sent if rep else None,
        "emulator_frames_sent": rep.units_sent if rep else None,
        "emulator_undelivered": rep.samples_undelivered if rep else None,
        "emulator_lateness_p99_us": rep.jitter().get("p99", float("nan")) * 1e6 if rep else None,
        "host_samples_in": s.get("samples_in"),
        "host_frames_ok": s.get("frames_ok"),
        "host_gaps": s.get("gaps"),
        "host_samples_lost": s.get("samples_lost"),
        "host_crc_failures": s.get("crc_failures"),
        "host_samples_behind": s.get("samples_behind"),
        "host_outputs": s.get("outputs"),
        "host_restarts": s.get("restarts"),
        "host_rate_hz": s.get("mean_rate_hz"),
        "host_jitter_rms_s": s.get("jitter_rms_s"),
        "capture_files": len(files),
        "capture_bytes": cap_bytes,
        "capture_samples": cap_samples,
        "capture_frames": cap_blocks,
        "capture_in_order": in_order,
        "rss_start_kib": int(rss[i1]) if rss.size else None,
        "rss_end_kib": int(rss[-1]) if rss.size else None,
        "rss_growth_kib": growth_kib,
        "cpu_share": cpu_share,
        "host_rc": host.returncode,
    }
    # where the CPU goes: each thread's share of one core over the same span as the
    # total (from the first minute's end; the whole run when it is shorter)
    if threads_end is not None:
        t_a, th_a = threads_at_1min if i1 and threads_at_1min else (0.0, {})
        span = threads_end[0] - t_a
        res["thread_cpu_share"] = {
            k: (v - th_a.get(k, 0.0)) / span
            for k, v in sorted(threads_end[1].items(), key=lambda kv: -kv[1])
            if span > 0 and v - th_a.get(k, 0.0) > 0.005 * span
        }
    lost = (res["emulator_samples_sent"] or 0) - (res["host_samples_in"] or 0)
    res["samples_lost_host"] = lost
    res["host_root"] = a.host_root
    print(
        f"host code: {a.host_root}; "
        f"python {res['python']}, {res['cores']} cores, load {load_start:.2f} → "
        f"{res['load_avg']:.2f}; "
        f"{res['rate_hz']:.0f} Hz, 10 samples/frame, K = {res['window']}, hop {a.hop}, "
        f"{a.minutes:g} min\n"
    )
    print("| figure | value |\n| --- | ---: |")
    rows = [
        ("frames sent by the emulator", res["emulator_frames_sent"]),
        ("samples sent by the emulator", res["emulator_samples_sent"]),
        ("samples received by the host", res["host_samples_in"]),
        ("frames / samples lost (gaps, lost)", f"{res['host_gaps']} / {res['host_samples_lost']}"),
        ("CRC failures", res["host_crc_failures"]),
        ("samples not estimated (behind)", res["host_samples_behind"]),
        ("outputs", res["host_outputs"]),
        ("capture: samples, in order", f"{cap_samples}, {in_order}"),
        ("capture files (rotation)", len(files)),
        ("RSS at 1 min → end (KiB)", f"{res['rss_start_kib']} → {res['rss_end_kib']}"),
        ("RSS growth (KiB)", growth_kib),
        ("host CPU share (one core)", f"{cpu_share:.1%}"),
        (
            "… by thread",
            ", ".join(f"{k} {v:.1%}" for k, v in res.get("thread_cpu_share", {}).items()),
        ),
        (
            "host achieved input rate (Hz)",
            f"{res['host_rate_hz']:.1f}" if res["host_rate_hz"] is not None else "—",
        ),
        ("emulator lateness p99 (µs)", f"{res['emulator_lateness_p99_us']:.0f}"),
    ]
    for k, v in rows:
        print(f"| {k} | {v} |")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    if host.returncode != 0:
        print(err, file=sys.stderr)


if __name__ == "__main__":
    main()
