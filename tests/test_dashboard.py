"""The live dashboard (issue 18): the drop-oldest queue, the decimation, the server's
endpoints on a real socket, the command-line refusals, and a real headless Chromium
against ``accel-rt demo --dashboard`` (Debian's chromium + chromium-driver, via selenium;
skipped only where they are absent, never in CI, which installs them)."""

from __future__ import annotations

import asyncio
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from accel_rt.dashboard import (
    DashboardSink,
    DropOldestQueue,
    is_loopback,
    parse_address,
    start_dashboard,
)
from accel_rt.dashboard.replay import play
from accel_rt.dashboard.state import LiveState
from accel_rt.stream.sliding import Estimates

ROOT = Path(__file__).resolve().parents[1]
G = 9.80665


def _est(index, acceleration, sigma, amplitude, missing, fault, mismatch=None) -> Estimates:
    n = len(index)
    z = np.zeros(n)
    return Estimates(
        np.asarray(index, np.int64),
        z,
        z,
        z,
        np.asarray(amplitude, float),
        z,
        z,
        np.asarray(acceleration, float),
        np.asarray(sigma, float),
        np.asarray(missing, np.int64),
        np.asarray(fault, bool),
        np.full(n, np.nan),
        np.zeros(n, bool) if mismatch is None else np.asarray(mismatch, bool),
    )


def _batch(
    t0: float,
    n: int,
    dt: float = 0.01,
    a0: float = G,
    missing=None,
    fault=None,
    mismatch=None,
    first: int = 1999,
):
    """A batch of ``Estimates`` (the runtime's own type) and its per-estimate receive
    times."""
    k = np.arange(n)
    est = _est(
        first + 10 * k,
        a0 + 1e-6 * k,
        np.full(n, 3e-6),
        np.full(n, math.radians(2.0)),
        np.zeros(n, np.int64) if missing is None else missing,
        np.zeros(n, bool) if fault is None else fault,
        mismatch,
    )
    return est, t0 + dt * k


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


# -- the queue and the sink ------------------------------------------------------------------


def test_drop_oldest_queue_counts_what_it_dropped_and_keeps_the_newest():
    q = DropOldestQueue(4)
    for i in range(10):
        q.put(i)
    assert (q.put_count, q.dropped, len(q)) == (10, 6, 4)
    assert q.drain() == [6, 7, 8, 9]
    assert q.drain() == []
    q.put("x")
    assert q.drain() == ["x"] and q.dropped == 6


def test_drop_oldest_queue_counts_exactly_under_a_concurrent_consumer():
    q = DropOldestQueue(16)
    got: list = []
    done = threading.Event()

    def consume():
        while not done.is_set():
            got.extend(q.drain())
            time.sleep(0.0005)

    th = threading.Thread(target=consume)
    th.start()
    for i in range(20000):
        q.put(i)
    done.set()
    th.join()
    got.extend(q.drain())
    # every item either reached the consumer or was counted as dropped; order kept
    assert len(got) + q.dropped == 20000
    assert got == sorted(got)


def test_sink_publish_only_queues_a_reference_and_health_ticks_pass_through():
    sink = DashboardSink(DropOldestQueue(8))
    est, t = _batch(1000.0, 5)
    for _ in range(20):
        sink.publish([], est, t)
    sink.publish([], _batch(1000.0, 0)[0], np.empty(0))  # an empty batch is not queued
    sink.health(None, {"state": "TRACKING", "gaps": 3})
    items = sink.queue.drain()
    assert sink.queue.put_count == 21 and sink.queue.dropped == 13
    assert all(it[2] is est for it in items[:-1])  # the runtime's batch itself, no copy
    assert items[-1][0] == "health" and items[-1][2]["gaps"] == 3
    assert "13 dropped" in sink.summary_line()


# -- the model: decimation, spans, counters ----------------------------------------------------


