"""Fleet replay: many recordings (or one long one) on a Dask ``distributed`` cluster.

    cluster_spec(text)             "local", "local:N" or a scheduler address, checked
    open_cluster(spec)             a connected ``distributed.Client`` (context manager)
    replay_on_cluster(paths, opt, client, writer=…)   one task per recording
    replay_task(path, opt, writer) the task: ``replay_file`` + the writer (a plain function)
    FleetOutputs                   the writer's fleet part: a Parquet dataset partitioned by
                                   sensor and recording, and one summary row per recording
    fleet_row(res, recording)      that row (frames, samples, gaps, …, Allan deviation)
    write_fleet_summary(rows, d)   fleet_summary.csv and fleet_summary.json
    cluster_runner(client)         the runner of ``accel_rt.replay.split.replay_split``:
                                   one long capture cut in time, its pieces as tasks

A recording (a rotated set counts as one, :func:`accel_rt.replay.expand_inputs`) is one
task; the worker opens it itself (``replay_file`` → ``open_replay_input``), so inputs,
configuration and outputs are paths every worker reads and writes: one shared file system
(paths are made absolute before they are sent). A worker writes exactly what the plain
replay writes (same functions, same bytes). ``distributed`` is imported here only, and
this module only when ``--cluster`` is given (``accel-rt --version`` stays light).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
from pathlib import Path
from urllib.parse import quote

import numpy as np

from .engine import NothingUsable, ReplayOptions, replay_file

__all__ = [
    "ClusterSpec",
    "require_distributed",
    "worker_versions",
    "blas_threads",
    "failed_row",
    "sensor_of",
    "cluster_spec",
    "open_cluster",
    "replay_task",
    "piece_task",
    "cluster_runner",
    "worker_count",
    "replay_on_cluster",
    "TaskFailed",
    "FleetOutputs",
    "fleet_row",
    "write_fleet_summary",
    "FLEET_COLUMNS",
    "ADEV_FACTORS",
    "CONNECT_TIMEOUT_S",
    "WORKER_TIMEOUT_S",
]

#: how long the client tries to reach the scheduler before one sentence (the issue: < 10 s)
CONNECT_TIMEOUT_S = 5.0
#: how long a reachable scheduler may have no worker before one sentence
WORKER_TIMEOUT_S = 20.0
#: re-runs of a task that raised (a worker that died is re-run by the scheduler itself,
#: up to ``distributed.scheduler.allowed-failures`` = 3 times)
RETRIES = 2
#: the Allan deviation columns of the fleet summary: τ = m·τ0, τ0 the spacing of
#: independent estimates (disjoint windows, ≥ K·δ0)
ADEV_FACTORS = (1, 10, 100)
_MEMORY_ENV = "ACCEL_RT_MEMORY_BUDGET_MB"  # accel_rt.config.MEMORY_BUDGET_ENV
_LOCAL = re.compile(r"local(?::(\d+))?")


# -- the cluster -------------------------------------------------------------------------


class ClusterSpec:
    """``--cluster``: ``local`` (``workers`` processes on this machine, a
    ``distributed.LocalCluster``) or the ``address`` of a running scheduler."""

    def __init__(self, address: str | None, workers: int | None) -> None:
        self.address = address
        self.workers = workers

    @property
    def local(self) -> bool:
        return self.address is None

    def __repr__(self) -> str:
        return f"local:{self.workers}" if self.local else self.address


def cluster_spec(text: str) -> ClusterSpec:
    """``local`` / ``local:N`` (N worker processes, 1 … 256; ``local``: one per core) or
    a scheduler address ``tcp://host:port`` (``host:port`` means tcp); else ValueError."""
    text = str(text).strip()
    m = _LOCAL.fullmatch(text)
    if m:
        n = int(m[1]) if m[1] else (os.cpu_count() or 1)
        if not 1 <= n <= 256:
            raise ValueError(f"--cluster {text}: the number of local workers must be 1 … 256")
        return ClusterSpec(None, n)
    if "://" not in text:
        text = "tcp://" + text
    scheme, _, rest = text.partition("://")
    host, _, port = rest.rpartition(":")
    if not scheme or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(
            f"--cluster {text}: give a Dask scheduler address tcp://HOST:PORT "
            "(dask scheduler prints it; 8786 by default) or local[:N]"
        )
    return ClusterSpec(text, None)


