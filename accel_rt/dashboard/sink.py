"""The dashboard's side in the run's process: a Sink that only queues, and a light feeder.

``DashboardSink.publish`` puts one reference — ``("est", t_host, estimates)``, the batch the
runtime already made (a fresh ``Estimates`` per step: nothing is copied, nothing computed)
— into a ``DropOldestQueue``; ``health`` puts ``("health", t, info)`` at each health tick.
That is all the runtime's thread does. A feeder thread wakes every ``FEED_PERIOD`` s,
drains the queue and sends what it took to the dashboard's own process
(``accel_rt.dashboard.child``, started by ``accel_rt.dashboard.start_dashboard``) as a few
packed numpy columns per run of batches (``accel_rt.dashboard.wire``: one concatenate per
column, no pickling), which does all the rest — the web server, the decimation, the
Allan deviation, the JSON — without the run's GIL. When the dashboard's process falls
behind, the pipe fills, the feeder waits (without the GIL) and the queue drops its
oldest items and counts them (``dropped``): the runtime never waits for the page. When
the dashboard's process dies, the feeder says so in one sentence, counts it (``errors``)
and the sink stops queuing; the run goes on.
"""

from __future__ import annotations

import signal
import threading
import time
from collections import deque

from ..interfaces import SinkBase

__all__ = ["DropOldestQueue", "DashboardSink", "FEED_PERIOD", "QUEUE_ITEMS"]

#: the queue's bound: at 1 kHz hop 1 the runtime publishes ~1000 batches/s, the feeder
#: drains 20 times a second
QUEUE_ITEMS = 4096
#: the feeder's period (s): short, so each drain holds the GIL for tens of µs only
FEED_PERIOD = 0.05


class DropOldestQueue:
    """A bounded queue whose ``put`` never blocks: when full, the oldest item goes
    (``dropped`` counts them). ``drain()`` takes everything queued, oldest first."""

    def __init__(self, maxlen: int = QUEUE_ITEMS) -> None:
        if maxlen < 1:
            raise ValueError(f"queue length {maxlen}: must be ≥ 1")
        self._items: deque = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self.maxlen = maxlen
        self.put_count = 0
        self.dropped = 0

    def put(self, item) -> None:
        with self._lock:
            if len(self._items) == self.maxlen:
                self.dropped += 1  # the deque's maxlen drops the oldest on append
            self._items.append(item)
            self.put_count += 1

    def drain(self) -> list:
        with self._lock:
            items = list(self._items)
            self._items.clear()
        return items

    def __len__(self) -> int:
        return len(self._items)


def _wait(p, timeout: float):
    """``p``'s exit status after up to ``timeout`` s, None if it still runs."""
    import subprocess

    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        return None


