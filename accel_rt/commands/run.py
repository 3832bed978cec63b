"""``accel-rt run``: attach to a sensor and publish compensated acceleration in real time.

Source: ``--serial URL`` (any pyserial URL: /dev/ttyUSB0, spy://…, socket://host:port,
rfc2217://…) or a CAN bus with python-can's own options (``-i IFACE -c CHANNEL
[-b BITRATE] [--fd] [--bus-kwargs …]``); with ``--dbc FILE --dbc-message M --dbc-angle S``
a third-party sensor's DBC-described frame. Outputs: ``--publish serial`` (back on the
same port), ``serial:URL`` (another port), ``can`` (the CAN bus given by -i/-c); ``--csv``,
``--jsonl``; a status line on a TTY. ``--capture F`` records the raw input losslessly
(serial: .artcap, see accel_rt.drivers.capture; CAN: .blf/.asc/.log). SIGINT/SIGTERM end
the run cleanly: capture and sinks are flushed and a summary of the counters printed.

Exit status: 0 the run completed and every output holds everything; 2 refused at start
(bad argument, configuration, port or bus that cannot be opened, an output path that
cannot be written), nothing run; 3 the run completed but an output (capture, CSV, JSON
lines, an own publish port/bus, the summary JSON) failed — said on stderr when it
happened, counted in the summary; 1 the run completed but not one sample was decoded
("no data", with the stall sentence; 3 wins over 1) (docs/RUNTIME.md, "Exit status").
"""

from __future__ import annotations

import argparse
import atexit
import gc
import json
import math
import os
import signal
import sys
from pathlib import Path

import can
import can.cli
import serial

from firmware_protocol import CanEncoder

# the estimator's machinery (scipy: seconds) is imported by run(), not here: ``accel-rt
# run --help`` needs only argparse and python-can's bus options
from ..dashboard import add_dashboard_argument, parse_address
from ._common import (
    add_estimator_arguments,
    bus_config,
    check_estimator_options,
    check_number,
    dbc_file,
    dbc_limit,
)

#: exit statuses of ``accel-rt run`` (2 is also the CLI's for any ValueError)
EXIT_OK, EXIT_REFUSED, EXIT_OUTPUT_FAILED = 0, 2, 3
#: the smallest --capture-max-bytes: a piece below it holds about one read
CAPTURE_MIN_BYTES = 4096
EXIT_NO_DATA = 1  # the run completed but not one sample was decoded (3 wins over it)

NAME = "run"
HELP = "attach to a sensor (serial or CAN) and publish compensated acceleration"


def add_arguments(p):
    src = p.add_argument_group("source")
    src.add_argument("--serial", metavar="URL", help="serial port or pyserial URL")
    src.add_argument("--baud", type=int, default=921600, help="serial baud rate (921600)")
    can.cli.add_bus_arguments(p, group_title="CAN bus (python-can conventions)")
    src.add_argument("--dbc", metavar="FILE", help="third-party sensor described by a DBC")
    src.add_argument("--dbc-message", metavar="NAME", help="DBC message (name or id)")
    src.add_argument("--dbc-angle", metavar="SIGNAL", help="DBC signal with the angle")
    src.add_argument("--dbc-counter", metavar="SIGNAL", help="DBC signal with a sample counter")
    src.add_argument("--dbc-unit", metavar="UNIT", help="angle unit if the DBC has none")
    src.add_argument(
        "--dbc-max-angle",
        type=float,
        metavar="RAD",
        help="largest |angle| accepted from the DBC signal, rad (0.5): "
        "beyond it, or outside the signal's DBC minimum/maximum, a sample "
        "is invalid (masked, counted)",
    )
    add_estimator_arguments(p)
    out = p.add_argument_group("outputs")
    out.add_argument(
        "--publish",
        action="append",
        default=[],
        metavar="serial[:URL]|can",
        help="output/health frames: serial (same port), serial:URL, can",
    )
    out.add_argument("--csv", metavar="F", help="write every estimate to a CSV file")
    out.add_argument("--jsonl", metavar="F", help="estimates and health as JSON lines")
    out.add_argument("--capture", metavar="F", help="record the raw input (lossless)")
    out.add_argument(
        "--capture-max-bytes", type=int, metavar="N", help="rotate the capture file at N bytes"
    )
    out.add_argument(
        "--status",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="live status line (default: on a TTY)",
    )
    add_dashboard_argument(out)
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument(
        "--health-period",
        type=float,
        default=1.0,
        metavar="S",
        help="health frames and status every S seconds (1)",
    )
    p.add_argument(
        "--max-lag",
        type=float,
        default=2.0,
        metavar="S",
        help="input older than S seconds is captured but not estimated (2)",
    )
    p.add_argument("--summary-json", metavar="F", help="write the final summary as JSON")


