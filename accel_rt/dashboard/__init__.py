"""``--dashboard [HOST:]PORT``: a live web page of a run (docs/DASHBOARD.md).

The run's process keeps only ``DashboardSink`` (``accel_rt.dashboard.sink``): ``publish``
puts a reference to the batch into a bounded queue that drops its oldest item when full
(counted) and does nothing else; a feeder thread sends the queue's content every 50 ms as
packed numpy columns (``accel_rt.dashboard.wire``) through a pipe to the dashboard's own
process (``accel_rt.dashboard.child``, multiprocessing's spawn context: it imports neither
numba nor the estimator), where the aiohttp server (``accel_rt.dashboard.server``)
decimates, computes the Allan deviation and serves the page, ``/api/latest``, ``/ws`` and
``/api/stream`` without the run's GIL. aiohttp is imported only there: ``accel-rt
--version`` never loads it. It binds 127.0.0.1 unless a host is given; any other address
is said with a warning. Read-only.
"""

from __future__ import annotations

import ipaddress

from .sink import FEED_PERIOD, QUEUE_ITEMS, DashboardSink, DropOldestQueue

__all__ = [
    "DEFAULT_HOST",
    "DashboardSink",
    "DropOldestQueue",
    "FEED_PERIOD",
    "QUEUE_ITEMS",
    "add_dashboard_argument",
    "is_loopback",
    "parse_address",
    "start_dashboard",
]

DEFAULT_HOST = "127.0.0.1"


def add_dashboard_argument(p, what: str = "the run") -> None:
    """``--dashboard [HOST:]PORT`` on a command's parser."""
    p.add_argument(
        "--dashboard",
        metavar="[HOST:]PORT",
        help=f"a live web page of {what} on http://HOST:PORT/ (host 127.0.0.1 unless "
        "given; read-only; docs/DASHBOARD.md)",
    )


def parse_address(spec: str, option: str = "--dashboard") -> tuple[str, int]:
    """``PORT``, ``HOST:PORT`` or ``[IPv6]:PORT`` → (host, port); host 127.0.0.1 when
    none is given; port 0 asks for any free port. ValueError (one sentence) otherwise."""
    s = str(spec).strip()
    host, port = DEFAULT_HOST, s
    if s.startswith("["):
        end = s.find("]")
        if end < 0 or s[end + 1 : end + 2] != ":":
            raise ValueError(f"{option} {spec}: give [IPv6]:PORT, e.g. [::1]:8050")
        host, port = s[1:end], s[end + 2 :]
    elif ":" in s:
        host, _, port = s.rpartition(":")
        if ":" in host:
            raise ValueError(f"{option} {spec}: an IPv6 host goes in brackets: [{host}]:{port}")
    if not host:
        raise ValueError(f"{option} {spec}: the host before ':' is empty")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{option} {spec}: the port must be a number 0–65535") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"{option} {spec}: the port must be a number 0–65535")
    return host, p


def is_loopback(host: str) -> bool:
    """Only this machine can reach ``host`` (127.0.0.0/8, ::1, localhost)."""
    if host.lower() in ("localhost", "localhost."):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def start_dashboard(
    spec: str,
    *,
    delta0: float,
    window: int | None,
    meta: dict | None = None,
    say=print,
    prog: str = "accel-rt",
    option: str = "--dashboard",
    queue_items: int = QUEUE_ITEMS,
    feed_period: float = FEED_PERIOD,
) -> DashboardSink:
    """Start the dashboard's process listening on ``spec`` (``[HOST:]PORT``) and return the
    sink to give the runtime (its ``close()`` ends the process). A non-loopback host is
    said with a warning through ``say``; a port in use (or any bind failure) is a
    ValueError, one sentence, before anything else starts."""
    import importlib.util

    host, port = parse_address(spec, option)
    if importlib.util.find_spec("aiohttp") is None:
        raise ValueError(f"{option} needs aiohttp, which is not installed: pip install aiohttp")
    from .child import start

    options = {"delta0": delta0, "window": window, "meta": meta, "option": option}
    proc, conn, bound = start(host, port, options)
    sink = DashboardSink(DropOldestQueue(queue_items), say=say, prog=prog)
    h = f"[{host}]" if ":" in host else host
    sink.server_url = f"http://{h}:{bound}/"
    sink.attach(proc, conn, feed_period)
    if not is_loopback(host):
        say(
            f"{prog}: warning: the dashboard listens on {host}: any machine that can reach "
            "this one can read it (read-only, no authentication); bind 127.0.0.1 "
            "(the default) to keep it local"
        )
    say(f"{prog}: dashboard on {sink.server_url} (read-only)")
    return sink
