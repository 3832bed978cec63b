"""Fleet replay on real Dask clusters (issue 17): a ``distributed.LocalCluster`` of worker
processes and a ``dask scheduler`` + ``dask worker`` pair started as subprocesses replay
a folder of captures and CAN logs; every output file is compared byte for byte with the
plain replay's (the summary JSON less its two wall-clock fields, which differ between two
plain runs too). One test kills a worker process mid-job; faults are one sentence.

The pair is started once for the module (in the background while the first tests run);
the LocalCluster once, by the one command that asks for ``--cluster local:2``."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")
pq = pytest.importorskip("pyarrow.parquet")

from accel_rt.cli import main  # noqa: E402
from accel_rt.drivers import SerialCapture  # noqa: E402
from accel_rt.replay import ReplayOptions, replay_file, synth, write_parquet  # noqa: E402
from accel_rt.replay.fleet import (  # noqa: E402
    FLEET_COLUMNS,
    FleetOutputs,
    TaskFailed,
    cluster_spec,
    fleet_row,
    replay_on_cluster,
)
from firmware_protocol import encode_serial  # noqa: E402

HERE = Path(__file__).resolve().parent
REALWORLD = HERE.parents[1] / "shared" / "realworld" / "can-logs"
CFG = "[estimator]\nwindow = 200\nmax_gap = 20\n"
#: the summary's wall-clock fields: two plain replays differ there too
CLOCK = ("elapsed_s", "samples_per_s")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Pair:
    """``dask scheduler`` and ``dask worker --nworkers 2`` as subprocesses (own process
    groups, so that cleanup ends the nannies' worker processes too)."""

    def __init__(self, tmp: Path) -> None:
        self.address = f"tcp://127.0.0.1:{_free_port()}"
        port = self.address.rsplit(":", 1)[1]
        self.log = open(tmp / "dask.log", "wb")  # noqa: SIM115
        # the scheduler and workers import this module too (the functions sent to them)
        path = os.pathsep.join(filter(None, [str(HERE), os.environ.get("PYTHONPATH")]))
        common = dict(
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env={**os.environ, "PYTHONPATH": path},
        )
        self.procs = [
            subprocess.Popen(
                [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1"]
                + ["--port", port, "--no-dashboard"],
                **common,
            )
        ]
        self.procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", self.address, "--host", "127.0.0.1"]
                + ["--nworkers", "2", "--nthreads", "1", "--no-dashboard"]
                + ["--death-timeout", "60"],  # orphans end themselves
                cwd=tmp,  # another working directory than the client's
                **common,
            )
        )
        self.ready = False

    def client(self, workers: int = 2):
        deadline = time.monotonic() + 60
        while True:
            try:
                c = distributed.Client(self.address, timeout=5)
                break
            except OSError:
                if time.monotonic() > deadline or any(p.poll() is not None for p in self.procs):
                    raise
                time.sleep(0.2)
        c.wait_for_workers(workers, timeout=60)
        self.ready = True
        return c

    def close(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        for p in reversed(self.procs):
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
        self.log.close()


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    p = _Pair(tmp_path_factory.mktemp("dask"))
    try:
        yield p
    finally:
        p.close()


def _units(n, seed, per_frame=10):
    counts, dt = synth.angles(n, seed=seed)
    return synth.frames(counts, dt, per_frame)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """A folder of recordings: two captures (one with a lost frame), a capture rotated
    into pieces (one recording), a CAN log, a real foreign log (nothing usable) and a
    file that is no capture (refused)."""
    d = tmp_path_factory.mktemp("fleet")
    (d / "cfg.toml").write_text(CFG)
    rec = d / "recs"
    rec.mkdir()
    synth.write_serial_capture(rec / "a.artcap", _units(3000, 1))
    units = _units(2600, 2)
    del units[50]  # a lost frame: a gap
    synth.write_serial_capture(rec / "b.artcap", units)
    cap = SerialCapture(rec / "c.artcap", 8000)
    for t, fr in _units(4000, 3):
        cap.put(t, b"".join(encode_serial(f) for f in fr))
    cap.close()
    assert len(cap.files) >= 3
    synth.write_can_capture(rec / "d.blf", _units(2500, 4, per_frame=1))
    if (REALWORLD / "issue_1256.asc").is_file():  # a Vector log of other ids
        shutil.copy(REALWORLD / "issue_1256.asc", rec)
    else:  # this checkout has no ../shared: a log of other ids written here
        import can

        with can.Logger(str(rec / "issue_1256.asc")) as log:
            for k in range(50):
                log.on_message_received(
                    can.Message(timestamp=k * 0.01, arbitration_id=0x64, data=bytes(4))
                )
    (rec / "junk.artcap").write_bytes(b"no capture at all")
    (d / "long").mkdir()  # long enough, read by read, to be killed mid-job
    synth.write_serial_capture(d / "long" / "l.artcap", _units(20000, 5))
    return d


def _argv(d: Path, out: Path, *extra) -> list:
    out.mkdir()
    return [
        "replay",
        str(d / "recs"),
        "--config",
        str(d / "cfg.toml"),
        "--csv",
        str(out),
        "--parquet",
        str(out),
        "--summary-json",
        str(out),
        "--can-log",
        str(out / "{name}.blf"),
        "--fleet",
        str(out / "fleet"),
        *extra,
    ]


def _tree(root: Path) -> dict:
    """{relative path: bytes} of every file (summary JSON less its clock fields)."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            b = p.read_bytes()
            if p.name.endswith(".summary.json"):
                s = json.loads(b)
                for k in CLOCK:
                    s.pop(k)
                b = json.dumps(s).encode()
            out[p.relative_to(root).as_posix()] = b
    return out


@pytest.fixture(scope="module")
def plain(recordings, tmp_path_factory, pair):  # the pair starts meanwhile
    out = tmp_path_factory.mktemp("plain") / "out"
    status = main(_argv(recordings, out))
    return out, status


def _same_as_plain(plain, out, status):
    ref, ref_status = plain
    assert status == ref_status == 2  # junk.artcap is refused; the others complete
    a, b = _tree(ref), _tree(out)
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k] == b[k], k
    # every recording but the two failed ones wrote its outputs
    for name in ("a.artcap", "b.artcap", "c.artcap", "d.blf"):
        assert f"{name}.csv" in a and f"{name}.parquet" in a and f"{name}.blf" in a
    assert not any(k.startswith(("junk", "issue_1256")) for k in a)


def test_cluster_addresses_are_checked():
    assert cluster_spec("local:3").workers == 3 and cluster_spec("local:3").local
    assert cluster_spec("local").workers == (os.cpu_count() or 1)
    assert cluster_spec("10.0.0.5:8786").address == "tcp://10.0.0.5:8786"
    assert cluster_spec("tcp://h:1").address == "tcp://h:1"
    for bad in ("local:0", "local:x", "tcp://host", "host:99999", ""):
        with pytest.raises(ValueError, match="--cluster"):
            cluster_spec(bad)


def test_local_cluster_writes_the_plain_replays_bytes(recordings, plain, tmp_path, capsys):
    out = tmp_path / "out"
    status = main(_argv(recordings, out, "--cluster", "local:2"))
    err = capsys.readouterr().err
    _same_as_plain(plain, out, status)
    assert "junk.artcap: not an accel-rt serial capture" in err
    assert "in issue_1256.asc" in err


def test_scheduler_and_worker_pair_writes_the_plain_replays_bytes(
    recordings, plain, pair, tmp_path, monkeypatch, capsys
):
    pair.client().close()  # both workers up
    monkeypatch.chdir(recordings)  # relative paths: the workers run in another directory
    out = tmp_path / "out"
    argv = [a.replace(str(recordings) + "/", "") for a in _argv(recordings, out)]
    status = main([*argv, "--cluster", pair.address, "--progress"])
    _same_as_plain(plain, out, status)
    assert "fleet replay" in capsys.readouterr().err  # the bar over the recordings


def test_fleet_outputs(plain):
    ref, _ = plain
    fleet = ref / "fleet"
    rows = json.loads((fleet / "fleet_summary.json").read_text())
    assert [r["recording"] for r in rows] == [
        "a.artcap",
        "b.artcap",
        "c.artcap",
        "d.blf",
        "issue_1256.asc",
        "junk.artcap",
    ]
    csv_lines = (fleet / "fleet_summary.csv").read_text().splitlines()
    assert csv_lines[0].split(",") == list(FLEET_COLUMNS) and len(csv_lines) == 7
    by = {r["recording"]: r for r in rows}
    assert by["b.artcap"]["gaps"] == 1 and by["a.artcap"]["gaps"] == 0
    assert by["c.artcap"]["pieces"] >= 3 and by["c.artcap"]["samples"] == 4000
    assert by["issue_1256.asc"]["status"] == "nothing usable"
    assert by["junk.artcap"]["status"] == "failed" and "bad header" in by["junk.artcap"]["error"]
    for name in ("a.artcap", "b.artcap", "c.artcap", "d.blf"):
        s = json.loads((ref / f"{name}.summary.json").read_text())
        r = by[name]
        assert r["status"] == "ok" and r["sensor"] == 1
        assert (r["frames_read"], r["samples"], r["estimates"], r["restarts"]) == (
            s["frames_read"],
            s["pipeline"]["samples_in"],
            s["estimates"],
            s["restarts"],
        )
        assert r["acceleration_mean"] == s["acceleration"]["mean"]
        part = fleet / "estimates" / "sensor=1" / f"recording={name}" / "part-0.parquet"
        assert part.read_bytes() == (ref / f"{name}.parquet").read_bytes()
    # long enough for independent estimates (K = 200, hop 1: 16 × 200 samples)
    assert by["c.artcap"]["adev_1tau0"] > 0 and by["c.artcap"]["adev_tau0_s"] == 0.2
    # the dataset reads as one table with its partition columns
    import pyarrow.dataset as ds

    t = ds.dataset(fleet / "estimates", partitioning="hive").to_table()
    ok = ("a.artcap", "b.artcap", "c.artcap", "d.blf")
    assert set(t.column("recording").to_pylist()) == set(ok)
    assert t.num_rows == sum(by[n]["estimates"] for n in ok)


def test_an_unreachable_scheduler_is_one_sentence_within_10_s(recordings, capsys):
    t0 = time.monotonic()
    status = main(
        [
            "replay",
            str(recordings / "recs" / "a.artcap"),
            "--config",
            str(recordings / "cfg.toml"),
            "--cluster",
            f"tcp://127.0.0.1:{_free_port()}",
        ]
    )
    took = time.monotonic() - t0
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and took < 10, (status, took)
    assert len(err) == 1 and "no Dask scheduler answers there within 5 s" in err[0], err


def _executing(dask_worker):
    return os.getpid(), dask_worker.state.executing_count


def test_a_worker_killed_mid_job_is_retried_and_the_result_is_complete(recordings, pair, tmp_path):
    """Two recordings replayed read by read (``exact``: about 2 s of CPU for the long
    one); the worker process executing one of them is SIGKILLed; the scheduler re-runs
    the task on another worker and every output is the plain replay's."""
    client = pair.client()
    try:
        paths = [str(recordings / "long" / "l.artcap"), str(recordings / "recs" / "a.artcap")]
        opt = ReplayOptions(config=str(recordings / "cfg.toml"), exact=True)
        names = {p: Path(p).name for p in paths}
        outputs = FleetOutputs(tmp_path / "fleet", names)
        box = {}
        job = threading.Thread(
            target=lambda: box.update(r=replay_on_cluster(paths, opt, client, writer=outputs))
        )
        job.start()
        killed = None
        deadline = time.monotonic() + 60
        while killed is None and job.is_alive() and time.monotonic() < deadline:
            for addr, (pid, n) in client.run(_executing).items():
                if n:
                    os.kill(pid, signal.SIGKILL)
                    killed = addr
                    break
            time.sleep(0.05)
        job.join(120)
        assert killed is not None, "no task was seen executing"
        assert killed not in client.scheduler_info()["workers"]
        results = box["r"]
        for p, (path, res, row, nothing) in zip(paths, results, strict=True):
            assert path == p and res is not None and not nothing, row
            ref = replay_file(p, opt)
            assert row == fleet_row(ref, names[p]) or _nan_equal(row, fleet_row(ref, names[p]))
            want = tmp_path / "ref.parquet"
            write_parquet(ref, want)
            got = outputs.part_path(names[p], 1)
            assert got.read_bytes() == want.read_bytes(), p
    finally:
        client.close()


def test_one_long_capture_cut_on_the_pair_with_a_worker_killed(pair, tmp_path):
    """One serial capture cut in 4 pieces (docs/FLEET.md "One long recording") on the
    ``dask scheduler`` + ``dask worker`` pair; a worker process is SIGKILLed while it
    replays a piece: the scheduler re-runs that piece, and the stitched result is the plain
    replay's bit for bit (columns, Output frames, summary but its wall clock)."""
    from accel_rt.replay.fleet import cluster_runner
    from accel_rt.replay.split import replay_split

    (tmp_path / "cfg.toml").write_text("[estimator]\nwindow = 256\nmax_gap = 20\n")
    counts, dt = synth.angles(120_000, seed=4)
    cap = tmp_path / "long.artcap"
    synth.write_serial_capture(cap, synth.frames(counts, dt, 10), split=33)
    opt = ReplayOptions(config=str(tmp_path / "cfg.toml"), keep_outputs=True)
    client = pair.client()
    try:
        box = {}
        job = threading.Thread(
            target=lambda: box.update(r=replay_split(str(cap), opt, cluster_runner(client), 4))
        )
        job.start()
        killed = None
        deadline = time.monotonic() + 60
        while killed is None and job.is_alive() and time.monotonic() < deadline:
            for addr, (pid, n) in client.run(_executing).items():
                if n:
                    os.kill(pid, signal.SIGKILL)
                    killed = addr
                    break
            time.sleep(0.02)
        job.join(180)
        res, info = box["r"]
        assert res is not None, info
        assert info["pieces"] >= 3 and info["merged"] == 0, info
        ref = replay_file(cap, opt)
        for k in ref.columns:
            assert np.array_equal(
                np.asarray(ref.columns[k]), np.asarray(res.columns[k]), equal_nan=True
            ), k
        assert res.outputs == ref.outputs
        a = {k: v for k, v in ref.summary.items() if k not in CLOCK}
        b = {k: v for k, v in res.summary.items() if k not in CLOCK}
        assert json.dumps(a) == json.dumps(b)
        if killed is not None:  # (a piece may finish between two polls)
            assert killed not in client.scheduler_info()["workers"]
    finally:
        client.close()


def _nan_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        a[k] == b[k] or (isinstance(a[k], float) and np.isnan(a[k]) and np.isnan(b[k])) for k in a
    )