def _bus_factory(cfg: dict):
    def make():
        from ..drivers import LinkError
        from ..drivers.slcan import open_can_bus

        try:
            return open_can_bus(**cfg)  # can.Bus, slcan on the buffered bus
        except Exception as exc:  # noqa: BLE001 - python-can raises many kinds
            raise LinkError(f"cannot open CAN bus {cfg}: {exc}") from None

    return make


class _BusWriter:
    """Publishing on a CAN bus that is not the source."""

    def __init__(self, bus, layout, fd):
        from ..drivers.slcan import send_messages  # the drivers import scipy: not at --help

        self.bus = bus
        self.encoder = CanEncoder(layout, fd)
        self._send = send_messages

    def send_frame(self, frame):
        self._send(self.bus, self.encoder.encode_messages(frame), timeout=0.1)

    def close(self):
        self.bus.shutdown()


def check_output_path(option: str, path) -> None:
    """Refuse (ValueError, one sentence) an output path that cannot be written: a
    directory, a directory that does not exist or is not writable, a file not writable."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {path}: is a directory, not a file")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"{option} {path}: the directory {parent} does not exist")
    if p.exists():
        if not os.access(p, os.W_OK):
            raise ValueError(f"{option} {path}: the file is not writable")
    elif not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {path}: the directory {parent} is not writable")


def _check_outputs(args) -> None:
    seen: dict = {}
    for opt, path in (
        ("--csv", args.csv),
        ("--jsonl", args.jsonl),
        ("--capture", args.capture),
        ("--summary-json", args.summary_json),
    ):
        if not path:
            continue
        check_output_path(opt, path)
        key = os.path.realpath(path)
        if key in seen and not key.startswith("/dev/"):
            raise ValueError(f"{opt} {path}: the same file as {seen[key]}")
        seen[key] = opt


def check_options(args) -> None:
    """Every numeric option of ``run`` in its documented range (docs/EXIT_STATUS.md)."""
    check_estimator_options(args)
    check_number("--duration", args.duration, lo=0, lo_open=True, hi=1e9, unit="s")
    check_number("--max-lag", args.max_lag, lo=0, lo_open=True, hi=86400, unit="s")
    check_number("--health-period", args.health_period, lo=0, lo_open=True, hi=3600, unit="s")
    check_number("--baud", args.baud, lo=1, hi=100_000_000, unit="bit/s")
    check_number(
        "--capture-max-bytes",
        args.capture_max_bytes,
        lo=CAPTURE_MIN_BYTES,
        hi=2**62,
        unit="bytes",
        why="a smaller piece holds about one read: the "
        "capture would open a new file for every read",
    )
    if args.dbc:
        dbc_file(args.dbc)
    if args.dashboard:
        parse_address(args.dashboard)


def run(args) -> int:
    from ..config import check_memory, load_config
    from ..drivers import (
        CanSource,
        CsvSink,
        DbcSource,
        JsonLinesSink,
        LinkError,
        SerialSource,
        StatusLine,
        open_capture,
    )
    from ..jit import warm_estimator
    from ..stream import hop_and_max_gap, pipeline_for
    from ..stream.runtime import Runtime, live_steps

    check_options(args)
    _check_outputs(args)
    cfg = load_config(args.config)
    check_memory(cfg)
    hop, max_gap = hop_and_max_gap(cfg, args.hop, args.max_gap)
    bus_cfg = bus_config(args)
    layout = cfg.protocol.can_layout()
    fd = bool(bus_cfg and bus_cfg.get("fd")) or cfg.protocol.can_fd
    if args.serial and args.dbc:
        raise ValueError("--dbc reads a CAN bus; give -i/-c instead of --serial")
    if args.serial:
        source = SerialSource(args.serial, baudrate=args.baud)
    elif bus_cfg is not None:
        desc = f"CAN bus {bus_cfg.get('interface', '')}:{bus_cfg.get('channel', '')}"
        if args.dbc:
            if not (args.dbc_message and args.dbc_angle):
                raise ValueError("--dbc needs --dbc-message and --dbc-angle")
            source = DbcSource(
                _bus_factory(bus_cfg),
                args.dbc,
                args.dbc_message,
                args.dbc_angle,
                args.dbc_counter,
                args.dbc_unit,
                describe=desc,
                **dbc_limit(args),
            )
        else:
            source = CanSource(_bus_factory(bus_cfg), layout, fd, describe=desc)
    else:
        raise ValueError("no source: give --serial URL or a CAN bus with -i IFACE -c CHANNEL")

    # the source opened before the estimator is built (the refined compensation's fit,
    # the masked solver: seconds), so the port or bus holds what arrives meanwhile — a
    # bus opened later never sees it; the runtime then reads it as it starts
    try:
        source.open()
    except LinkError as exc:
        print(f"accel-rt run: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    try:
        est = cfg.build_estimator()
        pipeline = pipeline_for(cfg, est, source, hop, max_gap)
        step, compiled = live_steps(est, hop)  # numba only where steps need it (~110 MB)
        if compiled:
            warm_estimator()  # a cold cache compiles now, not mid-stream
    except BaseException:
        source.close()
        raise
    sinks, extra = [], []
    dash = None
    try:
        if args.dashboard:
            from ..dashboard import start_dashboard

            dash = start_dashboard(
                args.dashboard,
                delta0=pipeline.delta0,
                window=est.window,
                meta={"title": "accel-rt run", "source": source.describe},
                say=lambda m: print(m, file=sys.stderr, flush=True),
                prog="accel-rt run",
            )
        for spec in args.publish:
            sinks.append(_publisher(spec, args, source, bus_cfg, layout, fd, extra))
        if args.csv:
            sinks.append(CsvSink(args.csv))
        if args.jsonl:
            sinks.append(JsonLinesSink(args.jsonl))
        status = StatusLine(sys.stderr, force=bool(args.status))
        if args.status is False:
            status.enabled = False
        sinks.append(status)
        if dash is not None:
            sinks.append(dash)  # the last sink: the publishers go first
        capture = None
        if args.capture:
            capture = open_capture(
                args.capture,
                source.kind if source.kind == "serial" else "can",
                args.capture_max_bytes,
                layout=layout,
            )
    except BaseException:
        for s in sinks:
            s.close()
        if dash is not None:
            dash.close()
        for w in extra:
            w.close()
        source.close()
        raise

    summary_f = None
    summary_new = bool(args.summary_json) and not os.path.exists(args.summary_json)
    if args.summary_json:
        try:
            summary_f = open(args.summary_json, "w", encoding="utf-8")  # noqa: SIM115
        except OSError as exc:
            for s in sinks:
                s.close()
            if capture is not None:
                capture.close()
            for w in extra:
                w.close()
            source.close()
            raise ValueError(
                f"--summary-json {args.summary_json}: cannot write it ({exc.strerror})"
            ) from None

    def log(msg: str) -> None:
        status.interrupt()
        print(f"accel-rt run: {msg}", file=sys.stderr, flush=True)

    rt = Runtime(
        source,
        pipeline,
        sinks,
        capture,
        health_period=args.health_period,
        duration=args.duration,
        max_lag=args.max_lag,
        log=log,
        max_step_samples=step,
    )
    old = {s: signal.signal(s, rt.stop) for s in (signal.SIGINT, signal.SIGTERM)}
    sys.setswitchinterval(0.0001)  # the reader thread gets the GIL back quickly
    try:
        summary = rt.run(source_open=True)
    except LinkError as exc:
        for s in sinks:
            s.close()
        if capture is not None:
            capture.close()
        print(f"accel-rt run: {exc}", file=sys.stderr)
        if summary_f is not None:
            summary_f.close()
            if summary_new:
                try:
                    os.unlink(args.summary_json)
                except OSError:
                    pass
        return EXIT_REFUSED
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for w in extra:
            w.close()
    _print_summary(summary)
    if dash is not None:
        print(f"accel-rt run: {dash.summary_line()}", file=sys.stderr, flush=True)
    _quick_exit()
    if summary_f is not None:
        try:
            with summary_f:
                json.dump(_clean(summary), summary_f, indent=1, default=_plain)
                summary_f.write("\n")
        except OSError as exc:
            print(
                f"accel-rt run: cannot write {args.summary_json}: {exc.strerror}",
                file=sys.stderr,
                flush=True,
            )
            return EXIT_OUTPUT_FAILED
    if summary["output_failed"]:
        print(
            f"accel-rt run: an output failed ({summary['output_errors']} failed "
            f"writes), exit status {EXIT_OUTPUT_FAILED}; latest: "
            f"{summary['output_error']}",
            file=sys.stderr,
            flush=True,
        )
        return EXIT_OUTPUT_FAILED
    if not summary.get("samples_in"):
        why = f": {summary['stall']}" if summary.get("stall") else ""
        print(
            f"accel-rt run: no data: not one sample decoded in {summary['elapsed_s']:.1f} "
            f"s{why}; exit status {EXIT_NO_DATA}",
            file=sys.stderr,
            flush=True,
        )
        return EXIT_NO_DATA
    return EXIT_OK


def _quick_exit() -> None:
    """At interpreter exit, skip the final garbage collection over the millions of
    objects numba and scipy leave (0.5–1.3 s on the development machine): the process
    ends promptly after a stop. Registered once, run only at exit (atexit runs first)."""
    global _QUICK_EXIT
    if not _QUICK_EXIT:
        _QUICK_EXIT = True
        atexit.register(gc.freeze)


_QUICK_EXIT = False


def _clean(v):
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _plain(v):
    try:
        return _clean(v.item())
    except AttributeError:
        return str(v)


def _publisher(spec: str, args, source, bus_cfg, layout, fd, extra: list):
    """The sink for one ``--publish`` value; a CAN bus opened for it goes into ``extra``."""
    from ..drivers import CanPublisher, CanSource, SerialPublisher, SerialSource

    if spec == "serial":
        if not isinstance(source, SerialSource):
            raise ValueError(
                "--publish serial answers on the serial source; use serial:URL for another port"
            )
        return SerialPublisher(source)
    if spec.startswith("serial:"):
        url = spec[len("serial:") :]
        try:
            port = serial.serial_for_url(url, baudrate=args.baud, timeout=0.1, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ValueError(f"--publish {spec}: cannot open {url} ({exc})") from None
        return SerialPublisher(port, owns=True, name=spec)
    if spec == "can":
        if isinstance(source, CanSource):
            return CanPublisher(source)
        if bus_cfg is None:
            raise ValueError("--publish can needs a CAN bus (-i IFACE -c CHANNEL)")
        w = _BusWriter(_bus_factory(bus_cfg)(), layout, fd)
        extra.append(w)
        return CanPublisher(
            w, own=True, name=f"CAN bus {bus_cfg.get('interface', '')}:{bus_cfg.get('channel', '')}"
        )
    raise ValueError(f"--publish {spec!r}: use serial, serial:URL or can")


def _print_summary(d: dict) -> None:
    keys = (
        "state",
        "elapsed_s",
        "frames_ok",
        "crc_failures",
        "resyncs",
        "samples_in",
        "samples_used",
        "samples_invalid",
        "samples_before_info",
        "samples_behind",
        "gaps",
        "samples_lost",
        "gaps_masked",
        "duplicates",
        "out_of_order",
        "resets",
        "restarts",
        "windows",
        "windows_degraded",
        "windows_mismatch",
        "outputs",
        "reconnects",
        "publish_errors",
        "capture_records",
        "unsupported_version",
        "outputs_clamped",
        "mean_rate_hz",
        "jitter_rms_s",
    )
    parts = []
    for k in keys:
        if k in d:
            v = d[k]
            parts.append(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}")
    print("accel-rt run summary: " + " ".join(parts), file=sys.stderr, flush=True)
    if d.get("other_sensor_frames"):
        print(
            f"accel-rt run: {d['other_sensor_frames']} frames of other sensors on this link "
            "were counted but not estimated: this run serves sensor 0 only",
            file=sys.stderr,
            flush=True,
        )
    if d.get("samples_skipped_at_stop"):
        print(
            f"accel-rt run: at the stop, {d['samples_skipped_at_stop']} samples still "
            "queued were not estimated (counted in samples_behind, recorded as skipped "
            "in the capture)",
            file=sys.stderr,
            flush=True,
        )
    outs = [_describe_output(o) for o in d.get("outputs_written", [])]
    if outs:
        print("accel-rt run outputs: " + "; ".join(outs), file=sys.stderr, flush=True)


def _describe_output(o: dict) -> str:
    kind = o.get("output")
    if kind == "capture":
        files = o.get("files") or [o.get("file")]
        more = f" ({len(files)} files)" if len(files) > 1 else ""
        return (
            f"capture {o['file']}{more}: {o['records']} records ({o['bytes']} bytes) "
            f"written, {o['records_lost']} records ({o['bytes_lost']} bytes) lost"
        )
    if kind == "publish":
        return f"publish {o['file']}: {o['frames']} frames sent, {o['frames_lost']} lost"
    return f"{kind} {o['file']}: {o['rows']} rows written, {o['rows_lost']} lost"