def test_decimation_keeps_the_last_estimate_of_each_complete_bin():
    st = LiveState(delta0=1e-3, window=2000, bin_s=0.05)
    missing = np.zeros(100, np.int64)
    missing[30:37] = 3  # a masked gap: 7 degraded estimates
    est, t = _batch(1000.0, 100, missing=missing)  # 1 s of estimates, 100 Hz
    first = st.ingest([("est", t[:60], _slice(est, 0, 60)), ("est", t[60:], _slice(est, 60, 100))])
    # an independent count: the bins of t, each closed by a later estimate's bin
    bins = np.floor(t / 0.05).astype(int)
    want_t, want_a, want_flag = [], [], []
    for b in sorted(set(bins.tolist()))[:-1]:  # the newest bin is still open
        sel = np.flatnonzero(bins == b)
        want_t.append(round(float(t[sel[-1]]), 3))
        want_a.append(float(est.acceleration[sel[-1]]))
        want_flag.append(int(missing[sel].max() > 0))
    assert first["t"] == want_t
    assert first["a"] == want_a
    assert first["flag"] == want_flag
    assert first["amp"] == [2.0] * len(want_t)
    assert st.latest["acceleration"] == pytest.approx(float(est.acceleration[-1]))
    assert st.latest["amplitude_deg"] == pytest.approx(2.0)
    # the degraded run is one span, from its first to its last estimate
    assert st.spans == [[float(t[30]), float(t[36]), "degraded"]] and st.spans_total == 1
    # the open bin is emitted once a later estimate closes it, and only then
    est2, t2 = _batch(1001.0, 1)
    nxt = st.ingest([("est", t2, est2)])
    assert nxt["t"] == [round(float(t[-1]), 3)]


def _slice(est, lo, hi):
    return Estimates(*(getattr(est, f)[lo:hi] for f in Estimates.__dataclass_fields__))


def test_a_span_running_across_batches_is_one_span_and_faults_are_their_own():
    st = LiveState(delta0=1e-3, window=2000)
    e1, t1 = _batch(1000.0, 10, missing=[0] * 7 + [1] * 3)
    e2, t2 = _batch(1000.1, 10, missing=[1] * 4 + [0] * 6, fault=[False] * 8 + [True] * 2)
    st.ingest([("est", t1, e1)])
    st.ingest([("est", t2, e2)])
    assert st.spans == [
        [float(t1[7]), float(t2[3]), "degraded"],
        [float(t2[8]), float(t2[9]), "fault"],
    ]
    assert st.spans_total == 2


def test_mismatch_windows_are_flagged_per_point_and_a_span_of_their_own():
    st = LiveState(delta0=1e-3, window=2000, bin_s=0.05)
    mm = np.zeros(100, bool)
    mm[40:75] = True  # χ²-flagged windows (a kick), overlapping a degraded run
    missing = np.zeros(100, np.int64)
    missing[60:70] = 1
    est, t = _batch(1000.0, 100, missing=missing, mismatch=mm)
    pts = st.ingest([("est", t[:50], _slice(est, 0, 50))])
    pts2 = st.ingest([("est", t[50:], _slice(est, 50, 100))])
    # an independent count: a bin is mismatch when any of its estimates is
    bins = np.floor(t / 0.05).astype(int)
    want = [int(mm[bins == b].any()) for b in sorted(set(bins.tolist()))[:-1]]
    assert pts["mismatch"] + pts2["mismatch"] == want
    assert st.mismatched == 35 and st.latest["mismatch"] is False
    spans = sorted(st.spans, key=lambda s: s[0])
    assert spans == [
        [float(t[40]), float(t[74]), "mismatch"],  # one span across the two batches
        [float(t[60]), float(t[69]), "degraded"],
    ]
    # the wire's packing carries the flag; an estimator without the χ² test flags nothing
    from accel_rt.dashboard.wire import MISMATCH, decode, encode_block, pack

    cols = decode(encode_block(pack([(t, est)]), 1, 1, 0))[1]
    assert np.array_equal((cols["flags"] & MISMATCH) != 0, mm)
    est.mismatch = None
    assert not (pack([(t, est)])["flags"] & MISMATCH).any()


