"""Latency of `accel-rt run`: sample frame written by the device → output frame readable.

    python tools/bench_latency.py [--seconds 30] [--transport serial slcan slcan-stock]
                                  [--window 2000] [--bus-only]
                                  [--dashboard [--pairs N] [--before DIR]] [--gil]

The device side runs in this process: the emulator's physics (accel_rt.emulator.Physics,
default scenario: 1 g, 2° swing, white + AR(1) noise) quantized to counts, one sample per
frame at 1 kHz, paced against absolute deadlines, each frame's write time recorded. The
host is a separate process, ``accel-rt run`` with the default instrument (K = 2000,
refined compensation, hop 1), on

* serial: pty A carries samples to the host, which publishes Output frames on pty B
  (``--publish serial:B``); the bench reads B;
* slcan: ``-i slcan -c A`` on pty A, which ``accel-rt run`` opens as its buffered slcan
  bus (accel_rt.drivers.slcan: block reads, one drain per Output frame), Output frames go
  back on the same bus (``--publish can``, 3 classic messages per output); the bench
  reads A;
* slcan-stock: the same command with python-can's stock ``slcanBus`` (one byte per
  ``read()``, a drain per message), as ``-i slcan`` opens it once a python-can release
  reads in blocks (``STOCK_SLCAN_READS_BUFFERED`` forced): the before of the buffered bus;
* slcan-pr2028 (not in the default list): the stock bus with the read of python-can's main
  after PR #2028 (``read(in_waiting or 1)``, the first line out; the next python-can
  release's, which the version check would switch ``-i slcan`` to).

With ``--dashboard`` (serial only) the host runs without and with ``--dashboard
127.0.0.1:PORT`` in the same run, interleaved (``--pairs N`` alternations): once with a
script subscribed to ``/api/stream`` (the dashboard's own cost, no browser on the
machine), once with a headless Chromium (Debian's chromium + chromedriver, through
selenium) showing the page for the whole measured interval (the browser's CPU too). First
the dashboard's work measured in this process (``dashboard_costs``: what stays in the
run's process — publish and the feeder — and what the dashboard's own process does); last
a comparison of p50 and p99 per path against the run without the dashboard. The
dashboard's process (a child of the host) is not in the host CPU column: its share is
said below the table.

``--gil`` (alone, in this process, 60 s): a 1 kHz loop alone, with the dashboard's work on
a thread beside it, and with the real dashboard process and its feeder, interleaved in 2 s
slices — what the GIL costs the run, apart from the machine's load.

The floor is a bare echo process on the same topology (read(in_waiting or 1) from A,
write to B, or back to A), measured in the same run with the same frames. CPU share: the
host process's user + system time over the measured interval (/proc/PID/stat), as a share
of one core and per sample written (the figure to compare when a starved host fell behind);
load: the 1-minute load average at the end of each case. Prints a Markdown table; with an
slcan case (or ``--bus-only``, alone) first the slcan bus I/O costs, stock vs buffered, in
this process (``bus_costs``: CPU per message received and per Output frame sent, read()
calls and drains counted): the bus's share, apart from the pipeline.
"""

from __future__ import annotations

import argparse
import os
import platform
import select
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from accel_rt.config import DEFAULT, replace  # noqa: E402
from accel_rt.emulator import raw_pty  # noqa: E402
from firmware_protocol import (  # noqa: E402
    CanDecoder,
    CanEncoder,
    DeviceInfo,
    InfoFlags,
    Output,
    Request,
    SampleBlock,
    SerialDecoder,
    encode_serial,
)

ECHO = r"""
import sys, serial
a = serial.serial_for_url(sys.argv[1], timeout=0.02)
b = serial.serial_for_url(sys.argv[2], timeout=0.02) if sys.argv[2] != "-" else a
sys.stdout.write("ready\n"); sys.stdout.flush()
while True:
    d = a.read(a.in_waiting or 1)
    if d:
        b.write(d)
"""


