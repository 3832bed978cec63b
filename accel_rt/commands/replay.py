"""``accel-rt replay``: run captured input through the live pipeline, fast.

Inputs: accel-rt serial captures (``accel-rt run --capture F.artcap``) and every bus log
python-can reads (.asc, .blf, .log, .trc, .csv, .mf4 with asammdf, .db; .asc.gz/.log.gz…);
our protocol's frames, or with ``--dbc FILE --dbc-message M --dbc-angle S`` a third-party
signal. Several files or a directory: each replayed on its own, in parallel.

Outputs: ``--csv``/``--parquet`` (every estimate: sample_index, time, alpha_h, alpha_0h,
acceleration, sigma_acceleration, amplitude, phase, flags, …), ``--can-log F.blf`` (the
Output frames), ``--plot F.png``, ``--summary-json``; a summary on stderr. With several
inputs an output path is a directory (or a pattern with {name}). Both the default bulk
path and ``--exact`` (read by read through the live loop and its decoder) reproduce a
capture's live run bit for bit; the bulk path is much faster. ``--publish`` sends the Output
frames onto a CAN bus (python-can -i/-c), ``--realtime`` at the recorded pace.

Exit status: 0 every file replayed; 1 a file had nothing usable; 2 bad input or arguments.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..replay import (
    ReplayOptions,
    expand_inputs,
    format_summary,
    replay_files,
)
from ._common import add_estimator_arguments, bus_config

NAME = "replay"
HELP = "replay captures and bus logs through the pipeline: CSV/Parquet, plots, summary"


def add_arguments(p):
    import can.cli

    p.add_argument("inputs", nargs="+", metavar="FILE|DIR", help="captures, logs, folders")
    add_estimator_arguments(p)
    p.add_argument("--exact", action="store_true",
                   help="read by read through the live loop and its decoder (slow; the "
                        "default bulk path gives the same numbers)")
    src = p.add_argument_group("third-party sensor (DBC)")
    src.add_argument("--dbc", metavar="FILE", help="DBC describing the angle signal")
    src.add_argument("--dbc-message", metavar="NAME", help="DBC message (name or id)")
    src.add_argument("--dbc-angle", metavar="SIGNAL", help="signal with the angle")
    src.add_argument("--dbc-counter", metavar="SIGNAL", help="signal with a sample counter")
    src.add_argument("--dbc-unit", metavar="UNIT", help="angle unit if the DBC has none")
    out = p.add_argument_group("outputs (with several inputs: a directory or a {name} pattern)")
    out.add_argument("--csv", metavar="F", help="every estimate as CSV")
    out.add_argument("--parquet", metavar="F", help="every estimate as Parquet (pyarrow)")
    out.add_argument("--can-log", metavar="F", help="the Output frames as a CAN log "
                     "(python-can writer by suffix: .blf .asc .log .trc .csv)")
    out.add_argument("--plot", metavar="F.png", help="acceleration ± σ, amplitude, flagged "
                     "spans, Allan deviation (matplotlib)")
    out.add_argument("--summary-json", metavar="F", help="the summary as JSON")
    out.add_argument("--jobs", type=int, default=2, help="parallel workers (2)")
    out.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="progress bar (default: on a TTY)")
    pub = p.add_argument_group("publish the Output frames on a CAN bus (python-can)")
    pub.add_argument("--publish", action="store_true", help="send them on the bus -i/-c")
    pub.add_argument("--realtime", action="store_true", help="at the recorded pace")
    can.cli.add_bus_arguments(p, group_title="CAN bus for --publish")


def _target(spec: str | None, src: Path, ext: str, many: bool) -> str | None:
    if spec is None:
        return None
    if "{name}" in spec:
        return spec.replace("{name}", src.name)
    if many:
        d = Path(spec)
        d.mkdir(parents=True, exist_ok=True)
        return str(d / f"{src.name}{ext}")
    return spec


class _Writer:
    """Writes one result's outputs (runs in the worker process)."""

    def __init__(self, args, many: bool) -> None:
        self.a = args
        self.many = many

    def __call__(self, res):
        from ..config import load_config
        from ..replay import plot, write_can_log, write_csv, write_parquet, write_summary

        a, src = self.a, Path(res.path)
        t = _target(a.csv, src, ".csv", self.many)
        if t:
            write_csv(res, t)
        t = _target(a.parquet, src, ".parquet", self.many)
        if t:
            write_parquet(res, t)
        t = _target(a.plot, src, ".png", self.many)
        if t:
            plot(res, t)
        t = _target(a.can_log, src, ".blf", self.many)
        if t:
            cfg = load_config(a.config)
            write_can_log(res, t, cfg.protocol.can_layout(), cfg.protocol.can_fd)
        t = _target(a.summary_json, src, ".summary.json", self.many)
        if t:
            write_summary(res.summary, t)
        return None