def test_health_counters_are_read_with_defaults_and_mismatch_shows_when_present():
    st = LiveState(delta0=1e-3, window=2000)
    st.ingest([("health", 1.0, {"state": "DEGRADED", "gaps": 2, "crc_failures": 1})])
    assert st.health["state"] == "DEGRADED"
    assert st.health["counters"] == {"gaps": 2, "crc_errors": 1}
    assert "mismatch" not in st.health["counters"]
    st.ingest([("health", 2.0, {"state": "TRACKING", "windows_mismatch": 4, "resets": 0})])
    assert st.health["counters"] == {"resets": 0, "mismatch": 4}


def test_allan_deviation_of_white_estimates_falls_as_one_over_root_tau():
    # independent estimates (hop = K): the Allan deviation of white noise is σ/√m
    rng = np.random.default_rng(3)
    n, sigma = 4000, 2e-6
    st = LiveState(delta0=1e-3, window=100)
    est = _est(
        99 + 100 * np.arange(n),
        G + sigma * rng.standard_normal(n),
        np.full(n, sigma),
        np.zeros(n),
        np.zeros(n),
        np.zeros(n, bool),
    )
    st.ingest([("est", 1000.0 + 0.1 * np.arange(n), est)])
    al = st.allan()
    assert al["independent"] and al["decimation"] == 1
    tau, adev = np.asarray(al["tau"]), np.asarray(al["adev"])
    assert tau[0] == pytest.approx(0.1)
    small = tau <= 10
    np.testing.assert_allclose(adev[small], sigma / np.sqrt(tau[small] / 0.1), rtol=0.25)


# -- addresses -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "spec, want",
    [
        ("8050", ("127.0.0.1", 8050)),
        ("0", ("127.0.0.1", 0)),
        ("localhost:8050", ("localhost", 8050)),
        ("0.0.0.0:80", ("0.0.0.0", 80)),
        ("[::1]:9000", ("::1", 9000)),
    ],
)
def test_parse_address(spec, want):
    assert parse_address(spec) == want


@pytest.mark.parametrize("spec", ["", "x", "70000", "-1", ":80", "::1:80", "[::1]80", "h:p"])
def test_parse_address_refuses_with_one_sentence(spec):
    with pytest.raises(ValueError, match="--dashboard"):
        parse_address(spec)


def test_loopback():
    assert is_loopback("127.0.0.1") and is_loopback("127.5.0.1") and is_loopback("::1")
    assert is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.2")


# -- the server on a real socket ---------------------------------------------------------------


@pytest.fixture
def served():
    said: list = []
    sink = start_dashboard("127.0.0.1:0", delta0=1e-3, window=2000, say=said.append)
    try:
        yield sink, said
    finally:
        sink.close()


def _get(url: str, method: str = "GET"):
    req = urllib.request.Request(url, method=method)
    with urllib.request.urlopen(req, timeout=10) as r:
        return r.status, r.headers.get("Content-Type", ""), r.read()


def _wait_latest(base: str, pred, timeout: float = 10.0) -> dict:
    end = time.monotonic() + timeout
    while True:
        body = json.loads(_get(base + "api/latest")[2])
        if pred(body) or time.monotonic() > end:
            return body
        time.sleep(0.05)


