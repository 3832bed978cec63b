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

With several inputs, ``--csv DIR`` etc. write ``DIR/REL.csv`` where REL is the input's path
relative to the inputs' common parent directory (subdirectories are created); a pattern
takes ``{name}`` (the file name) or ``{relpath}`` (that relative path). Every output path is
checked before any replay starts: two outputs on one path, an output on an input, a
missing or unwritable directory, ``--can-log *.db`` are refused with one sentence.

``--cluster ADDRESS`` replays on a Dask cluster (``tcp://HOST:PORT`` of a running
scheduler, or ``local[:N]``: N worker processes here), one task per recording, the same
output bytes (``accel_rt.replay.fleet``, docs/FLEET.md); ``--fleet DIR`` writes the
estimates as a Parquet dataset partitioned by sensor and recording and a fleet summary
(CSV and JSON, one row per recording), with or without ``--cluster``. ``--split``
cuts a long serial capture in time when there are more workers than recordings (or into
N pieces): the pieces replayed in parallel, stitched into the same bytes
(``accel_rt.replay.split``).

Exit status (the largest over the files): 0 every file replayed; 1 a file had nothing
usable; 2 bad input or arguments (refused; an unreachable scheduler); 4 replayed, but an
input was truncated or damaged (what was readable was used; one line per defect on
stderr); 70 a recording the cluster could not replay (its workers died, or a bug).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from ..dashboard import add_dashboard_argument, parse_address
from ..replay import (
    ReplayOptions,
    expand_inputs,
    format_summary,
    replay_files,
)
from ._common import (
    add_estimator_arguments,
    bus_config,
    check_estimator_options,
    check_number,
    dbc_file,
    dbc_limit,
    input_file,
)

NAME = "replay"
HELP = "replay captures and bus logs through the pipeline: CSV/Parquet, plots, summary"


def add_arguments(p):
    import can.cli

    p.add_argument("inputs", nargs="+", metavar="FILE|DIR", help="captures, logs, folders")
    add_estimator_arguments(p)
    p.add_argument(
        "--exact",
        action="store_true",
        help="read by read through the live loop and its decoder (slow; the "
        "default bulk path gives the same numbers)",
    )
    src = p.add_argument_group("third-party sensor (DBC)")
    src.add_argument("--dbc", metavar="FILE", help="DBC describing the angle signal")
    src.add_argument("--dbc-message", metavar="NAME", help="DBC message (name or id)")
    src.add_argument("--dbc-angle", metavar="SIGNAL", help="signal with the angle")
    src.add_argument("--dbc-counter", metavar="SIGNAL", help="signal with a sample counter")
    src.add_argument("--dbc-unit", metavar="UNIT", help="angle unit if the DBC has none")
    src.add_argument(
        "--dbc-max-angle",
        type=float,
        metavar="RAD",
        help="largest |angle| accepted from the DBC signal, rad (0.5): "
        "beyond it, or outside the signal's DBC minimum/maximum, a sample "
        "is invalid (masked, counted)",
    )
    out = p.add_argument_group("outputs (with several inputs: a directory or a {name} pattern)")
    out.add_argument("--csv", metavar="F", help="every estimate as CSV")
    out.add_argument("--parquet", metavar="F", help="every estimate as Parquet (pyarrow)")
    out.add_argument(
        "--can-log",
        metavar="F",
        help="the Output frames as a CAN log "
        "(python-can writer by suffix: .blf .asc .log .trc .csv)",
    )
    out.add_argument(
        "--plot",
        metavar="F.png",
        help="acceleration ± σ, amplitude, flagged spans, Allan deviation (matplotlib)",
    )
    out.add_argument("--summary-json", metavar="F", help="the summary as JSON")
    out.add_argument(
        "--fleet",
        metavar="DIR",
        help="fleet outputs in DIR: the estimates as a Parquet dataset partitioned by "
        "sensor and recording, fleet_summary.csv/.json (one row per recording)",
    )
    out.add_argument("--jobs", type=int, default=2, help="parallel workers (2)")
    out.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="replay on a Dask cluster: a scheduler's tcp://HOST:PORT, or local[:N] "
        "(N worker processes here); one task per recording, the same output bytes "
        "(pip install 'accel-rt[cluster]'; see docs/FLEET.md)",
    )
    out.add_argument(
        "--split",
        default="auto",
        metavar="auto|off|N",
        help="cut a long serial capture in time, its pieces replayed in parallel and "
        "stitched (the same bytes): auto when there are more workers (--cluster, "
        "--jobs) than recordings and the capture holds at least 8 MB of records; N "
        "pieces for every capture; off (see docs/FLEET.md)",
    )
    out.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar (default: on a TTY)",
    )
    pub = p.add_argument_group("publish the Output frames on a CAN bus (python-can)")
    pub.add_argument("--publish", action="store_true", help="send them on the bus -i/-c")
    pub.add_argument("--realtime", action="store_true", help="at the recorded pace")
    add_dashboard_argument(pub, "the replay, at the recorded pace (with --realtime)")
    can.cli.add_bus_arguments(p, group_title="CAN bus for --publish")