def require_distributed():
    try:
        import distributed
    except ImportError:
        raise ValueError(
            "--cluster needs Dask's distributed, which is not installed: "
            "pip install 'accel-rt[cluster]'"
        ) from None
    return distributed


def worker_versions() -> dict:
    """What a worker must share with the client for identical results (run on each):
    the versions of accel-rt and of the numerical libraries, threadpoolctl (the tasks
    pin the BLAS threads with it) and, in ``blas``, the BLAS library and its CPU kernel
    (another kernel may round differently: a note, not a refusal)."""
    import numba
    import scipy
    import scipy.linalg  # noqa: F401 - its BLAS too

    import accel_rt

    try:
        import threadpoolctl
    except ImportError:
        tpc, blas = None, "?"
    else:
        tpc = threadpoolctl.__version__ and "yes"
        blas = ", ".join(
            sorted(
                {
                    f"{i.get('internal_api')} {i.get('version')} {i.get('architecture')}"
                    for i in threadpoolctl.threadpool_info()
                    if i.get("user_api") == "blas"
                }
            )
        )
    return {
        "accel-rt": accel_rt.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "threadpoolctl": tpc,
        "blas": blas,
    }


def blas_threads() -> int | None:
    """This process's BLAS thread count (threadpoolctl; None without it). OpenBLAS sums
    in an order that depends on its thread count (the masked windows' Δα_H differs at
    1e-24 between 1 and 2 threads), and Dask's nannies start workers with
    OPENBLAS_NUM_THREADS=1: each task runs with the client's count instead."""
    try:
        import threadpoolctl
    except ImportError:
        return None
    n = [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]
    return max(n) if n else None


@contextlib.contextmanager
def open_cluster(spec: ClusterSpec, *, connect_timeout=CONNECT_TIMEOUT_S, quiet=True, log=None):
    """A ``distributed.Client`` on the cluster of ``spec`` (a LocalCluster started and
    closed around it for ``local``). Refuses with one sentence (ValueError): no scheduler
    answering within ``connect_timeout`` s, no worker within ``WORKER_TIMEOUT_S`` s, a
    worker that cannot import accel-rt or runs other versions of it or of numpy, scipy,
    numba or without threadpoolctl (results would differ); ``log`` gets a note for a
    worker whose BLAS kernel is another (its last bits may differ)."""
    import logging

    distributed = require_distributed()
    cluster = None
    try:
        if spec.local:
            try:
                cluster = distributed.LocalCluster(
                    n_workers=spec.workers,
                    threads_per_worker=1,  # the estimator's loops hold the GIL: processes
                    processes=True,
                    dashboard_address=":0",  # None would still serve HTTP on 8787
                    silence_logs=logging.ERROR if quiet else logging.WARNING,
                )
            except (RuntimeError, OSError) as exc:
                raise ValueError(
                    f"--cluster {spec}: the local Dask cluster did not start ({_short(exc)})"
                ) from None
            address = cluster.scheduler_address
        else:
            address = spec.address
        try:
            client = distributed.Client(address, timeout=connect_timeout)
        except (OSError, TimeoutError) as exc:
            raise ValueError(
                f"--cluster {address}: no Dask scheduler answers there within "
                f"{connect_timeout:g} s ({_short(exc)}); start one with `dask scheduler` "
                "or use --cluster local"
            ) from None
        try:
            try:
                client.wait_for_workers(1, timeout=WORKER_TIMEOUT_S)
            except (TimeoutError, OSError):
                raise ValueError(
                    f"--cluster {address}: the scheduler has no worker (none joined within "
                    f"{WORKER_TIMEOUT_S:g} s); start some with `dask worker {address}`"
                ) from None
            _check_workers(client, address, log)
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _check_workers(client, address: str, log) -> None:
    here = worker_versions()
    there = client.run(worker_versions, on_error="return")
    for worker, v in sorted(there.items()):
        if isinstance(v, BaseException):
            raise ValueError(
                f"--cluster {address}: worker {worker} cannot run accel-rt "
                f"({_short(v)}); install it there: pip install 'accel-rt[cluster]'"
            )
        diff = [
            f"{k} {v.get(k) or 'missing'} (here {here[k]})"
            for k in here
            if k != "blas" and v.get(k) != here[k]
        ]
        if diff:
            raise ValueError(
                f"--cluster {address}: worker {worker} runs {', '.join(diff)}: its "
                "results would not be this machine's; install the same versions "
                "(pip install 'accel-rt[cluster]')"
            )
        if v.get("blas") != here["blas"] and log is not None:
            log(
                f"note: worker {worker} computes with {v.get('blas')} (here "
                f"{here['blas']}): its estimates may differ from this machine's in the "
                "last bits"
            )