def test_api_latest_serves_what_the_sink_queued(served):
    sink, said = served
    base = sink.server_url
    assert said == [f"accel-rt: dashboard on {base} (read-only)"]  # loopback: no warning
    est, t = _batch(time.time(), 30, a0=9.80123)
    sink.publish([], est, t)
    # counters as the runtime may give them: numpy integers too
    sink.health(
        None, {"state": "DEGRADED", "gaps": np.int64(7), "crc_failures": 2, "samples_lost": 9}
    )
    body = _wait_latest(base, lambda b: b["latest"] is not None and b["state"] == "DEGRADED")
    assert body["state"] == "DEGRADED"
    assert body["latest"]["acceleration"] == pytest.approx(float(est.acceleration[-1]))
    assert body["latest"]["sigma"] == pytest.approx(3e-6)
    assert body["health"]["counters"] == {"gaps": 7, "crc_errors": 2, "lost": 9}
    assert body["dashboard"]["queued"] == 2 and body["dashboard"]["dropped"] == 0
    status, ctype, page = _get(base)
    assert status == 200 and b'id="acceleration"' in page and b'id="state"' in page
    assert b'id="sigma"' in page
    for f in ("uPlot.iife.min.js", "uPlot.min.css", "uPlot.LICENSE", "dashboard.js"):
        assert _get(base + "static/" + f)[0] == 200


def test_read_only_no_method_but_get(served):
    base = served[0].server_url
    for method in ("POST", "PUT", "DELETE"):
        with pytest.raises(urllib.error.HTTPError) as e:
            _get(base + "api/latest", method)
        assert e.value.code == 405


def test_websocket_streams_a_snapshot_then_updates(served):
    import aiohttp

    sink = served[0]
    est, t = _batch(time.time(), 50)
    sink.publish([], est, t)
    url = sink.server_url.replace("http", "ws") + "ws"

    async def listen():
        async with aiohttp.ClientSession() as s, s.ws_connect(url) as ws:
            first = json.loads((await ws.receive(timeout=10)).data)
            # a later batch, and its points in an update
            est2, t2 = _batch(t[-1] + 0.2, 20, a0=9.7)
            sink.publish([], est2, t2)
            sink.health(None, {"state": "TRACKING"})
            for _ in range(50):
                m = json.loads((await ws.receive(timeout=10)).data)
                # (an update may come before the first batch reached the dashboard's
                # process: latest still null)
                if m["type"] == "update" and (m["latest"] or {}).get("acceleration", 10) < 9.75:
                    return first, m
        return first, None

    first, upd = asyncio.run(listen())
    assert first["type"] == "snapshot" and "points" in first and "meta" in first
    assert upd is not None, "no update with the new batch"
    assert upd["health"]["state"] == "TRACKING"
    assert upd["latest"]["acceleration"] == pytest.approx(9.7 + 19e-6)
    assert upd["points"]["t"] and min(upd["points"]["a"]) < 9.75  # the new points are in it


def test_server_sent_events_stream_the_same_messages(served):
    sink = served[0]
    est, t = _batch(time.time(), 50)
    sink.publish([], est, t)
    with urllib.request.urlopen(sink.server_url + "api/stream", timeout=10) as r:
        assert r.headers["Content-Type"].startswith("text/event-stream")
        msgs = []
        while len(msgs) < 3:
            line = r.readline().decode()
            if line.startswith("data: "):
                msgs.append(json.loads(line[6:]))
    assert msgs[0]["type"] == "snapshot"
    assert {m["type"] for m in msgs[1:]} <= {"update", "allan"}


def test_a_port_in_use_is_one_sentence():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(ValueError, match=r"127\.0\.0\.1:\d+: the port is in use"):
            start_dashboard(f"127.0.0.1:{port}", delta0=1e-3, window=2000, say=lambda m: None)


def test_a_non_loopback_bind_warns():
    said: list = []
    sink = start_dashboard("0.0.0.0:0", delta0=1e-3, window=2000, say=said.append)
    sink.close()
    assert said[0].startswith("accel-rt: warning: the dashboard listens on 0.0.0.0")


def test_demo_refuses_a_port_in_use_with_exit_2_and_no_traceback():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = subprocess.run(
            [sys.executable, "-m", "accel_rt", "demo", "--dashboard", f"127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            env=_env(),
            timeout=120,
        )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        f"accel-rt demo: --dashboard 127.0.0.1:{port}: the port is in use (another program "
        "listens on it); give another port, or 0 for any free one"
    ]