#: (option, attribute, extension of DIR/REL.EXT)
_OUTPUTS = (
    ("--csv", "csv", ".csv"),
    ("--parquet", "parquet", ".parquet"),
    ("--plot", "plot", ".png"),
    ("--can-log", "can_log", ".blf"),
    ("--summary-json", "summary_json", ".summary.json"),
)
_CAN_WRITERS = (".asc", ".blf", ".csv", ".log", ".trc", ".mf4", ".txt")


def _relpaths(paths) -> list[str]:
    """Each input's path relative to the inputs' common parent directory."""
    full = [Path(os.path.abspath(p)) for p in paths]
    if len(full) == 1:
        return [full[0].name]
    common = Path(os.path.commonpath([str(p.parent) for p in full]))
    return [p.relative_to(common).as_posix() for p in full]


def _plan_outputs(args, paths) -> dict:
    """{input: {attribute: target path}}, every target checked before any work: a
    sentence (ValueError) for two outputs on one path, an output on an input, a
    directory that is missing or not writable, a CAN log python-can cannot write whole."""
    many = len(paths) > 1
    rel = _relpaths(paths)
    plan: dict = {str(p): {} for p in paths}
    owner: dict = {}  # resolved target -> (option, input)
    inputs = {Path(os.path.abspath(p)) for p in paths}
    make: set = set()  # directories to create
    for opt, attr, ext in _OUTPUTS:
        spec = getattr(args, attr)
        if spec is None:
            continue
        pattern = "{name}" in spec or "{relpath}" in spec
        if many and not pattern:
            base = Path(spec)
            if base.exists() and not base.is_dir():
                raise ValueError(
                    f"{opt} {spec}: is a file; with several inputs give a "
                    "directory or a pattern with {name} or {relpath}"
                )
            anchor = _existing_parent(base)
            _writable_dir(opt, spec, anchor)
        for p, r in zip(paths, rel, strict=True):
            if pattern:
                t = Path(spec.replace("{name}", Path(p).name).replace("{relpath}", r))
                # directories that {relpath} adds are created; the rest must exist
                fixed = Path(spec.replace("{relpath}", "x").replace("{name}", "x")).parent
            elif many:
                t = Path(spec) / f"{r}{ext}"
                fixed = None
            else:
                t = Path(spec)
                fixed = t.parent
            if opt == "--can-log":
                _check_can_log(t)
            if fixed is not None:
                if not fixed.is_dir():
                    raise ValueError(f"{opt} {t}: the directory {fixed} does not exist")
                _writable_dir(opt, str(t), fixed)
            if t.is_dir():
                raise ValueError(f"{opt} {t}: is a directory")
            if t.exists() and not os.access(t, os.W_OK):
                raise ValueError(f"{opt} {t}: the file is not writable")
            key = Path(os.path.abspath(t))
            if key in inputs:
                raise ValueError(f"{opt} {t} would overwrite an input")
            if key in owner:
                o_opt, o_in = owner[key]
                if o_in == str(p):
                    if o_opt == opt:
                        raise ValueError(
                            f"{p} is given twice (its {opt} output would be written twice)"
                        )
                    raise ValueError(f"{o_opt} and {opt} would both write {t}")
                raise ValueError(
                    f"{o_in} and {p} would both write {opt} {t}; "
                    "name outputs after {relpath} or use a directory"
                )
            owner[key] = (opt, str(p))
            plan[str(p)][attr] = str(t)
            if t.parent != fixed:
                make.add(t.parent)
    for d in sorted(make):
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(
                f"cannot create the output directory {d}: {exc.strerror or exc}"
            ) from None
    return plan


