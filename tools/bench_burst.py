"""Burst: a pty flooded with millions of samples at once against `accel-rt run` — RSS
growth, the time to stop after SIGTERM, the samples skipped (counted, not estimated).

    python tools/bench_burst.py [--samples 3000000] [--per-frame 256] [--max-lag 2]

A pseudo-terminal (``os.openpty``, raw) is the sensor; the host is a separate ``accel-rt
run --serial PTY --summary-json F --no-status`` process with the default configuration.
The bench writes a DeviceInfo and 1 s of 1 kHz frames (the host settles: estimator
precompute, warm-up), reads the host's RSS (/proc/PID/status VmRSS), then writes the
burst (``accel_rt.replay.synth.frames`` encoded with ``firmware_protocol.encode_serial``,
samples contiguous after the warm-up) from a thread as fast as the pty takes it, sampling
VmRSS every 10 ms. When every byte has been read off the pty by the host (FIONREAD on
the slave is 0) the host gets SIGTERM; the time until it has exited is the stop time.
The summary gives what it received (``samples_in``: must equal every sample sent),
estimated and skipped (``samples_behind``, of it ``samples_skipped_at_stop``).
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import platform
import signal
import struct
import subprocess
import sys
import tempfile
import termios
import threading
import time
import tty
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from accel_rt.replay import synth  # noqa: E402
from firmware_protocol import encode_serial  # noqa: E402


def vm(pid: int) -> dict:
    """VmRSS and VmHWM (KiB) of a process, {} once it is gone."""
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    out[line.split(":")[0]] = int(line.split()[1])
    except OSError:
        pass
    return out


def _holds(pid: int, path: str) -> bool:
    """The process has ``path`` open."""
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return False
    for fd in fds:
        try:
            if os.readlink(f"/proc/{pid}/fd/{fd}") == path:
                return True
        except OSError:
            pass
    return False


def _unread(fd: int) -> int:
    buf = fcntl.ioctl(fd, termios.FIONREAD, struct.pack("i", 0))
    return struct.unpack("i", buf)[0]


def _encode(counts, start: int, per_frame: int, boot: bool) -> bytes:
    units = synth.frames(counts, 1e-3, per_frame, index0=start)
    if not boot:
        units = units[1:]  # the BOOT DeviceInfo only once, at the start
    return b"".join(encode_serial(f) for _, fr in units for f in fr)


def burst(
    samples: int = 3_000_000,
    per_frame: int = 256,
    max_lag: float = 2.0,
    rate: float = 2e6,
    warm_s: float = 1.0,
    extra_args=(),
    timeout: float = 120.0,
) -> dict:
    """Run one burst against a host process; return the figures (see the module doc)."""
    rng = np.random.default_rng(5)
    n_warm = int(warm_s * 1000)
    t = np.arange(n_warm + samples) * 1e-3
    counts = np.round(2e-3 * np.sin(2 * np.pi * 5 * t) / 1e-9 + rng.normal(0, 50, t.size)).astype(
        np.int64
    )
    warm = _encode(counts[:n_warm], 0, 10, True)
    data = _encode(counts[n_warm:], n_warm, per_frame, False)
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    with tempfile.TemporaryDirectory() as tmp:
        summary = Path(tmp) / "summary.json"
        cmd = [
            sys.executable,
            "-m",
            "accel_rt.cli",
            "run",
            "--serial",
            name,
            "--max-lag",
            str(max_lag),
            "--summary-json",
            str(summary),
            "--no-status",
            *extra_args,
        ]
        host = subprocess.Popen(
            cmd,
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            err_lines: list = []
            t_lines: list = []

            def read_err():
                for line in host.stderr:
                    err_lines.append(line)
                    t_lines.append(time.monotonic())

            reader = threading.Thread(target=read_err, daemon=True)
            reader.start()
            # the host is up when it holds the port open (pyserial flushes the input on
            # open: nothing is written before)
            t_start = time.monotonic()
            while not _holds(host.pid, name):
                if host.poll() is not None or time.monotonic() - t_start > timeout:
                    raise RuntimeError("the host did not open the port: " + "".join(err_lines))
                time.sleep(0.02)
            time.sleep(0.2)
            for k in range(0, len(warm), 4096):  # 1 kHz-ish, 10 samples per frame
                os.write(master, warm[k : k + 4096])
                time.sleep(0.005)
            time.sleep(1.0)
            # settled: the host opens its port before it builds the estimator and loads
            # the compiled kernels (seconds on a loaded machine, tens of MB): the baseline
            # waits until its RSS has held within 1 MB for a second (at most 30 s)
            last, steady_since, t_settle = vm(host.pid).get("VmRSS", 0), time.monotonic(), 0.0
            while time.monotonic() - steady_since < 1.0 and t_settle < 30.0:
                time.sleep(0.1)
                t_settle += 0.1
                now_rss = vm(host.pid).get("VmRSS", 0)
                if abs(now_rss - last) > 1024:
                    last, steady_since = now_rss, time.monotonic()
            before = vm(host.pid)
            peak_rss = before.get("VmRSS", 0)
            done = threading.Event()
            wrote = {}

            def write():
                t0 = time.monotonic()
                view = memoryview(data)
                per_byte = samples / len(data)
                k = 0
                while k < len(view):
                    k += os.write(master, view[k : k + (1 << 16)])
                    if rate:  # paced: never ahead of ``rate`` samples/s
                        ahead = k * per_byte / rate - (time.monotonic() - t0)
                        if ahead > 0:
                            time.sleep(ahead)
                wrote["s"] = time.monotonic() - t0
                done.set()

            w = threading.Thread(target=write, daemon=True)
            w.start()
            t_written = None
            while not done.is_set() or _unread(slave):
                peak_rss = max(peak_rss, vm(host.pid).get("VmRSS", 0))
                if t_written is None and done.is_set():
                    t_written = time.monotonic()
                if host.poll() is not None:
                    break
                time.sleep(0.01)
            t_drained = time.monotonic()
            after = vm(host.pid)
            peak_rss = max(peak_rss, after.get("VmRSS", 0))
            t_term = time.monotonic()
            host.send_signal(signal.SIGTERM)
            while host.poll() is None:
                peak_rss = max(peak_rss, vm(host.pid).get("VmRSS", 0))
                if time.monotonic() - t_term > timeout:
                    host.kill()
                time.sleep(0.005)
            stop_s = time.monotonic() - t_term
            reader.join(5.0)
            summary_s = next(
                (
                    t - t_term
                    for t, line in zip(t_lines, err_lines, strict=True)
                    if line.startswith("accel-rt run summary:")
                ),
                None,
            )
            s = json.loads(summary.read_text()) if summary.exists() else {}
        finally:
            if host.poll() is None:
                host.kill()
                host.wait()
            os.close(master)
            os.close(slave)
    sent = n_warm + samples
    return {
        "python": platform.python_version(),
        "cores": os.cpu_count(),
        "load_avg": os.getloadavg()[0],
        "samples_burst": samples,
        "per_frame": per_frame,
        "burst_bytes": len(data),
        "max_lag_s": max_lag,
        "samples_sent": sent,
        "rate_asked_sps": rate,
        "burst_write_s": wrote.get("s"),
        "burst_rate_sps": samples / wrote["s"] if wrote.get("s") else None,
        "drain_after_write_s": t_drained - t_written if t_written else None,
        "rss_before_kib": before.get("VmRSS"),
        "hwm_before_kib": before.get("VmHWM"),
        "rss_peak_kib": peak_rss,
        "hwm_after_kib": after.get("VmHWM"),
        "rss_growth_kib": peak_rss - before.get("VmRSS", 0),
        "stop_after_sigterm_s": stop_s,
        "summary_after_sigterm_s": summary_s,
        "rc": host.returncode,
        "samples_in": s.get("samples_in"),
        "samples_used": s.get("samples_used"),
        "samples_behind": s.get("samples_behind"),
        "samples_skipped_at_stop": s.get("samples_skipped_at_stop"),
        "samples_before_info": s.get("samples_before_info"),
        "outputs": s.get("outputs"),
        "restarts": s.get("restarts"),
        "gaps": s.get("gaps"),
        "samples_lost": s.get("samples_lost"),
        "crc_failures": s.get("crc_failures"),
        "stderr": "".join(err_lines),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3_000_000)
    ap.add_argument("--per-frame", type=int, default=256)
    ap.add_argument("--max-lag", type=float, default=2.0)
    ap.add_argument(
        "--rate",
        type=float,
        default=2e6,
        help="samples/s the burst is written at, at most (0: as fast as the pty takes it)",
    )
    ap.add_argument("--json", metavar="F", help="also write the figures as JSON")
    a = ap.parse_args(argv)
    r = burst(a.samples, a.per_frame, a.max_lag, a.rate)
    print(
        f"python {r['python']}, {r['cores']} cores, load {r['load_avg']:.2f}; burst of "
        f"{a.samples} samples ({a.per_frame} per frame, {r['burst_bytes']} bytes, written "
        f"at ≤ {a.rate / 1e6:g} M samples/s) after 1 s at 1 kHz, default configuration, "
        f"--max-lag {a.max_lag:g}\n"
    )
    rate = r["burst_rate_sps"]
    rows = [
        ("burst written in (s)", f"{r['burst_write_s']:.2f}"),
        ("burst rate (samples/s)", f"{rate / 1e6:.2f} M" if rate else "—"),
        ("RSS before (KiB)", r["rss_before_kib"]),
        ("RSS peak during burst and stop (KiB)", r["rss_peak_kib"]),
        ("RSS growth (KiB)", r["rss_growth_kib"]),
        ("VmHWM before → after (KiB)", f"{r['hwm_before_kib']} → {r['hwm_after_kib']}"),
        (
            "stop after SIGTERM: summary said, process ended (s)",
            f"{r['summary_after_sigterm_s']:.3f}, {r['stop_after_sigterm_s']:.3f}",
        ),
        ("exit status", r["rc"]),
        ("samples sent / received (samples_in)", f"{r['samples_sent']} / {r['samples_in']}"),
        ("samples estimated (samples_used)", r["samples_used"]),
        ("samples skipped (samples_behind)", r["samples_behind"]),
        ("… of them at the stop (samples_skipped_at_stop)", r["samples_skipped_at_stop"]),
        ("outputs", r["outputs"]),
        (
            "gaps / samples lost / CRC failures",
            f"{r['gaps']} / {r['samples_lost']} / {r['crc_failures']}",
        ),
    ]
    print("| figure | value |\n| --- | ---: |")
    for k, v in rows:
        print(f"| {k} | {v} |")
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=1))
    if r["rc"] != 0:
        print(r["stderr"], file=sys.stderr)
    return 0 if r["rc"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