# -- the dashboard's own process -------------------------------------------------------------

_PARENT = """
import sys, time
import numba  # as `accel-rt run` has it loaded (and the estimator) when the dashboard starts
from accel_rt.dashboard import start_dashboard
sink = start_dashboard("127.0.0.1:0", delta0=1e-3, window=2000, say=lambda m: None)
print(sink.process.pid, flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_the_dashboard_process_dies_with_the_run_and_never_loads_numba():
    import signal

    parent = subprocess.Popen(
        [sys.executable, "-c", _PARENT], stdout=subprocess.PIPE, text=True, env=_env()
    )
    try:
        child = int(parent.stdout.readline())
        assert _alive(child)
        with open(f"/proc/{child}/maps") as f:
            maps = f.read()
        with open(f"/proc/{parent.pid}/maps") as f:
            assert "numba" in f.read()  # the check below can see a loaded numba
        assert "numba" not in maps and "llvmlite" not in maps
        assert "numpy" in maps  # C extensions the child does import are seen
        parent.send_signal(signal.SIGKILL)  # no atexit, no close(): only the OS knows
        parent.wait(10)
        end = time.monotonic() + 5.0
        while _alive(child) and time.monotonic() < end:
            time.sleep(0.05)
        assert not _alive(child), "the dashboard's process outlived the killed run"
    finally:
        parent.kill()
        parent.wait(10)


def test_dropped_oldest_is_counted_exactly_through_the_dashboard_process():
    # a queue of 16 batches drained every 0.5 s: 3000 batches published in a burst mostly
    # drop; every batch either reaches the dashboard's process or is counted dropped
    sink = start_dashboard(
        "127.0.0.1:0", delta0=1e-3, window=2000, say=lambda m: None, queue_items=16,
        feed_period=0.5,
    )  # fmt: skip
    try:
        n_batches, per = 3000, 3
        now = time.time()
        for k in range(n_batches):
            est, t = _batch(now + 0.03 * k, per, first=30 * k)
            sink.publish([], est, t)
        sink.health(None, {"state": "TRACKING"})
        total = n_batches + 1
        body = _wait_latest(
            sink.server_url,
            lambda b: (
                b["dashboard"]["queued"] == total
                and b["dashboard"]["received"] + b["dashboard"]["dropped"] == total
                and b["estimates"] == per * (b["dashboard"]["received"] - 1)
            ),
        )
        d = body["dashboard"]
        assert d["queued"] == total == sink.queue.put_count
        assert d["dropped"] == sink.queue.dropped > 0
        assert d["received"] + d["dropped"] == total
        assert body["estimates"] == per * (d["received"] - 1)  # the health report is 1
        assert body["latest"]["sample_index"] == 30 * (n_batches - 1) + 10 * (per - 1)
        assert body["state"] == "TRACKING"
    finally:
        sink.close()
    assert f"{sink.queue.dropped} dropped" in sink.summary_line()


def test_a_killed_dashboard_is_one_sentence_counted_and_publishing_goes_on():
    import signal

    said: list = []
    sink = start_dashboard(
        "127.0.0.1:0", delta0=1e-3, window=2000, say=said.append, feed_period=0.05
    )
    try:
        said.clear()
        os.kill(sink.process.pid, signal.SIGKILL)
        est, t = _batch(time.time(), 5)
        end = time.monotonic() + 10
        while not said and time.monotonic() < end:
            sink.publish([], est, t)  # never raises, never waits
            sink.health(None, {"state": "TRACKING"})
            time.sleep(0.01)
        assert said == [
            "accel-rt: the dashboard failed: its process was killed by SIGKILL; the run goes "
            f"on without it (the page at {sink.server_url} stopped updating)"
        ]
        assert sink.errors == 1 and sink.failed is not None
        for _ in range(100):
            sink.publish([], est, t)
        assert len(sink.queue) == 0  # nothing queued for a page that is gone
    finally:
        t0 = time.monotonic()
        sink.close()
        assert time.monotonic() - t0 < 3.0
    assert len(said) == 1
    assert "the dashboard failed: its process was killed by SIGKILL" in sink.summary_line()


def test_demo_streams_the_mismatch_windows_of_its_step_and_kick():
    """``accel-rt demo --duration 8`` (its acceleration step at half time, 4 s, and its kick
    at 92 %, 7.4 s, fail the χ² test): the stream carries per-point mismatch flags and
    ``mismatch`` spans whose estimate count, made in the dashboard's process from the
    per-estimate flags, equals the pipeline's own ``windows_mismatch`` counter (sent by
    the run's process)."""
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "accel_rt", "demo", "--duration", "8",
         "--dashboard", f"127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env(),
    )  # fmt: skip
    try:
        first = proc.stdout.readline()
        assert "dashboard on" in first, first
        msgs = []
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/stream", timeout=120) as r:
            while True:
                line = r.readline()
                if not line:
                    break
                if line.startswith(b"data: "):
                    msgs.append(json.loads(line[6:]))
                    if msgs[-1]["type"] == "end":
                        break
        out, _ = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    ups = [m for m in msgs if m["type"] in ("snapshot", "update")]
    last = ups[-1]
    flagged = sum(sum(m["points"]["mismatch"]) for m in ups)
    points = sum(len(m["points"]["t"]) for m in ups)
    assert 0 < flagged < points
    kinds = [s[2] for s in last["spans"]]
    assert "mismatch" in kinds
    first_mm = next(s for s in last["spans"] if s[2] == "mismatch")
    # the step's windows: all that hold it, K = 2000 samples at 1 kHz → about 2 s
    assert 1.5 < first_mm[1] - first_mm[0] < 2.2, first_mm
    assert last["mismatched"] == last["health"]["counters"]["mismatch"] > 0
    assert last["dashboard"]["received"] == last["dashboard"]["queued"]