def _existing_parent(p: Path) -> Path:
    p = Path(os.path.abspath(p))
    while not p.exists():
        p = p.parent
    return p


def _writable_dir(opt: str, target: str, d: Path) -> None:
    d = Path(d) if str(d) else Path(".")
    if not d.is_dir():
        raise ValueError(f"{opt} {target}: {d} is not a directory")
    try:  # os.access alone says yes to root on a file system that refuses writes
        if not os.access(d, os.W_OK | os.X_OK):
            raise PermissionError(13, "permission denied")
        fd, probe = tempfile.mkstemp(prefix=".accel-rt-probe-", dir=d)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(
            f"{opt} {target}: the directory {d} is not writable ({exc.strerror or exc})"
        ) from None


def _check_can_log(t: Path) -> None:
    name = t.name.lower()
    suffix = Path(name[:-3] if name.endswith(".gz") else name).suffix
    if suffix == ".db":
        raise ValueError(
            f"--can-log {t}: python-can's SQLite writer (.db) drops frames on "
            "stop; write .blf, .asc or .log"
        )
    if suffix not in _CAN_WRITERS:
        raise ValueError(
            f"--can-log {t}: python-can has no writer for "
            f"{suffix or 'a file without suffix'!r} (use .blf, .asc, .log, "
            ".trc or .csv)"
        )


class _Writer:
    """Writes one result's outputs (runs in the worker process) to the planned paths."""

    def __init__(self, args, plan: dict, fleet=None) -> None:
        self.config = args.config
        self.plan = plan
        self.fleet = fleet  # accel_rt.replay.fleet.FleetOutputs (--fleet): returns a row

    def __call__(self, res):
        from ..config import load_config
        from ..replay import plot, write_can_log, write_csv, write_parquet, write_summary

        targets = self.plan.get(res.path, {})
        t = targets.get("csv")
        if t:
            write_csv(res, t)
        t = targets.get("parquet")
        if t:
            write_parquet(res, t)
        t = targets.get("plot")
        if t:
            plot(res, t)
        t = targets.get("can_log")
        if t:
            cfg = load_config(self.config)
            write_can_log(res, t, cfg.protocol.can_layout(), cfg.protocol.can_fd)
        t = targets.get("summary_json")
        if t:
            write_summary(res.summary, t)
        return self.fleet(res) if self.fleet is not None else None

    def absolute(self) -> _Writer:
        """This writer with absolute paths (a cluster's workers have other working
        directories): the plan's keys (inputs) and targets, the configuration."""
        w = _Writer.__new__(_Writer)
        w.config = _abs(self.config)
        w.plan = {_abs(k): {a: _abs(t) for a, t in v.items()} for k, v in self.plan.items()}
        w.fleet = self.fleet
        if self.fleet is not None:
            w.fleet = type(self.fleet)(
                _abs(self.fleet.root), {_abs(k): n for k, n in self.fleet.names.items()}
            )
        return w


def _abs(p):
    return None if p is None else os.path.abspath(p)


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