class DashboardSink(SinkBase):
    """The runtime's sink for the dashboard: queues estimates and health reports
    (``queue``: a ``DropOldestQueue``). ``attach(process, conn)`` (``start_dashboard``)
    starts the feeder to the dashboard's process; ``close()`` sends the rest, ends the
    process and waits for it. ``failed``: the failure sentence once the dashboard's
    process died (``errors`` 1), else None."""

    name = "dashboard"

    def __init__(
        self, queue: DropOldestQueue | None = None, *, say=print, prog: str = "accel-rt"
    ) -> None:
        self.queue = queue if queue is not None else DropOldestQueue()
        self.say, self.prog = say, prog
        self.process = None  # the dashboard's process (subprocess.Popen)
        self.server_url: str | None = None
        self.failed: str | None = None
        self.errors = 0
        self.sent_messages = 0
        self.sent_bytes = 0
        self._conn = None
        self._feeder: threading.Thread | None = None
        self._stop = threading.Event()
        self._off = False  # the process is gone: nothing more is queued
        self.period = FEED_PERIOD

    # -- the runtime's side: O(1) per batch ---------------------------------------------
    def publish(self, frames, estimates, t_host) -> None:
        if len(estimates) and not self._off:
            self.queue.put(("est", t_host, estimates))

    def health(self, frame, info: dict) -> None:
        if not self._off:
            self.queue.put(("health", time.time(), info))

    # -- the feeder -----------------------------------------------------------------------
    def attach(self, process, conn, period: float = FEED_PERIOD) -> None:
        """Feed ``conn`` (a ``multiprocessing`` connection to ``process``, a
        ``subprocess.Popen``) from now on."""
        self.process, self._conn, self.period = process, conn, float(period)
        self._feeder = threading.Thread(target=self._feed, name="dashboard-feeder", daemon=True)
        self._feeder.start()

    def _feed(self) -> None:
        while not self._stop.wait(self.period):
            if not self._send_drain():
                return
        if self._send_drain():  # the last items: the final health tick reaches the page
            from .wire import QUIT

            self._send(QUIT)

    def _send_drain(self) -> bool:
        """Drain the queue and send it; False once the dashboard's process is gone."""
        if self.process is not None and self.process.poll() is not None:
            self._fail()
            return False
        from .wire import encode_block, encode_health, pack

        items = self.queue.drain()
        queued, dropped = self.queue.put_count, self.queue.dropped
        i, n = 0, len(items)
        while i < n:
            if items[i][0] == "health":
                _, t, info = items[i]
                msg = encode_health(t, info, queued, dropped)
                i += 1
            else:  # a run of estimate batches: one block
                j = i + 1
                while j < n and items[j][0] == "est":
                    j += 1
                run = [(it[1], it[2]) for it in items[i:j]]
                msg = encode_block(pack(run), j - i, queued, dropped)
                i = j
            if not self._send(msg):
                return False
        return True

    def _send(self, msg: bytes) -> bool:
        try:
            self._conn.send_bytes(msg)
        except (OSError, EOFError, ValueError):  # the pipe is broken: the process died
            self._fail()
            return False
        self.sent_messages += 1
        self.sent_bytes += len(msg)
        return True

    def _fail(self) -> None:
        """The dashboard's process is gone before the run ended: one sentence, counted."""
        if self._off:
            return
        self._off = True
        self.errors += 1
        p = self.process
        code = None if p is None else _wait(p, 2.0)
        if code is None:
            how = "stopped reading what the run sends it"
        elif code < 0:
            try:
                how = f"was killed by {signal.Signals(-code).name}"
            except ValueError:
                how = f"was killed by signal {-code}"
        else:
            how = f"exited with status {code}"
        self.failed = (
            f"the dashboard failed: its process {how}; the run goes on without it "
            f"(the page at {self.server_url or 'its address'} stopped updating)"
        )
        self.queue.drain()  # nothing will read them
        report = self.on_error
        if report is not None:  # the runtime's: said between status lines
            report(self.failed)
        else:
            self.say(f"{self.prog}: {self.failed}")

    # -- end -----------------------------------------------------------------------------
    def close(self, timeout: float = 5.0) -> None:
        """Send what is queued, tell the dashboard's process the run is over and wait for
        it to exit (``timeout`` s, then it is terminated). Idempotent."""
        feeder, self._feeder = self._feeder, None
        if feeder is not None:
            self._stop.set()
            feeder.join(timeout)
            if feeder.is_alive():  # blocked in a send: the process stopped reading
                self._fail()
        p = self.process
        if p is not None and _wait(p, timeout) is None:
            p.terminate()
            _wait(p, 2.0)
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self._off = True

    def summary_line(self) -> str:
        """One line for the end of a run: what was queued for the page and dropped, and
        whether the dashboard failed."""
        q = self.queue
        url = self.server_url or "the dashboard"
        line = (
            f"dashboard {url}: {q.put_count} updates queued, {q.dropped} dropped "
            "(the oldest, when the page's process fell behind)"
        )
        if self.failed is not None:
            line += f"; {self.failed}"
        return line