def test_run_goes_on_when_the_dashboard_process_dies():
    import signal

    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "accel_rt", "demo", "--duration", "5",
         "--dashboard", f"127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env(),
    )  # fmt: skip
    try:
        first = proc.stdout.readline()
        assert "dashboard on" in first, first
        body = _wait_latest(f"http://127.0.0.1:{port}/", lambda b: b["estimates"] > 0, 120)
        assert body["estimates"] > 0
        os.kill(_children(proc.pid)[0], signal.SIGKILL)
        out, _ = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    assert "Traceback" not in out
    fail = [ln for ln in out.splitlines() if "the dashboard failed" in ln]
    assert len(fail) == 2, out  # said at once, and in the summary's dashboard line
    assert "its process was killed by SIGKILL; the run goes on without it" in fail[0]
    assert "every injected fault accounted for: yes" in out


def _children(pid: int) -> list[int]:
    """``pid``'s child processes that are the dashboard's."""
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        kids = [int(x) for x in f.read().split()]
    out = []
    for k in kids:
        with open(f"/proc/{k}/cmdline", "rb") as f:
            if b"accel_rt.dashboard.child" in f.read():
                out.append(k)
    return out


def test_help_of_the_commands_does_not_import_aiohttp():
    code = (
        "import contextlib, io, sys\n"
        "from accel_rt.cli import main\n"
        "for cmd in ('run', 'demo', 'replay'):\n"
        "    with contextlib.redirect_stdout(io.StringIO()):\n"
        "        try: main([cmd, '--help'])\n"
        "        except SystemExit: pass\n"
        "print('aiohttp' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), check=True
    )
    assert out.stdout.strip() == "False"


# -- replay --realtime: the recorded pace ------------------------------------------------------