def _publish(res, args) -> int:
    import can

    from firmware_protocol import CanEncoder

    from ..config import load_config

    cfg = load_config(args.config)
    bus_cfg = bus_config(args)
    if bus_cfg is None:
        raise ValueError("--publish needs a CAN bus (-i IFACE -c CHANNEL)")
    try:
        bus = can.Bus(**bus_cfg)
    except Exception as exc:  # noqa: BLE001 - python-can raises many kinds
        raise ValueError(f"--publish: cannot open CAN bus {bus_cfg}: {exc}") from None
    enc = CanEncoder(cfg.protocol.can_layout(), bool(bus_cfg.get("fd")) or cfg.protocol.can_fd)
    sent = 0
    try:
        start = time.monotonic()
        t0 = res.outputs[0][0] if res.outputs else 0.0
        for t, frame in res.outputs:
            if args.realtime:
                delay = (t - t0) - (time.monotonic() - start)
                if delay > 0:
                    time.sleep(delay)
            for m in enc.encode_messages(frame):
                bus.send(m, timeout=1.0)
                sent += 1
    except can.CanError as exc:
        raise ValueError(f"--publish: sending failed after {sent} messages: {exc}") from None
    finally:
        bus.shutdown()
    return sent


def run(args) -> int:
    paths = expand_inputs(args.inputs)
    many = len(paths) > 1
    if args.hop is not None and args.hop < 1:
        raise ValueError(f"--hop {args.hop}: must be ≥ 1")
    if args.realtime and not args.publish:
        raise ValueError("--realtime paces --publish; give --publish too")
    if args.publish and many:
        raise ValueError("--publish replays one file at a time")
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise ValueError("--plot needs matplotlib, which is not installed: "
                             "pip install 'accel-rt[plot]'") from None
    if args.parquet:
        from ..replay.report import have_pyarrow

        if not have_pyarrow():
            raise ValueError("--parquet needs pyarrow, which is not installed: "
                             "pip install 'accel-rt[parquet]'")
    from ..config import load_config

    load_config(args.config)  # a bad config is one sentence, before any work
    progress = args.progress if args.progress is not None else sys.stderr.isatty()
    opt = ReplayOptions(config=args.config, hop=args.hop, max_gap=args.max_gap,
                        exact=args.exact, dbc=args.dbc, dbc_message=args.dbc_message,
                        dbc_angle=args.dbc_angle, dbc_counter=args.dbc_counter,
                        dbc_unit=args.dbc_unit, keep_outputs=bool(args.can_log or args.publish),
                        progress=progress and not many)
    if args.dbc:
        # a wrong DBC is the same sentence for every file: check it once, up front
        from ..drivers import DbcSource

        if not (args.dbc_message and args.dbc_angle):
            raise ValueError("--dbc needs --dbc-message and --dbc-angle")
        DbcSource(lambda: None, args.dbc, args.dbc_message, args.dbc_angle, args.dbc_counter,
                  args.dbc_unit)
    writer = _Writer(args, many)
    results = replay_files(paths, opt, jobs=max(1, args.jobs),
                           writer=None if args.publish else writer)
    status = 0
    for _path, res, err, nothing in results:
        if res is None:
            print(f"accel-rt replay: {err}", file=sys.stderr)
            status = max(status, 1 if nothing else 2)
            continue
        print(format_summary(res.summary), file=sys.stderr)
        if args.publish:
            writer(res)
            sent = _publish(res, args)
            print(f"  published {sent} CAN messages", file=sys.stderr)
    return status