# accel-rt run as `python -m accel_rt.cli` runs it; and with -i slcan on the stock bus
RUN = "import sys; from accel_rt.cli import main; sys.exit(main(sys.argv[1:]))"
STOCK_SLCAN = "import accel_rt.drivers.slcan as s; s.STOCK_SLCAN_READS_BUFFERED = True; " + RUN
# python-can main's slcanBus._read after PR #2028 (hardbyte/python-can e3d2655c), restated:
# read what is waiting (or wait up to the port timeout for one byte), return the first line
PR2028_SLCAN = (
    """
import serial
from can.exceptions import error_check
from can.interfaces.slcan import slcanBus
import accel_rt.drivers.slcan as s

class Pr2028SlcanBus(slcanBus):
    def _read(self, timeout):
        deadline = serial.Timeout(timeout)
        port, buf = self.serialPortOrig, self._buffer
        with error_check("Could not read from serial device"):
            while True:
                buf += port.read(port.in_waiting or 1)
                ends = [i for i in (buf.find(self._OK), buf.find(self._ERROR)) if i >= 0]
                if ends:
                    end = min(ends) + 1
                    line = buf[:end].decode()
                    del buf[:end]
                    return line
                if deadline.expired():
                    return None

s.STOCK_SLCAN_READS_BUFFERED = True
s.slcanBus = Pr2028SlcanBus
"""
    + RUN
)


def slcan_line(frame) -> bytes:
    return f"t{frame.arbitration_id:03X}{len(frame.data)}{frame.data.hex().upper()}\r".encode()


class SlcanParser:
    def __init__(self):
        self.buf = b""
        self.dec = CanDecoder()

    def feed(self, data):
        self.buf += data
        out = []
        *lines, self.buf = self.buf.split(b"\r")
        for ln in lines:
            if ln[:1] != b"t" or len(ln) < 5:
                continue
            try:
                cid, n = int(ln[1:4], 16), int(ln[4:5])
                payload = bytes.fromhex(ln[5 : 5 + 2 * n].decode())
            except ValueError:
                continue
            out += self.dec.feed_frame(cid, payload, False)
        return out


def angles(n, cfg):
    from accel_rt.emulator import Physics, load_scenario

    sc = load_scenario(None, cfg)
    blk = Physics(sc).block(n)
    return np.rint(blk.angle / cfg.instrument.angle_lsb).astype(np.int64)


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def tree_cpu_seconds(root: int) -> float:
    """CPU seconds of ``root`` and every process below it (a browser's processes)."""
    kids: dict = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            kids.setdefault(ppid, []).append(int(d))
    total, todo = 0.0, [root]
    while todo:
        pid = todo.pop()
        try:
            total += cpu_seconds(pid)
        except (OSError, ValueError, IndexError):
            pass
        todo += kids.get(pid, [])
    return total


def rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


class Device:
    """Writes frames at absolute deadlines; records each frame's write time."""

    def __init__(self, fd, frames, period, keys):
        self.fd, self.frames, self.period, self.keys = fd, frames, period, keys
        self.t_write = {}
        self.late = []
        self.stop = threading.Event()
        self.done = threading.Event()

    def run(self, start_at):
        t0 = start_at
        for k, (key, data) in enumerate(zip(self.keys, self.frames, strict=True)):
            if self.stop.is_set():
                break
            target = t0 + k * self.period
            while True:
                d = target - time.monotonic()
                if d <= 0:
                    break
                time.sleep(d if d < 0.002 else d - 0.001)
            os.write(self.fd, data)
            t = time.monotonic()
            if key is not None:
                self.t_write[key] = t
            self.late.append(t - target)
        self.done.set()


class Reader:
    """Collects (key, receive time) of what comes back, via a decode function."""

    def __init__(self, fd, decode):
        self.fd, self.decode = fd, decode
        self.got = []
        self.requests = 0
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._loop, daemon=True)
        self.th.start()

    def _loop(self):
        while not self.stop.is_set():
            if not select.select([self.fd], [], [], 0.05)[0]:
                continue
            try:
                data = os.read(self.fd, 65536)
            except OSError:
                return
            t = time.monotonic()
            for key in self.decode(data):
                if key == "request":
                    self.requests += 1
                else:
                    self.got.append((key, t))


def serial_keys(dec, kind):
    def f(data):
        out = []
        for fr in dec.feed(data):
            if isinstance(fr, Request):
                out.append("request")
            elif kind == "output" and isinstance(fr, Output):
                out.append(fr.sample_index)
            elif kind == "echo" and isinstance(fr, SampleBlock):
                out.append(fr.first_index)
        return out

    return f


