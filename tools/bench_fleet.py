"""Fleet replay throughput: the same recordings on a Dask LocalCluster of 1 and of 2 worker
processes, in one run (and the plain single-process replay for reference).

    python tools/bench_fleet.py [--recordings 8] [--samples 50000] [--format blf]
                                [--dir /tmp/accel-rt-bench-fleet] [--rounds 3]
                                [--long 2100000] [--skip-many]

Generates (once, cached in --dir) one recording of --samples samples of the emulator's
physics (default instrument: 1 kHz; ``blf``: one sample per classic-CAN message, as a
sensor on CAN records; ``artcap``: a serial capture, 256 samples per frame) and copies it
under --recordings names. Each configuration replays all of them with the fleet outputs
(``FleetOutputs``: the Parquet part + the summary row, written by the workers) and prints
wall time, recordings/s and samples/s; the clusters' start and the workers' first import
of the compiled kernels (a warm-up task per worker) are timed apart, not in the figures.
Both clusters stay open and their rounds alternate (--rounds), the median ratio of the
rounds is the figure: this machine is shared and its load drifts within minutes (the load
average is printed before and after).

``--long N`` (0: skip) then replays ONE serial capture of N samples (256 per frame) whole
on the 1-worker cluster and cut in two (``--split 2``, ``accel_rt.replay.split``) on the
2-worker one, rounds alternating likewise; the default N = 2 100 000 is just over two
multiples of L = lcm(C, ⌊K/2⌋, hop) = 1 024 000 samples of the default instrument (the
cuts' grid), so the two pieces are of about equal length.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from accel_rt.replay import ReplayOptions, replay_files, synth  # noqa: E402
from accel_rt.replay.fleet import (  # noqa: E402
    FleetOutputs,
    blas_threads,
    cluster_spec,
    open_cluster,
    replay_on_cluster,
    replay_task,
)


def generate(d: Path, n: int, fmt: str, copies: int) -> list[Path]:
    d.mkdir(parents=True, exist_ok=True)
    first = d / f"rec_{n}_00.{fmt}"
    if not first.exists():
        t = time.perf_counter()
        counts, dt = synth.angles(n, seed=7)
        if fmt == "artcap":
            synth.write_serial_capture(first, synth.frames(counts, dt, 256))
        else:
            synth.write_can_capture(first, synth.frames(counts, dt, 1, mask=0xFFFF))
        print(f"wrote {first} in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    paths = [first]
    for k in range(1, copies):
        p = d / f"rec_{n}_{k:02d}.{fmt}"
        if not p.exists():
            shutil.copyfile(first, p)
        paths.append(p)
    return paths


def _warm(path: str, blas) -> None:
    """A worker's first replay: numba's cached kernels loaded, the estimator built (as
    every task builds it: with the client's BLAS threads, else its rounding differs)."""
    replay_task(path, ReplayOptions(), None, None, blas)


def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _run(client, paths, opt, out: Path, names) -> float:
    t = time.perf_counter()
    res = replay_on_cluster(paths, opt, client, writer=FleetOutputs(out, names), progress=False)
    wall = time.perf_counter() - t
    assert all(r is not None for _, r, *_ in res), res
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recordings", type=int, default=8)
    ap.add_argument("--samples", type=int, default=50_000)
    ap.add_argument("--format", default="blf", choices=("blf", "artcap", "asc"))
    ap.add_argument("--dir", default="/tmp/accel-rt-bench-fleet")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--long", type=int, default=2_100_000, help="samples of the long capture")
    ap.add_argument("--skip-many", action="store_true", help="only the long capture")
    args = ap.parse_args()
    d = Path(args.dir)
    out = Path(tempfile.mkdtemp(prefix="bench-fleet-"))
    try:
        with contextlib.ExitStack() as stack:
            clients = {}
            small = str(generate(d / "warm", 3000, "artcap", 1)[0])
            _warm(small, None)
            for n in (1, 2):  # both clusters open; their rounds alternate (the load drifts)
                t0 = time.perf_counter()
                c = clients[n] = stack.enter_context(open_cluster(cluster_spec(f"local:{n}")))
                up = time.perf_counter() - t0
                t1 = time.perf_counter()
                c.gather(
                    [
                        c.submit(_warm, small, blas_threads(), pure=False, workers=[w])
                        for w in c.scheduler_info()["workers"]
                    ]
                )
                print(
                    f"cluster of {n}: started in {up:.1f} s, workers warmed up in "
                    f"{time.perf_counter() - t1:.1f} s"
                )
            if not args.skip_many:
                _many(args, d, out, clients)
            if args.long:
                _long(args, d, out, clients)
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _many(args, d: Path, out: Path, clients) -> None:
    paths = [str(p) for p in generate(d, args.samples, args.format, args.recordings)]
    total = args.samples * len(paths)
    print(f"{len(paths)} recordings × {args.samples} samples ({args.format}); {_load()}")
    opt = ReplayOptions()
    names = {p: Path(p).name for p in paths}
    t = time.perf_counter()
    res = replay_files(paths, opt, jobs=1, writer=FleetOutputs(out / "plain", names))
    plain = time.perf_counter() - t
    assert all(r is not None for _, r, *_ in res)
    print(
        f"plain, one process : {plain:6.2f} s  {len(paths) / plain:6.2f} recordings/s  "
        f"{total / plain / 1e6:6.3f} M samples/s"
    )
    ratios = []
    for r in range(args.rounds):
        walls = {n: _run(clients[n], paths, opt, out / f"w{n}", names) for n in (1, 2)}
        ratios.append(walls[1] / walls[2])
        print(
            f"round {r + 1}: "
            + "   ".join(
                f"{n} worker{'s' if n > 1 else ' '} {w:6.2f} s "
                f"({len(paths) / w:5.2f} recordings/s, {total / w / 1e6:6.3f} M samples/s)"
                for n, w in walls.items()
            )
            + f"   ×{ratios[-1]:.2f}"
        )
    print(f"2 workers vs 1: ×{statistics.median(ratios):.2f} (median of {len(ratios)} rounds)")
    for n in (1, 2):  # the datasets of every configuration hold the same bytes
        for name in names.values():
            part = f"estimates/sensor=1/recording={name}/part-0.parquet"
            a, b = (out / "plain" / part).read_bytes(), (out / f"w{n}" / part).read_bytes()
            assert a == b, name
    print(f"outputs identical in every configuration; {_load()}")


def _long(args, d: Path, out: Path, clients) -> None:
    p = d / f"long_{args.long}.artcap"
    if not p.exists():
        t = time.perf_counter()
        counts, dt = synth.angles(args.long, seed=9)
        synth.write_serial_capture(p, synth.frames(counts, dt, 256))
        print(f"wrote {p} in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    path = str(p)
    names = {path: p.name}
    opt = ReplayOptions()
    print(f"one capture of {args.long} samples ({p.stat().st_size / 1e6:.1f} MB); {_load()}")
    t = time.perf_counter()
    replay_files([path], opt, jobs=1, writer=FleetOutputs(out / "lplain", names))
    plain = time.perf_counter() - t
    print(f"plain, one process : {plain:6.2f} s  {args.long / plain / 1e6:6.3f} M samples/s")
    ratios = []
    for r in range(args.rounds):
        walls, info = {}, {}
        for n, split in ((1, "off"), (2, 2)):
            t = time.perf_counter()
            res = replay_on_cluster(
                [path],
                opt,
                clients[n],
                writer=FleetOutputs(out / f"l{n}", names),
                progress=False,
                split=split,
            )
            walls[n] = time.perf_counter() - t
            assert res[0][1] is not None, res
            info[n] = getattr(res[0][1], "split", None)
        ratios.append(walls[1] / walls[2])
        print(
            f"round {r + 1}: 1 worker, whole {walls[1]:6.2f} s   2 workers, cut "
            f"{info[2]} {walls[2]:6.2f} s   ×{ratios[-1]:.2f}"
        )
    print(
        f"cut in two on 2 workers vs whole on 1: ×{statistics.median(ratios):.2f} "
        f"(median of {len(ratios)} rounds)"
    )
    part = f"estimates/sensor=1/recording={p.name}/part-0.parquet"
    for n in (1, 2):
        assert (out / "lplain" / part).read_bytes() == (out / f"l{n}" / part).read_bytes()
    print(f"outputs identical (whole and cut); {_load()}")


if __name__ == "__main__":
    main()