def _failed_status(err, nothing: bool) -> int:
    """1 nothing usable, 2 a bad input; 70 a task the cluster could not complete (its
    worker died more often than the scheduler allows, or a bug): not the input's fault."""
    if nothing:
        return 1
    if type(err) is not str:
        from ..replay.fleet import TaskFailed

        if isinstance(err, TaskFailed):
            return 70
    return 2


def run(args) -> int:
    check_estimator_options(args)
    check_number("--jobs", args.jobs, lo=1, hi=256)
    from ..replay.split import parse_split

    args.split = parse_split(args.split)
    if args.dbc:
        dbc_file(args.dbc)
    paths = expand_inputs(args.inputs)
    for p in paths:  # a FIFO or a device would block the reader: refused before any work
        if os.path.lexists(p):
            input_file(p, "recording (a capture or a CAN log)")
    many = len(paths) > 1
    if args.realtime and not (args.publish or args.dashboard):
        raise ValueError("--realtime paces --publish or --dashboard; give one of them too")
    if args.dashboard and not args.realtime:
        raise ValueError("--dashboard shows the replay at its recorded pace; give --realtime too")
    if args.publish and many:
        raise ValueError("--publish replays one file at a time")
    if args.dashboard:
        if many:
            raise ValueError("--dashboard replays one file at a time")
        parse_address(args.dashboard)
        if args.cluster:
            raise ValueError("--dashboard shows a replay here, not on a cluster: drop --cluster")
    cluster = None
    if args.cluster:
        from ..replay.fleet import cluster_spec, require_distributed

        if args.publish:
            raise ValueError("--publish replays here, not on a cluster: drop --cluster")
        cluster = cluster_spec(args.cluster)
        require_distributed()
    if args.fleet:
        from ..replay.report import have_pyarrow

        if not have_pyarrow():
            raise ValueError(
                "--fleet writes Parquet and needs pyarrow, which is not installed: "
                "pip install 'accel-rt[parquet]'"
            )
        fleet_dir = Path(args.fleet)
        if fleet_dir.exists() and not fleet_dir.is_dir():
            raise ValueError(f"--fleet {args.fleet}: is a file; give a directory")
        _writable_dir("--fleet", args.fleet, _existing_parent(fleet_dir))
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise ValueError(
                "--plot needs matplotlib, which is not installed: pip install 'accel-rt[plot]'"
            ) from None
    if args.parquet:
        from ..replay.report import have_pyarrow

        if not have_pyarrow():
            raise ValueError(
                "--parquet needs pyarrow, which is not installed: pip install 'accel-rt[parquet]'"
            )
    from ..config import check_memory, load_config

    check_memory(load_config(args.config))  # a bad config is one sentence, before any work
    progress = args.progress if args.progress is not None else sys.stderr.isatty()
    opt = ReplayOptions(
        config=args.config,
        hop=args.hop,
        max_gap=args.max_gap,
        exact=args.exact,
        dbc=args.dbc,
        dbc_message=args.dbc_message,
        dbc_angle=args.dbc_angle,
        dbc_counter=args.dbc_counter,
        dbc_unit=args.dbc_unit,
        dbc_max_angle=dbc_limit(args).get("max_abs_angle"),
        keep_outputs=bool(args.can_log or args.publish),
        progress=progress and not many,
    )
    if args.dbc:
        # a wrong DBC is the same sentence for every file: check it once, up front
        from ..drivers import DbcSource

        if not (args.dbc_message and args.dbc_angle):
            raise ValueError("--dbc needs --dbc-message and --dbc-angle")
        DbcSource(
            lambda: None,
            args.dbc,
            args.dbc_message,
            args.dbc_angle,
            args.dbc_counter,
            args.dbc_unit,
            **dbc_limit(args),
        )
    fleet = fleet_dir = None
    if args.fleet:
        from ..replay.fleet import FleetOutputs

        fleet_dir = Path(args.fleet)
        fleet = FleetOutputs(args.fleet, dict(zip(map(str, paths), _relpaths(paths), strict=True)))
    writer = _Writer(args, _plan_outputs(args, paths), fleet)
    if fleet is not None:
        fleet_dir.mkdir(parents=True, exist_ok=True)
        fleet.clear()
    dash = None
    if args.dashboard:  # listening before the replay: a port in use is refused at once
        from ..dashboard import start_dashboard

        cfg = load_config(args.config)
        dash = start_dashboard(
            args.dashboard,
            delta0=cfg.instrument.delta0,
            window=cfg.estimator.window,
            meta={"title": "accel-rt replay", "source": f"replay of {paths[0]}"},
            say=lambda m: print(m, file=sys.stderr, flush=True),
            prog="accel-rt replay",
        )
    try:
        return _replay(args, paths, opt, writer, progress, dash, cluster, fleet, fleet_dir)
    finally:
        if dash is not None:
            dash.close()