def can_keys(parser, kind):
    def f(data):
        out = []
        for fr in parser.feed(data):
            if isinstance(fr, Request):
                out.append("request")
            elif kind == "output" and isinstance(fr, Output):
                out.append(fr.sample_index)  # low 16 bits
            elif kind == "echo" and isinstance(fr, SampleBlock):
                out.append(fr.first_index)
        return out

    return f


def build_frames(transport, x):
    if transport == "serial":
        info = encode_serial(DeviceInfo(1, 1_000_000, flags=InfoFlags.BOOT))
        frames = [encode_serial(SampleBlock(i, (int(x[i]),))) for i in range(x.size)]
        keys = list(range(x.size))
    else:
        enc = CanEncoder()
        info = b"".join(
            slcan_line(f) for f in enc.encode(DeviceInfo(1, 1_000_000, flags=InfoFlags.BOOT))
        )
        frames = [
            b"".join(slcan_line(f) for f in enc.encode(SampleBlock(i & 0xFFFF, (int(x[i]),))))
            for i in range(x.size)
        ]
        keys = [i & 0xFFFF for i in range(x.size)]
    return info, frames, keys


def latencies(dev, reader, lo_key_index, wrap):
    lat = []
    n_keys = len(dev.keys)
    for key, t in reader.got:
        tw = dev.t_write.get(key)
        if tw is None:
            continue
        lat.append(t - tw)
    del n_keys, lo_key_index, wrap
    return np.asarray(lat)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _browser(url):
    """A headless Chromium showing ``url`` (the system's chromium and chromedriver)."""
    import shutil

    from selenium import webdriver

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        opts.add_argument(a)
    opts.add_argument("--window-size=1280,1400")
    drv = webdriver.Chrome(
        options=opts,
        service=webdriver.ChromeService(
            executable_path=shutil.which("chromedriver") or "/usr/bin/chromedriver"
        ),
    )
    drv.get(url)
    return drv


class _SseReader:
    """A script subscribed to /api/stream (counts the messages): the dashboard's own cost
    in the host, without a browser's CPU on the machine."""

    def __init__(self, url):
        import urllib.request

        self.messages = 0
        self.stop = threading.Event()
        self._r = urllib.request.urlopen(url, timeout=30)
        threading.Thread(target=self._loop, daemon=True).start()

    def _loop(self):
        while not self.stop.is_set():
            line = self._r.readline()
            if not line:
                return
            self.messages += line.startswith(b"data: ")


#: the host's last stderr line about the dashboard's queue (updates queued, dropped)
DASHBOARD_LINE: dict = {}