def test_a_task_the_cluster_cannot_run_is_that_recordings_failure(recordings, pair):
    """An unexpected exception in a task (here: a writer that raises) is retried, then
    reported for that recording alone; the other recording completes."""
    client = pair.client(workers=1)  # the killed one may still be restarting
    try:
        paths = [str(recordings / "recs" / n) for n in ("a.artcap", "b.artcap")]
        res = replay_on_cluster(
            paths,
            ReplayOptions(config=str(recordings / "cfg.toml")),
            client,
            writer=_FailOn("a.artcap"),
            retries=1,
        )
        (_, r0, e0, _), (_, r1, e1, _) = res
        assert r0 is None and isinstance(e0, TaskFailed) and "a.artcap" in e0
        assert "RuntimeError: writer failed" in e0, e0
        assert r1 is not None and e1 == "ok", e1
    finally:
        client.close()


class _FailOn:
    """A writer that raises for one recording."""

    def __init__(self, name):
        self.name = name

    def __call__(self, res):
        if Path(res.path).name == self.name:
            raise RuntimeError("writer failed")
        return "ok"


def test_the_command_line_imports_distributed_only_for_cluster():
    code = (
        "from accel_rt.cli import build_parser; import sys\n"
        "build_parser(['replay']).parse_args(['replay', 'x'])\n"
        "import accel_rt.commands.replay\n"
        "assert 'distributed' not in sys.modules and 'dask' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, env=os.environ)


class _FakeClient:
    """``Client.run`` answering for two workers (no cluster needed)."""

    def __init__(self, answers):
        self.answers = answers

    def run(self, fn, on_error="raise"):
        return self.answers


def test_workers_of_other_versions_are_refused_and_another_blas_is_a_note():
    from accel_rt.replay import fleet

    here = fleet.worker_versions()
    notes = []
    fleet._check_workers(
        _FakeClient({"tcp://a:1": here, "tcp://b:1": {**here, "blas": "openblas x Haswell"}}),
        "tcp://s:1",
        notes.append,
    )
    assert len(notes) == 1 and "tcp://b:1" in notes[0] and "Haswell" in notes[0]
    with pytest.raises(ValueError, match=r"worker tcp://b:1 runs numpy 1\.0 \(here "):
        fleet._check_workers(
            _FakeClient({"tcp://a:1": here, "tcp://b:1": {**here, "numpy": "1.0"}}),
            "tcp://s:1",
            None,
        )
    with pytest.raises(ValueError, match="cannot run accel-rt .*No module named 'accel_rt'"):
        fleet._check_workers(
            _FakeClient({"tcp://b:1": ModuleNotFoundError("No module named 'accel_rt'")}),
            "tcp://s:1",
            None,
        )