def test_replay_play_publishes_everything_never_ahead_of_the_recorded_pace():
    n = 300
    t = 5000.0 + np.cumsum(np.full(n, 0.01))
    flags = np.zeros(n, np.int64)
    missing = np.zeros(n, np.int64)
    missing[100:120] = 2
    cols = {
        "time": t,
        "sample_index": np.arange(n),
        "acceleration": np.full(n, G),
        "sigma_acceleration": np.full(n, 1e-6),
        "amplitude": np.full(n, 0.03),
        "missing": missing,
        "flags": flags,
    }
    now = [0.0]
    got, health = [], []

    class Rec:
        def publish(self, frames, est, t_est):
            assert np.all(np.asarray(t_est) - t[0] <= now[0] + 1e-12)  # never early
            got.append(np.asarray(est.index))

        def health(self, frame, info):
            health.append((now[0], info))

    def sleep(s):
        now[0] += s

    shown = play(
        Rec(), cols, {"gaps": 1, "pipeline": {"resets": 0}}, clock=lambda: now[0], sleep=sleep
    )
    assert shown == n
    assert np.array_equal(np.concatenate(got), np.arange(n))
    assert now[0] == pytest.approx(t[-1] - t[0], abs=0.06)  # it took the recorded time
    states = [h[1]["state"] for h in health]
    assert "DEGRADED" not in states[:1] and states[-1] == "TRACKING"
    assert health[-1][1]["gaps"] == 1 and health[-1][1]["resets"] == 0


def test_replay_realtime_dashboard_serves_the_recording_at_its_pace(tmp_path, capsys):
    from accel_rt.cli import main
    from accel_rt.replay import synth

    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[estimator]\nwindow = 200\n")
    counts, dt = synth.angles(2500, seed=9)
    synth.write_serial_capture(tmp_path / "a.artcap", synth.frames(counts, dt, 10))
    port = _free_port()
    rc: list = []
    argv = ["replay", str(tmp_path / "a.artcap"), "--config", str(cfg), "--hop", "20"]
    th = threading.Thread(
        target=lambda: rc.append(main([*argv, "--realtime", "--dashboard", f"127.0.0.1:{port}"]))
    )
    t0 = time.monotonic()
    th.start()
    seen = []
    while th.is_alive():
        try:
            seen.append(json.loads(_get(f"http://127.0.0.1:{port}/api/latest")[2]))
        except OSError:
            pass  # not listening yet, or already closed
        time.sleep(0.1)
    th.join()
    assert rc == [0]
    shown = [b["estimates"] for b in seen]
    want = (2500 - 200) // 20 + 1
    # every estimate reached the page (its own count at the end: a poll every 0.1 s may
    # miss the last ones before the page closes on a loaded machine)
    err = capsys.readouterr().err
    assert f"shown {want} estimates" in err and " 0 dropped" in err
    assert 0 < max(shown) <= want
    assert any(0 < n < want for n in shown)  # and not all at once: at the recorded pace
    assert time.monotonic() - t0 >= 2500 * dt - 0.2
    assert seen[-1]["state"] == "TRACKING"
    assert main([*argv, "--dashboard", "0"]) == 2  # --dashboard needs --realtime


# -- a real browser against accel-rt demo --dashboard -----------------------------------------

_SCENARIO = """
[scenario]
name = "dashboard-test"
seed = 4

[swing]
kicks = [[13.0, 1.5]]  # MODEL_MISMATCH windows 13–15 s (the state stays TRACKING)

[faults.drop_frame]
at = [9.0, 9.5, 10.0, 10.5, 11.0, 11.5, 12.0]
"""

# pixels of a colour on the acceleration plot's canvas: the series' stroke (#1f5fbf), the
# mismatch spans' top band (rgba(128,48,192,0.85))
_PIXELS = """
const [r, g, b, alpha] = arguments;
const c = document.querySelector('#plot-acceleration canvas');
const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
let n = 0;
for (let i = 0; i < d.length; i += 4) {
  if (Math.abs(d[i] - r) < 12 && Math.abs(d[i+1] - g) < 12 && Math.abs(d[i+2] - b) < 12
      && d[i+3] > alpha) n++;
}
return n;
"""