def measure(transport, mode, cfg_path, x, seconds, warm, before=None):
    host = {"slcan-stock": STOCK_SLCAN, "slcan-pr2028": PR2028_SLCAN}.get(transport, RUN)
    transport = "slcan" if transport.startswith("slcan") else transport
    a_m, a_s, a_name = raw_pty()
    b_m = b_s = None
    if transport == "serial":
        b_m, b_s, b_name = raw_pty()
    info, frames, keys = build_frames(transport, x)
    if transport == "slcan":
        # 16-bit keys repeat every 65.5 s; keep the measured span inside one cycle
        pass
    if mode == "echo":
        cmd = [sys.executable, "-c", ECHO, a_name, b_name if transport == "serial" else "-"]
    elif transport == "serial":
        cmd = [
            sys.executable,
            "-m",
            "accel_rt.cli",
            "run",
            "--serial",
            a_name,
            "--publish",
            f"serial:{b_name}",
            "--config",
            str(cfg_path),
            "--no-status",
        ]
        if mode.startswith("dashboard"):
            port = _free_port()
            cmd += ["--dashboard", f"127.0.0.1:{port}"]
    else:
        cmd = [
            sys.executable,
            "-c",
            host,
            "run",
            "-i",
            "slcan",
            "-c",
            a_name,
            "--bus-kwargs",
            "sleep_after_open=0",
            "--publish",
            "can",
            "--config",
            str(cfg_path),
            "--no-status",
        ]
    out_fd = b_m if transport == "serial" else a_m
    kind = "echo" if mode == "echo" else "output"
    decode = (
        serial_keys(SerialDecoder(), kind)
        if transport == "serial"
        else can_keys(SlcanParser(), kind)
    )
    reader = Reader(out_fd, decode)
    req_reader = None
    if transport == "serial" and mode != "echo":
        req_reader = Reader(a_m, serial_keys(SerialDecoder(), "none"))
    proc = subprocess.Popen(
        cmd,
        cwd=before if mode == "dashboard-sse-before" else ROOT,
        env=(dict(os.environ, PYTHONPATH=str(before)) if mode == "dashboard-sse-before" else None),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    drv = sse = None
    try:
        # wait for the far side to have the port open
        end = time.monotonic() + 60
        if mode == "echo":
            proc.stdout.readline()
        else:
            rr = req_reader or reader
            while rr.requests == 0 and time.monotonic() < end:
                time.sleep(0.01)
        if mode == "dashboard":  # the page open and subscribed before the first sample
            drv = _browser(f"http://127.0.0.1:{port}/")
        sse = (
            _SseReader(f"http://127.0.0.1:{port}/api/stream")
            if mode.startswith("dashboard-sse")
            else None
        )
        os.write(a_m, info)
        time.sleep(0.05)
        dev = Device(a_m, frames, 1e-3, keys)
        t_start = time.monotonic() + 0.05
        th = threading.Thread(target=dev.run, args=(t_start,), daemon=True)
        th.start()
        time.sleep(warm)
        cpu0, w0 = cpu_seconds(proc.pid), time.monotonic()
        dash0 = (
            tree_cpu_seconds(proc.pid) - cpu0 if mode in ("dashboard", "dashboard-sse") else None
        )
        if drv is not None:
            b0 = tree_cpu_seconds(drv.service.process.pid)
        n0, s0 = len(reader.got), len(dev.late)
        dev.done.wait(seconds + warm + 30)
        time.sleep(0.2)
        cpu1, w1 = cpu_seconds(proc.pid), time.monotonic()
        if dash0 is not None:  # the dashboard's process: the host's child
            dash1 = tree_cpu_seconds(proc.pid) - cpu1
            DASHBOARD_LINE.setdefault("child", []).append((dash1 - dash0) / (w1 - w0))
        if drv is not None:
            share = (tree_cpu_seconds(drv.service.process.pid) - b0) / (w1 - w0)
            DASHBOARD_LINE.setdefault("browser", []).append(share)
        written = len(dev.late) - s0
        got = reader.got[n0:]
        reader.got = got
        lat = latencies(dev, reader, 0, 0)
        cpu = (cpu1 - cpu0) / (w1 - w0)
        late = np.asarray(dev.late)
        # CPU per sample written: the host's cost even where it fell behind (a starved host
        # gets less CPU than its share; this figure is then the one to compare)
        per_sample = (cpu1 - cpu0) / written if written else float("nan")
        if drv is not None:  # the page drew what it was sent (or the row says it did not)
            DASHBOARD_LINE["page"] = drv.find_element("id", "acceleration").text
        return lat, cpu, late, per_sample
    finally:
        if drv is not None:
            drv.quit()
        if sse is not None:
            sse.stop.set()
            DASHBOARD_LINE["sse"] = sse.messages
        reader.stop.set()
        if req_reader:
            req_reader.stop.set()
        proc.terminate()
        try:
            _, err = proc.communicate(timeout=10)
            for line in (err or "").splitlines():
                if "dashboard http" in line and mode != "dashboard-sse-before":
                    DASHBOARD_LINE["line"] = line
        except subprocess.TimeoutExpired:
            proc.kill()
        for fd in (a_m, a_s, b_m, b_s):
            if fd is not None:
                os.close(fd)


def _counting(f, calls, key):
    def counted(*a, **k):
        calls[key] += 1
        return f(*a, **k)

    return counted


def bus_costs(n=20000, m=2000):
    """slcan bus I/O alone, in this process, stock vs buffered (the same bytes for both):
    CPU per message received from a burst of ``n`` sample frames already written, with the
    ``read()`` calls per message; CPU per Output frame sent (3 messages), with the drains
    per frame. Markdown rows."""
    from can.interfaces.slcan import slcanBus

    from accel_rt.drivers.slcan import BufferedSlcanBus, send_messages

    enc = CanEncoder()
    data = b"".join(
        slcan_line(f) for i in range(n) for f in enc.encode(SampleBlock(i & 0xFFFF, (i,)))
    )
    out = enc.encode_messages(
        Output(
            sequence=1,
            sample_index=7,
            acceleration_nms2=9806650000,
            sigma=0.01,
            amplitude=0.03,
            flags=0,
        )
    )
    rows = []
    for cls in (slcanBus, BufferedSlcanBus):
        master, slave, name = raw_pty()
        bus = cls(name, sleep_after_open=0)
        port = bus.serialPortOrig
        calls = {"read": 0, "flush": 0}
        for meth in calls:
            setattr(port, meth, _counting(getattr(port, meth), calls, meth))
        writer = threading.Thread(target=os.write, args=(master, data), daemon=True)
        c0 = time.process_time()
        writer.start()
        got = 0
        while got < n and bus.recv(1.0) is not None:
            got += 1
        c1 = time.process_time()
        reads = calls["read"]
        stop = threading.Event()

        def sink(stop=stop, master=master):
            while not stop.is_set():
                if select.select([master], [], [], 0.05)[0]:
                    os.read(master, 65536)

        th = threading.Thread(target=sink, daemon=True)
        th.start()
        time.sleep(0.05)
        calls["flush"] = 0
        c2 = time.process_time()
        for _ in range(m):
            send_messages(bus, out, 0.1)
        c3 = time.process_time()
        drains = calls["flush"]
        stop.set()
        th.join()
        bus.shutdown()
        os.close(master)
        os.close(slave)
        rows.append(
            f"| {cls.__name__} | {got} | {(c1 - c0) / got * 1e6:.1f} | "
            f"{reads / got:.2f} | {(c3 - c2) / m * 1e6:.1f} | {drains / m:g} |"
        )
    return rows


def dashboard_costs(seconds: float = 300.0, drain: int = 200, feed: int = 50):
    """The dashboard's work at the bench's rate (1 kHz, hop 1: one estimate per published
    batch), in this process. The run's side: CPU per ``DashboardSink.publish`` (a reference
    into the drop-oldest queue) and per feeder drain of ``feed`` batches (50 ms of them:
    packed into numpy columns and sent through a real pipe, ``accel_rt.dashboard.wire``) —
    the only dashboard work left in the run's process, holding its GIL. The dashboard
    process's side: CPU per drain of ``drain`` batches (0.2 s of them: decimation, spans,
    the update's JSON) over ``seconds`` s of estimates, and per Allan deviation of the full
    buffer (every 3 s). Markdown rows."""
    import json
    import socket
    from multiprocessing.connection import Connection

    from accel_rt.dashboard import DashboardSink, DropOldestQueue
    from accel_rt.dashboard.state import LiveState
    from accel_rt.dashboard.wire import decode, encode_block, pack
    from accel_rt.stream.sliding import Estimates

    z = np.zeros(1)

    def one(i):
        return Estimates(
            np.array([i]), z, z, z, z + 0.03, z, z, z + 9.80665, z + 1e-6,
            np.zeros(1, np.int64), np.zeros(1, bool), z + 1995.0, np.zeros(1, bool),
        )  # fmt: skip

    t0 = time.time()
    # the run's side: publish, then the feeder's drain → pack → send (a reader on the
    # pipe's other end, as the dashboard's process)
    sink = DashboardSink(DropOldestQueue())
    batches = [one(i) for i in range(feed)]
    times = [np.array([t0 + i * 1e-3]) for i in range(feed)]
    a, b = socket.socketpair()
    ca, cb = Connection(a.detach()), Connection(b.detach())
    got = []
    rd = threading.Thread(target=lambda: [got.append(cb.recv_bytes()) for _ in range(400)])
    rd.start()
    pub = feedcpu = 0.0
    worst = 0.0
    for _ in range(400):
        c0 = time.process_time()
        for e, tt in zip(batches, times, strict=True):
            sink.publish((), e, tt)
        c1 = time.process_time()
        w0 = time.perf_counter()
        items = sink.queue.drain()
        ca.send_bytes(encode_block(pack([(it[1], it[2]) for it in items]), len(items), 0, 0))
        w1 = time.perf_counter()
        c2 = time.process_time()
        pub += c1 - c0
        feedcpu += c2 - c1
        worst = max(worst, w1 - w0)
    rd.join()
    ca.close()
    cb.close()
    assert len(got) == 400 and decode(got[-1])[1]["t"].size == feed
    n_pub = 400 * feed
    # the dashboard process's side, on the blocks it receives
    st = LiveState(delta0=1e-3, window=2000)
    per, n_drain = 0.0, int(seconds * 1000 / drain)
    for d in range(n_drain):
        ests = [(t0 + (d * drain + k) * 1e-3, one(d * drain + k)) for k in range(drain)]
        msgs = [
            decode(encode_block(pack(ests[j : j + feed]), feed, 0, 0))
            for j in range(0, drain, feed)
        ]  # what the feeder sent in those 0.2 s
        c0 = time.process_time()
        json.dumps(st.ingest(msgs))
        per += time.process_time() - c0
    c0 = time.process_time()
    al = st.allan()
    c_allan = time.process_time() - c0
    return [
        f"| run's process | `publish` (a reference into the queue), per batch | "
        f"{pub / n_pub * 1e6:.2f} µs | {pub / n_pub * 1000:.2%} |",
        f"| run's process | feeder: drain + pack + send of {feed} batches (50 ms at 1 kHz) | "
        f"{feedcpu / 400 * 1e6:.0f} µs (longest {worst * 1e6:.0f} µs wall) | "
        f"{feedcpu / 400 / 0.05:.2%} |",
        f"| dashboard's process | drain of {drain} one-estimate batches (0.2 s at 1 kHz) | "
        f"{per / n_drain * 1e3:.2f} ms | {per / n_drain / 0.2:.1%} |",
        f"| dashboard's process | Allan deviation of {st.allan_points} estimates "
        f"({'independent' if al and al['independent'] else 'overlapping'}) | "
        f"{c_allan * 1e3:.1f} ms | {c_allan / 3.0:.1%} |",
    ]


def gil_contention(seconds: float = 60.0, segment: float = 2.0) -> list[str]:
    """The dashboard's work beside a 1 kHz loop in one process, on a thread (as before commit
    7b489f4) and in its own process (now), against the loop alone: what the GIL costs the
    run, apart from the machine's load (the three are interleaved in ``segment`` s
    slices, so the load's bursts fall on all of them alike). The loop: at each 1 ms
    deadline, a small numpy step (an estimation step's stand-in) and one published
    one-estimate batch; its lateness = step end − deadline. The thread does what the
    dashboard's process does (every 0.2 s: the drain packed, ``LiveState``, the update's
    JSON; every 3 s the Allan deviation); the process is ``start_dashboard``'s, fed by its
    own feeder. ``sys.setswitchinterval(1e-4)`` as ``accel-rt run`` sets it. Markdown
    rows."""
    import json

    from accel_rt.dashboard import DashboardSink, DropOldestQueue, start_dashboard
    from accel_rt.dashboard.state import LiveState
    from accel_rt.dashboard.wire import pack
    from accel_rt.stream.sliding import Estimates

    z = np.zeros(1)

    def one(i):
        return Estimates(
            np.array([i]), z, z, z, z + 0.03, z, z, z + 9.80665, z + 1e-6,
            np.zeros(1, np.int64), np.zeros(1, bool), z + 1995.0, np.zeros(1, bool),
        )  # fmt: skip

    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)
    # the thread (before): the same work as the dashboard's process, on a thread here
    th_sink = DashboardSink(DropOldestQueue())
    stop = threading.Event()
    paused = threading.Event()

    def dashboard_thread():
        st = LiveState(delta0=1e-3, window=2000)
        next_allan = time.monotonic() + 3.0
        while not stop.wait(0.2):
            items = th_sink.queue.drain()
            if paused.is_set() or not items:
                continue
            ests = [(it[1], it[2]) for it in items if it[0] == "est"]
            json.dumps(st.ingest([("block", pack(ests))]) if ests else {})
            if time.monotonic() >= next_allan:
                next_allan = time.monotonic() + 3.0
                st.allan()

    worker = threading.Thread(target=dashboard_thread, daemon=True)
    worker.start()
    proc_sink = start_dashboard(
        "127.0.0.1:0", delta0=1e-3, window=2000, say=lambda m: None
    )  # the process (now)
    lat: dict = {"alone": [], "thread": [], "process": []}
    x = np.random.default_rng(1).standard_normal(2000)
    i = 0
    try:
        t_end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < t_end:
            mode = ("alone", "thread", "process")[k % 3]
            k += 1
            sink = {"alone": None, "thread": th_sink, "process": proc_sink}[mode]
            paused.clear() if mode == "thread" else paused.set()
            seg_end = time.monotonic() + segment
            deadline = time.monotonic() + 0.001
            out = lat[mode]
            while deadline < seg_end:
                while True:
                    d = deadline - time.monotonic()
                    if d <= 0:
                        break
                    time.sleep(d if d < 0.002 else d - 0.001)
                float(np.dot(x, x))  # the step's stand-in: a little numpy and Python
                e = one(i)
                if sink is not None:
                    sink.publish((), e, np.array([time.time()]))
                out.append(time.monotonic() - deadline)
                i += 1
                deadline += 0.001
    finally:
        stop.set()
        worker.join(2.0)
        proc_sink.close()
        sys.setswitchinterval(old_switch)
    rows = []
    for mode, label in (
        ("alone", "the loop alone"),
        ("thread", "with the dashboard's work on a thread (before)"),
        ("process", "with the dashboard in its own process (now)"),
    ):
        ms = np.asarray(lat[mode]) * 1e3
        rows.append(
            f"| {label} | {ms.size} | {np.percentile(ms, 50):.3f} | "
            f"{np.percentile(ms, 99):.3f} | {np.percentile(ms, 99.9):.3f} | {ms.max():.3f} |"
        )
    return rows