def _short(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


# -- the task ----------------------------------------------------------------------------


class TaskFailed(str):
    """The error of a recording whose task the cluster could not complete (its worker
    died more often than the scheduler allows, or an unexpected exception after the
    retries): not a verdict on the input."""


@contextlib.contextmanager
def _task_env(memory_budget, blas):
    """A task's environment: the client's ``--memory-budget`` (MB) and BLAS threads."""
    saved = os.environ.get(_MEMORY_ENV)
    if memory_budget is not None:
        os.environ[_MEMORY_ENV] = str(memory_budget)
    limits = contextlib.nullcontext()
    if blas is not None:
        from threadpoolctl import threadpool_limits

        limits = threadpool_limits(blas, user_api="blas")
    try:
        with limits:
            yield
    finally:
        if memory_budget is not None:
            if saved is None:
                os.environ.pop(_MEMORY_ENV, None)
            else:
                os.environ[_MEMORY_ENV] = saved


def replay_task(
    path: str, opt: ReplayOptions, writer=None, memory_budget=None, blas: int | None = None
):
    """One recording on a worker: ``(path, result, writer's return or error, nothing)``
    as :func:`accel_rt.replay.replay_files` gives it. The outputs are written here; the
    result sent back keeps the summary only (columns and frames dropped) when a writer
    wrote them. ``memory_budget`` (MB) is the client's ``--memory-budget``, ``blas`` its
    BLAS thread count (:func:`blas_threads`)."""
    with _task_env(memory_budget, blas):
        try:
            res = replay_file(path, opt)
            # an output that cannot be written is this recording's sentence: the
            # other recordings go on
            extra = writer(res) if writer is not None else None
        except (ValueError, OSError) as exc:  # ReplayInputError, NothingUsable, config
            return path, None, str(exc), isinstance(exc, NothingUsable)
    if writer is not None:
        res.columns = {}
        res.outputs = []
    return path, res, extra, False


def piece_task(spec, opt: ReplayOptions, memory_budget=None, blas: int | None = None) -> dict:
    """One piece of a capture cut in time (``accel_rt.replay.split.replay_piece``) on a
    worker, with the client's memory budget and BLAS threads."""
    from .split import replay_piece

    with _task_env(memory_budget, blas):
        return replay_piece(spec, opt)


def cluster_runner(client, retries: int = RETRIES):
    """``accel_rt.replay.split.replay_split``'s ``run`` on a Dask cluster: one task per
    piece, the results in order (a worker that dies: the scheduler re-runs its piece)."""
    budget = os.environ.get(_MEMORY_ENV)
    blas = blas_threads()

    def run(specs, opt):
        futs = [
            client.submit(
                piece_task,
                s,
                opt,
                budget,
                blas,
                key=f"accel-rt-piece-{s.number}-{os.urandom(4).hex()}",
                retries=retries,
                pure=False,
            )
            for s in specs
        ]
        try:
            return client.gather(futs)
        finally:
            for f in futs:
                f.release()

    return run


def worker_count(client) -> int:
    """Threads over the cluster's workers (one task each at a time)."""
    info = client.scheduler_info().get("workers", {})
    return sum(int(w.get("nthreads", 1)) for w in info.values()) or len(info)


def _size(path: str) -> int:
    try:
        return os.path.getsize(path)
    except OSError:
        return 0


def replay_on_cluster(
    paths,
    opt: ReplayOptions | None,
    client,
    *,
    writer=None,
    progress: bool | None = None,
    retries: int = RETRIES,
    split="auto",
    log=None,
) -> list:
    """Replay each recording as one task on ``client``'s cluster; the list
    :func:`accel_rt.replay.replay_files` returns, in the order given. Paths must be
    absolute (or valid in every worker's working directory). Larger recordings are
    scheduled first (the fleet ends sooner). A task the cluster loses gives a
    :class:`TaskFailed` error for that recording; the others complete. ``progress``: a
    bar over the recordings (None: on a TTY). ``split`` (``accel_rt.replay.split.
    parse_split``): ``auto`` cuts a long capture in pieces replayed in parallel when the
    cluster has more workers than recordings, N cuts every capture in N, ``off`` never
    (docs/FLEET.md "One long recording")."""
    from distributed import as_completed

    from .split import may_split, replay_split_result, split_pieces

    opt = opt or ReplayOptions()
    paths = [str(p) for p in paths]
    budget = os.environ.get(_MEMORY_ENV)
    blas = blas_threads()
    futures = {}
    out: list = [None] * len(paths)
    pieces, min_bytes = split_pieces(split, worker_count(client), len(paths))
    if pieces >= 2:
        run = cluster_runner(client, retries)
        for i, p in enumerate(paths):
            if not may_split(p, min_bytes):
                continue
            try:
                out[i] = replay_split_result(p, opt, run, pieces, min_bytes, writer, log)
            except Exception as exc:  # noqa: BLE001 - a piece the cluster lost
                out[i] = (p, None, _task_failed(p, exc), False)
    for i, p in enumerate(paths):
        if out[i] is not None:
            continue
        fut = client.submit(
            replay_task,
            p,
            opt,
            writer,
            budget,
            blas,
            key=f"accel-rt-replay-{i}-{os.urandom(4).hex()}",
            retries=retries,
            pure=False,
            priority=_size(p),  # the largest first: the last task to start is short
        )
        futures[fut] = i
    bar = _bar(len(futures), progress)
    samples = 0
    try:
        for fut in as_completed(list(futures)):
            i = futures[fut]
            try:
                out[i] = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker, a bug: that recording
                out[i] = (paths[i], None, _task_failed(paths[i], exc), False)
            if bar is not None:
                res = out[i][1]
                if res is not None:
                    samples += res.summary["pipeline"]["samples_in"]
                    bar.set_postfix_str(f"{samples:,} samples", refresh=False)
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        for fut in futures:
            fut.release()
    return out


def _task_failed(path: str, exc: BaseException) -> TaskFailed:
    return TaskFailed(
        f"{Path(path).name}: the cluster could not replay it ({type(exc).__name__}: {_short(exc)})"
    )


def _bar(total: int, show: bool | None):
    if show is False or total <= 1:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc="fleet replay",
        unit=" recording",
        leave=False,
        disable=None if show is None else False,
        dynamic_ncols=True,
    )


