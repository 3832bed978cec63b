"""The dashboard's side of the runtime: a Sink that only queues (no aiohttp here).

``DashboardSink.publish`` puts one reference — ``("est", t_host, estimates)``, the batch the
runtime already made (a fresh ``Estimates`` per step: nothing is copied, nothing computed)
— into a ``DropOldestQueue``; ``health`` puts ``("health", t, info)`` at each health tick.
The server thread drains the queue a few times a second and does all the rest
(``accel_rt.dashboard.state``). When the server thread falls behind, the queue drops its
oldest items and counts them (``dropped``): the runtime never waits for the page.
"""

from __future__ import annotations

import threading
import time
from collections import deque

from ..interfaces import SinkBase

__all__ = ["DropOldestQueue", "DashboardSink", "QUEUE_ITEMS"]

#: the queue's bound: at 1 kHz hop 1 the runtime publishes ~100–1000 batches/s, the server
#: drains 5 times a second
QUEUE_ITEMS = 4096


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


class DashboardSink(SinkBase):
    """The runtime's sink for the dashboard: queues estimates and health reports
    (``queue``: a ``DropOldestQueue``); ``server`` (set by ``start_dashboard``) is stopped
    by ``close()``."""

    name = "dashboard"

    def __init__(self, queue: DropOldestQueue | None = None) -> None:
        self.queue = queue if queue is not None else DropOldestQueue()
        self.server = None

    def publish(self, frames, estimates, t_host) -> None:
        if len(estimates):
            self.queue.put(("est", t_host, estimates))

    def health(self, frame, info: dict) -> None:
        self.queue.put(("health", time.time(), info))

    def close(self) -> None:
        server, self.server = self.server, None
        if server is not None:
            server.stop()

    def summary_line(self) -> str:
        """One line for the end of a run: what was queued for the page and dropped."""
        q = self.queue
        url = self.server_url or "the dashboard"
        return (
            f"dashboard {url}: {q.put_count} updates queued, {q.dropped} dropped "
            "(the oldest, when the page's thread fell behind)"
        )

    server_url: str | None = None