def comparison(rows) -> list[str]:
    """p50 and p99 per path over the alternations, and each dashboard path's median against
    the run without it (the alternations are interleaved: the machine's drift is shared;
    the median, as one burst of load on a shared machine can make one case's p99)."""
    by: dict = {}
    for name, lat in rows:
        by.setdefault(name, []).append((np.percentile(lat, 50) * 1e3, np.percentile(lat, 99) * 1e3))
    base = by.get("accel-rt run")
    out = [
        "| path | cases | p50 ms (each) | p99 ms (each) | median p50 vs alone | "
        "median p99 vs alone |",
        "| --- | ---: | --- | --- | ---: | ---: |",
    ]
    for name, v in by.items():
        if name.startswith("bare"):
            continue
        p50 = [x[0] for x in v]
        p99 = [x[1] for x in v]
        rel = ["—", "—"]
        if base and name != "accel-rt run":
            rel = [
                f"{np.median(p50) / np.median([x[0] for x in base]) - 1:+.0%}",
                f"{np.median(p99) / np.median([x[1] for x in base]) - 1:+.0%}",
            ]
        out.append(
            f"| {name} | {len(v)} | {', '.join(f'{x:.3f}' for x in p50)} | "
            f"{', '.join(f'{x:.3f}' for x in p99)} | {rel[0]} | {rel[1]} |"
        )
    return out