# -- fleet outputs -----------------------------------------------------------------------

#: the fleet summary's columns, in order (one row per recording)
FLEET_COLUMNS = (
    "recording",
    "status",
    "sensor",
    "kind",
    "pieces",
    "frames_read",
    "frames_used",
    "samples",
    "samples_invalid",
    "gaps",
    "samples_lost",
    "resets",
    "restarts",
    "estimates",
    "tracking",
    "gap_degraded",
    "fault",
    "duration_s",
    "acceleration_mean",
    "acceleration_std",
    "sigma_median",
    "amplitude_median",
    "mismatch_rate",
    "adev_tau0_s",
    *(f"adev_{m}tau0" for m in ADEV_FACTORS),
    "defects",
    "error",
)
_NULL_PARTITION = "__HIVE_DEFAULT_PARTITION__"  # pyarrow's hive null


def _nan() -> float:
    return math.nan


def fleet_row(res, recording: str) -> dict:
    """The fleet summary row of one replayed recording (computed from its estimates)."""
    s = res.summary
    p = s["pipeline"]
    a = s.get("acceleration", {})
    f = s.get("flags", {})
    row = dict(
        recording=recording,
        status="defects" if s.get("defects") else "ok",
        sensor=sensor_of(res),
        kind=s["kind"],
        pieces=len(s.get("pieces", ())) or 1,
        frames_read=s["frames_read"],
        frames_used=s["frames_used"],
        samples=p["samples_in"],
        samples_invalid=p["samples_invalid"],
        gaps=s["gaps"],
        samples_lost=s["samples_lost"],
        resets=s["resets"],
        restarts=s["restarts"],
        estimates=s["estimates"],
        tracking=f.get("tracking", 0),
        gap_degraded=f.get("gap_degraded", 0),
        fault=f.get("fault", 0),
        duration_s=s.get("timing", {}).get("duration_s", _nan()),
        acceleration_mean=a.get("mean", _nan()),
        acceleration_std=a.get("std", _nan()),
        sigma_median=a.get("sigma_median", _nan()),
        amplitude_median=a.get("amplitude_median", _nan()),
        defects=len(s.get("defects", ())),
        error="",
    )
    row.update(_adev_columns(res, s.get("window")))
    # the fraction of estimates flagged MODEL_MISMATCH (χ² beyond the model's law)
    mism = f.get("mismatch", 0)
    row["mismatch_rate"] = mism / s["estimates"] if s.get("estimates") else _nan()
    return row


