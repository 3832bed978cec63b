"""The dashboard's own process: the web server, the state, the Allan deviation, the JSON.

``start(host, port, options)`` (in the run's process) starts ``python -m
accel_rt.dashboard.child FD`` — a fresh interpreter, one end of a socket pair as its only
extra descriptor, framed by ``multiprocessing.connection.Connection`` — and waits for it to
listen: the answer is the port bound, or the bind failure's sentence (a ValueError there,
before the run starts).

Why a fresh interpreter, and why not through ``multiprocessing.Process``: the run's
process has threads when the dashboard starts (the feeder, numba's thread pool once the
estimator is compiled, a demo's emulator), and a ``fork`` copies a process whose other
threads' locks are held in whatever state they were; *spawn* and *forkserver* avoid that,
but both re-import the parent's ``__main__`` in the child (a script without an ``if
__name__ == "__main__"`` guard would run again there, and whatever it imports — numba,
the estimator — with it). Exec'ing this module directly is multiprocessing's spawn without
that step: the child imports only this module, the server (aiohttp), ``LiveState`` and
numpy, never numba or the estimator.

``serve`` ignores SIGINT (Ctrl-C reaches the whole process group; the run's process takes
it and ends the dashboard itself) and exits when the run's process sends ``quit``, closes
its end of the pipe, or dies (the end of a dead process reads as end-of-file; the parent
pid changing is checked every second as well): no orphan.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections import deque

__all__ = ["Inbox", "serve", "start"]

#: what the dashboard's process keeps of what it received and has not yet drained (the
#: server drains 5 times a second; the run's feeder sends 20 messages a second)
INBOX_MESSAGES = 4096


class Inbox:
    """What the run's process sent, for the server's pump: ``drain()`` the items
    (``("block", cols, …)``, ``("health", t, info, …)``); ``queued``, ``dropped``: the
    run's queue counts at the latest message; ``received``: the run's items that arrived
    (estimate batches and health reports: ``received + dropped == queued`` once all is
    sent)."""

    def __init__(self, maxlen: int = INBOX_MESSAGES) -> None:
        self._items: deque = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self.queued = self.dropped = self.received = 0
        self.lost_here = 0  # messages this process dropped itself (its server fell behind)

    def put(self, msg: tuple) -> None:
        with self._lock:
            if len(self._items) == self._items.maxlen:
                self.lost_here += 1
            self._items.append(msg)
            self.received += msg[2] if msg[0] == "block" else 1
            self.queued, self.dropped = msg[-2], msg[-1]

    def drain(self) -> list:
        with self._lock:
            items = list(self._items)
            self._items.clear()
        return items


def serve(conn) -> None:
    """The dashboard's process: read its options (the first message, JSON), listen, say
    ``("ready", port)`` or ``("error", sentence)`` on ``conn``, then take the run's
    messages until it is over."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()
    import json

    o = json.loads(conn.recv_bytes())
    from .server import DashboardServer
    from .wire import decode

    inbox = Inbox()
    server = DashboardServer(inbox, o.pop("host"), o.pop("port"), **o)
    try:
        server.start()
    except ValueError as exc:
        conn.send_bytes(json.dumps(["error", str(exc)]).encode())
        return
    conn.send_bytes(json.dumps(["ready", server.port]).encode())
    try:
        while True:
            if not conn.poll(1.0):
                if os.getppid() != parent:
                    return  # the run's process died (this one was re-parented)
                continue
            try:
                data = conn.recv_bytes()
            except (EOFError, OSError):
                return  # the run's process closed its end, or died
            msg = decode(data)
            if msg[0] == "quit":
                return
            inbox.put(msg)
    finally:
        server.stop()


def start(host: str, port: int, options: dict, timeout: float = 60.0):
    """Start the dashboard's process and wait until it listens; → (process, conn, port)
    (``process``: a ``subprocess.Popen``; ``conn``: a ``multiprocessing`` connection).
    ValueError (one sentence) for a bind failure or a process that did not start."""
    import json
    import socket
    import subprocess
    import sys
    from multiprocessing.connection import Connection

    from .wire import json_plain

    option = options.get("option", "--dashboard")
    ours, theirs = socket.socketpair()  # both ends non-inheritable: no other child holds one
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "accel_rt.dashboard.child", str(theirs.fileno())],
            stdin=subprocess.DEVNULL,
            pass_fds=(theirs.fileno(),),
        )
    finally:
        theirs.close()  # only the child holds it now: its death reads as EOF here, ours there
    conn = Connection(ours.detach())

    def fail(sentence: str):
        with contextlib.suppress(OSError):
            conn.close()
        if proc.poll() is None:
            proc.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(5.0)
        return ValueError(sentence)

    try:
        opts = {"host": host, "port": port, **options}
        conn.send_bytes(json.dumps(opts, default=json_plain).encode())
        if not conn.poll(timeout):
            raise fail(f"{option}: the dashboard's process did not start in {timeout:g} s")
        kind, value = json.loads(conn.recv_bytes())
    except (EOFError, OSError):
        proc.wait(5.0)
        raise fail(
            f"{option}: the dashboard's process failed as it started (exit status "
            f"{proc.returncode})"
        ) from None
    if kind != "ready":
        raise fail(value)
    return proc, conn, int(value)


if __name__ == "__main__":
    from multiprocessing.connection import Connection as _Connection

    from accel_rt.dashboard.child import serve as _serve  # the module's one copy

    _serve(_Connection(int(sys.argv[1])))