def fmt(lat):
    ms = lat * 1e3
    return f"{np.percentile(ms, 50):.3f} | {np.percentile(ms, 99):.3f} | {ms.max():.3f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="measured seconds per case")
    ap.add_argument("--window", type=int, default=2000)
    ap.add_argument(
        "--bus-only",
        action="store_true",
        help="only the slcan bus I/O costs (in-process, a few seconds)",
    )
    ap.add_argument(
        "--transport",
        nargs="+",
        default=["serial", "slcan", "slcan-stock"],
        choices=["serial", "slcan", "slcan-stock", "slcan-pr2028"],
    )
    ap.add_argument(
        "--dashboard",
        action="store_true",
        help="serial: the host also with --dashboard (a script on /api/stream; a headless "
        "Chromium on the page), interleaved with the host alone",
    )
    ap.add_argument("--pairs", type=int, default=1, help="with --dashboard: alternations")
    ap.add_argument(
        "--gil",
        action="store_true",
        help="only the dashboard's GIL cost beside a 1 kHz loop in this process: thread "
        "vs process vs alone, interleaved (60 s)",
    )
    ap.add_argument(
        "--before",
        metavar="DIR",
        help="with --dashboard: also the script case with the accel_rt of DIR (a checkout "
        "of an earlier commit: git archive COMMIT | tar -x -C DIR), in each alternation",
    )
    a = ap.parse_args()
    if a.gil:
        print(
            f"the dashboard beside a 1 kHz loop in one process (load {os.getloadavg()[0]:.2f}"
            "; 2 s slices interleaved): lateness of the loop's step, ms\n"
        )
        print("| case | steps | p50 | p99 | p99.9 | max |")
        print("| --- | ---: | ---: | ---: | ---: | ---: |")
        print("\n".join(gil_contention()))
        print(f"\nload at the end {os.getloadavg()[0]:.2f}")
        return
    if a.dashboard:
        a.transport = ["serial"]
        print(
            f"dashboard work measured in this process (load {os.getloadavg()[0]:.2f}): CPU "
            "per step, and as a share of one core at its rate\n"
        )
        print("| where | step | CPU | share of a core |")
        print("| --- | --- | ---: | ---: |")
        print("\n".join(dashboard_costs()) + "\n", flush=True)
    if a.bus_only or any(t.startswith("slcan") for t in a.transport):
        print(
            f"slcan bus I/O in-process (load {os.getloadavg()[0]:.2f}): a burst of sample "
            "frames received, Output frames sent (3 messages each)\n"
        )
        print(
            "| bus | messages | CPU µs/message received | read() calls/message | "
            "CPU µs/Output frame sent | drains/frame |"
        )
        print("| --- | ---: | ---: | ---: | ---: | ---: |")
        print("\n".join(bus_costs()) + "\n", flush=True)
        if a.bus_only:
            return
    cfg = replace(DEFAULT, estimator=replace(DEFAULT.estimator, window=a.window))
    warm = a.window * cfg.instrument.delta0 + 1.0  # window full, then measure
    n = int((warm + a.seconds) / cfg.instrument.delta0)
    x = angles(n, cfg)
    with tempfile.TemporaryDirectory() as tmp:
        cfg_path = Path(tmp) / "inst.toml"
        cfg_path.write_text(cfg.to_toml())
        print(
            f"python {platform.python_version()}, {os.cpu_count()} cores, load "
            f"{os.getloadavg()[0]:.2f}; 1 kHz single-sample frames, K = {a.window}, "
            f"compensation {cfg.estimator.compensation}, hop 1, {a.seconds:g} s measured "
            f"after {warm:g} s warm-up\n"
        )
        print(
            "| transport | path | outputs | p50 ms | p99 ms | max ms | host CPU | "
            "host CPU µs/sample | device lateness p99 ms | load |"
        )
        print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        name_of = {
            "echo": "bare echo (floor)",
            "host": "accel-rt run",
            "dashboard": "accel-rt run --dashboard, Chromium on the page",
            "dashboard-sse": "accel-rt run --dashboard, a script on /api/stream",
            "dashboard-sse-before": "the same, the code of --before (a dashboard thread)",
        }
        compared: list = []
        for tr in a.transport:
            # slcan and slcan-stock share one floor (the same echo): measured once
            modes = (
                ("host",)
                if tr.startswith("slcan-") and "slcan" in a.transport
                else ("echo", "host")
            )
            if a.dashboard:
                per_pair = ("host", "dashboard-sse", "dashboard")
                if a.before:
                    per_pair += ("dashboard-sse-before",)
                modes = ("echo",) + per_pair * max(1, a.pairs)
            for mode in modes:
                lat, cpu, late, per = measure(
                    tr, mode, cfg_path, x, a.seconds, warm, before=a.before
                )
                if a.dashboard and mode != "echo" and lat.size:
                    compared.append((name_of[mode], lat))
                name = name_of[mode]
                load = f"{os.getloadavg()[0]:.1f}"
                if lat.size == 0:
                    print(
                        f"| {tr} | {name} | 0 | — | — | — | {cpu:.1%} | {per * 1e6:.0f} | "
                        f"— | {load} |"
                    )
                    continue
                print(
                    f"| {tr} | {name} | {lat.size} | {fmt(lat)} | {cpu:.1%} | "
                    f"{per * 1e6:.0f} | {np.percentile(late, 99) * 1e3:.3f} | {load} |",
                    flush=True,
                )
        if DASHBOARD_LINE:
            print(
                f"\nthe page showed {DASHBOARD_LINE.get('page')!r}; the host's "
                f"{DASHBOARD_LINE.get('line', 'dashboard line: none').strip()}; the "
                f"/api/stream script received {DASHBOARD_LINE.get('sse', 0)} messages; "
                "the dashboard's process used "
                + ", ".join(f"{c:.1%}" for c in DASHBOARD_LINE.get("child", []))
                + " of one core (not in the host CPU column); Chromium (all its processes) "
                + ", ".join(f"{c:.1%}" for c in DASHBOARD_LINE.get("browser", []))
                + f"; load at the end {os.getloadavg()[0]:.2f}"
            )
        if compared:
            print("\n" + "\n".join(comparison(compared)))


if __name__ == "__main__":
    main()