def failed_row(recording: str, error: str, nothing: bool) -> dict:
    """The row of a recording that gave no result (its sentence in ``error``)."""
    row = {k: None for k in FLEET_COLUMNS}
    row.update(
        recording=recording,
        status="nothing usable" if nothing else "failed",
        error=str(error),
    )
    return row


def sensor_of(res) -> int | None:
    """The sensor's serial number (its DeviceInfo), None when the input has none (DBC)."""
    info = res.summary.get("device_info")
    return None if info is None else int(info["serial"])


def _adev_columns(res, window) -> dict:
    """Allan deviation of the acceleration over independent estimates
    (``accel_rt.plots.independent_adev``) at τ = m·τ0 for m in ADEV_FACTORS: log-log
    interpolated between the curve's points (exact at m = 1), NaN beyond the curve."""
    from ..plots import independent_adev

    out = {"adev_tau0_s": _nan(), **{f"adev_{m}tau0": _nan() for m in ADEV_FACTORS}}
    c = res.columns
    if "sample_index" not in c or len(c["sample_index"]) == 0:
        return out
    curve = independent_adev(c["sample_index"], c["acceleration"], res.delta0, window)
    if curve is None or not curve.independent:
        return out
    out["adev_tau0_s"] = float(curve.spacing)
    lt, la = np.log(curve.tau), np.log(curve.adev)
    for m in ADEV_FACTORS:
        t = math.log(m * curve.spacing)
        if lt[0] - 1e-12 <= t <= lt[-1] + 1e-12 and np.all(curve.adev > 0):
            out[f"adev_{m}tau0"] = float(np.exp(np.interp(t, lt, la)))
    return out


class FleetOutputs:
    """The fleet part of a worker's writing, to ``root``: the estimates as
    ``root/estimates/sensor=S/recording=R/part-0.parquet`` (a hive-partitioned Parquet
    dataset, ``pyarrow.dataset.dataset(root/'estimates', partitioning='hive')``; S the
    DeviceInfo serial, ``__HIVE_DEFAULT_PARTITION__`` without one; R the recording's path
    relative to the inputs' common folder, percent-encoded), the same bytes as
    ``--parquet``; returns the recording's :func:`fleet_row`. ``names``: {input path:
    recording name}."""

    def __init__(self, root, names: dict) -> None:
        self.root = str(root)
        self.names = dict(names)

    def part_path(self, recording: str, sensor) -> Path:
        s = _NULL_PARTITION if sensor is None else str(sensor)
        return (
            Path(self.root)
            / "estimates"
            / f"sensor={s}"
            / f"recording={quote(recording, safe='')}"
            / "part-0.parquet"
        )

    def clear(self) -> None:
        """Remove this run's recordings from an existing dataset (their sensor may have
        changed since): before any task starts."""
        est = Path(self.root) / "estimates"
        if not est.is_dir():
            return
        for name in self.names.values():
            for d in est.glob(f"sensor=*/recording={quote(name, safe='')}"):
                shutil.rmtree(d, ignore_errors=True)

    def __call__(self, res) -> dict:
        from .report import write_parquet

        name = self.names.get(res.path, Path(res.path).name)
        target = self.part_path(name, sensor_of(res))
        target.parent.mkdir(parents=True, exist_ok=True)
        write_parquet(res, target)
        return fleet_row(res, name)


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return str(v)


def write_fleet_summary(rows: list, directory) -> tuple[Path, Path]:
    """``fleet_summary.csv`` and ``fleet_summary.json`` in ``directory``: one row per
    recording (FLEET_COLUMNS), floats as
    their shortest round-trip text, a missing value empty (CSV) or null (JSON)."""
    import csv
    import io
    import json

    cols = list(FLEET_COLUMNS)
    d = Path(directory)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(k)) for k in cols])
    csv_path, json_path = d / "fleet_summary.csv", d / "fleet_summary.json"

    from .report import json_plain as clean

    try:
        csv_path.write_text(buf.getvalue(), encoding="utf-8")
        json_path.write_text(
            json.dumps([{k: clean(r.get(k)) for k in cols} for r in rows], indent=1) + "\n",
            encoding="utf-8",
        )
    except OSError as exc:
        raise ValueError(f"cannot write the fleet summary in {d}: {exc.strerror}") from None
    return csv_path, json_path