def _replay(args, paths, opt, writer, progress, dash, cluster, fleet, fleet_dir) -> int:
    here = args.publish or dash is not None  # the columns come back whole, written here
    if cluster is not None:
        from dataclasses import replace

        from ..replay.fleet import open_cluster, replay_on_cluster

        with open_cluster(cluster, log=lambda m: print(m, file=sys.stderr)) as client:
            results = replay_on_cluster(
                [_abs(p) for p in paths],
                replace(opt, config=_abs(opt.config), dbc=_abs(opt.dbc), progress=False),
                client,
                writer=writer.absolute(),
                progress=progress,
                split="off" if here else args.split,
                log=lambda m: print(m, file=sys.stderr),
            )
    elif args.split != "off" and not here and not opt.exact:
        from ..replay.split import replay_files_split

        results = replay_files_split(
            paths,
            opt,
            jobs=max(1, args.jobs),
            split=args.split,
            writer=writer,
            progress=progress,
            log=lambda m: print(m, file=sys.stderr),
        )
    else:
        results = replay_files(
            paths,
            opt,
            jobs=max(1, args.jobs),
            writer=None if here else writer,
            progress=progress,
        )
    status = 0
    rows = []
    for name, (_path, res, err, nothing) in zip(_relpaths(paths), results, strict=True):
        if res is None:
            print(f"accel-rt replay: {err}", file=sys.stderr)
            status = max(status, _failed_status(err, nothing))
            if fleet is not None:
                from ..replay.fleet import failed_row

                rows.append(failed_row(name, err, nothing))
            continue
        if fleet is not None and not here:
            rows.append(err)
        print(format_summary(res.summary), file=sys.stderr)
        for defect in res.summary.get("defects", ()):
            print(f"accel-rt replay: {defect}", file=sys.stderr)
            status = max(status, 4)
        if here:
            row = writer(res)
            if fleet is not None:
                rows.append(row)
        if dash is not None:
            _show(dash, res, args)
        elif args.publish:
            sent = _publish(res, args)
            print(f"  published {sent} CAN messages", file=sys.stderr)
    if fleet is not None:
        from ..replay.fleet import write_fleet_summary

        write_fleet_summary(rows, fleet_dir)
    return status


def _show(dash, res, args) -> None:
    """The replay on the dashboard at the recorded pace; with --publish, the bus paced
    alongside (its own thread)."""
    import threading

    from ..dashboard.replay import play

    sent: dict = {}
    th = None
    if args.publish:

        def send():
            try:
                sent["n"] = _publish(res, args)
            except ValueError as exc:  # said after the dashboard's replay, as without it
                sent["error"] = exc

        th = threading.Thread(target=send, name="publish", daemon=True)
        th.start()
    shown = play(dash, res.columns, res.summary)
    if th is not None:
        th.join()
        if "error" in sent:
            raise sent["error"]
        print(f"  published {sent.get('n', 0)} CAN messages", file=sys.stderr)
    print(f"  shown {shown} estimates; {dash.summary_line()}", file=sys.stderr)