def _chromium_or_skip():
    have = shutil.which("chromium") and shutil.which("chromedriver")
    if not have:
        if os.environ.get("CI"):
            pytest.fail("CI installs chromium and chromium-driver (.ci/run): they are missing")
        pytest.skip("no chromium/chromedriver here (apt-get install chromium chromium-driver)")
    pytest.importorskip("selenium", reason="selenium is in the test extra")
    from selenium import webdriver

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium")
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        opts.add_argument(a)
    opts.add_argument("--window-size=1280,1400")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(
        options=opts, service=webdriver.ChromeService(executable_path=shutil.which("chromedriver"))
    )


def test_chromium_shows_the_live_demo(tmp_path):
    drv = _chromium_or_skip()
    scen = tmp_path / "scenario.toml"
    scen.write_text(_SCENARIO)
    port = _free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "accel_rt",
            "demo",
            "--duration",
            "24",
            "--scenario",
            str(scen),
            "--dashboard",
            f"127.0.0.1:{port}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=_env(),
        cwd=tmp_path,
    )
    try:
        first = proc.stdout.readline()
        assert "dashboard on" in first, first
        drv.get(f"http://127.0.0.1:{port}/")
        text = lambda i: drv.find_element("id", i).text  # noqa: E731
        end = time.monotonic() + 150  # a loaded machine builds the estimator slowly
        while text("acceleration") in ("", "—") and time.monotonic() < end:
            time.sleep(0.2)
        a1 = text("acceleration")
        assert a1 not in ("", "—"), "no estimate reached the page"
        states = [text("state")]
        t_next = time.monotonic() + 3.0
        while time.monotonic() < t_next:
            states.append(text("state"))
            time.sleep(0.2)
        a2 = text("acceleration")
        assert a1 != a2, "the acceleration did not change in 3 s"
        for a in (a1, a2):
            value, sigma = a.replace("m/s²", "").split("±")
            assert abs(float(value) - G) < 1e-3 and 0 < float(sigma) < 1e-3, a
        assert float(drv.find_element("id", "sigma").text.split()[0]) > 0
        assert drv.execute_script(_PIXELS, 31, 95, 191, 200) > 50, "the plot is not drawn"
        # the dropped frames (9–12 s of device time): the state shows DEGRADED
        end = time.monotonic() + 40
        while "DEGRADED" not in states and time.monotonic() < end and proc.poll() is None:
            states.append(text("state"))
            time.sleep(0.2)
        assert "DEGRADED" in states, sorted(set(states))
        assert "TRACKING" in states[: states.index("DEGRADED")], states  # the fault's, not a
        # start-up state: the scenario has no other fault
        assert int(text("gaps")) >= 1
        severe = [e for e in drv.get_log("browser") if e["level"] == "SEVERE"]
        assert severe == [], severe
        # the kick's MODEL_MISMATCH windows are shaded (their band along the plot's top)
        end = time.monotonic() + 40
        shaded = 0
        while shaded <= 50 and time.monotonic() < end and proc.poll() is None:
            time.sleep(0.5)
            shaded = drv.execute_script(_PIXELS, 128, 48, 192, 150)
        assert shaded > 50, "no mismatch shading"
        # the counter comes with the next health report (1 Hz), the shading with the points
        end = time.monotonic() + 10
        while int(text("mismatch")) == 0 and time.monotonic() < end and proc.poll() is None:
            time.sleep(0.2)
        assert int(text("mismatch")) > 0
        severe = [e for e in drv.get_log("browser") if e["level"] == "SEVERE"]
        assert severe == [], severe
    finally:
        drv.quit()
        proc.terminate()
        try:
            proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
