"""One long serial capture cut into pieces replayed in parallel and stitched, bit for bit.

    alignment(est, hop)            L = lcm(C, ⌊K/2⌋, hop): where the evaluator's blocks begin
    plan_split(path, opt, pieces)  the cuts (record ranges) of one capture, or why not
    replay_piece(spec, opt)        one piece (a plain function: a Dask task or a pool job)
    replay_split(path, opt, run, pieces)  plan, run the pieces, verify every cut, stitch

Where a window's floats come from (``accel_rt.estimation.evaluate``): window j (counted
from the last restart of the window) is computed from its chunk's prefix sums (chunks of
C windows, level x0 their first sample) and from the edge filters' blocks of B = ⌊K/2⌋
samples, both counted from the restart, and only every hop-th window is emitted. A
window whose chunk and blocks start at or after position O reads samples ≥ O only: a
piece whose sliding estimator starts its arithmetic at a position O ≡ 0 (mod L) after
the restart, with the samples from O on, gives the sequential floats bit for bit.

A piece owns the records ``own … end−1`` (its estimates are those its owned records
complete, its counters what they add) and starts reading at ``first`` < ``own`` (the
warm-up: the decoder resyncs, the index tracker, the gap run, the DeviceInfo are
learned; the recording's first DeviceInfo is carried in). Its sliding estimator is told
where it is: the position of its first sample since the window's restart, from the
sample index (``seed``: the index of the restart's first sample; positions are index
differences, masked gaps included), and it computes no window before the next multiple
of L. The planner puts each cut just after a guessed multiple of L (a binary search over
records decoding a few of them), so the warm-up is a few records plus K − 1 samples.

Nothing is trusted: at every cut the pipeline's state as the piece before left it (the
expected index, the run of missing samples, the DeviceInfo, the fault flags, the
window's position since its restart, the decoder's partial frame, the recent gaps) must
equal the state the piece after reached by its own warm-up, and the piece after must
have computed every window its owned records complete; a cut that fails (a restart the
guess did not know of, a warm-up too short) is re-run: its two pieces as one.
"""

from __future__ import annotations

import math
import mmap
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from firmware_protocol import DeviceInfo, OutputFlags, SampleBlock

from ..config import load_config
from ..stream import hop_and_max_gap
from ..stream.sliding import Estimates, SlidingEstimator
from . import engine as _e
from .capture_input import CapturePiece, SerialCaptureInput
from .decode import SerialBulkDecoder

__all__ = [
    "alignment",
    "PieceSpec",
    "SplitPlan",
    "plan_split",
    "replay_piece",
    "replay_split",
    "SPLIT_MIN_BYTES",
    "parse_split",
    "split_pieces",
    "replay_files_split",
    "replay_split_result",
    "run_local",
    "pool_runner",
]

#: ``--split auto`` cuts a capture of at least this many record bytes (~2 M samples)
SPLIT_MIN_BYTES = 1 << 23
_U32 = 0xFFFF_FFFF
_FAULT = int(OutputFlags.FAULT)
#: records decoded per probe of the planner's binary search
_PROBE = 4
#: records of warm-up before the record holding the aligned position
_WARM_RECORDS = 4


def alignment(est, hop: int) -> int:
    """L: a piece whose window arithmetic starts at a multiple of L samples after a
    restart gives the sequential floats bit for bit — lcm of the evaluator's chunk C,
    the edge blocks' B (white + AR(1) noise) and the hop; the hop alone for general
    noise (each window a direct sum)."""
    plan = est.chi2_plan if est.chi2_sliding else est.plan
    if not plan.sliding:
        return int(hop)
    L = math.lcm(int(plan.chunk), int(hop))
    if plan.edges:
        L = math.lcm(L, int(plan.B))
    return L


@dataclass
class PieceSpec:
    """One piece: records ``first … end−1`` of the capture ``path`` read, ``own … end−1``
    owned; ``seed`` the sample index of the window restart's first sample (None: the
    piece starts the recording); the index slice of its records (absolute byte offsets)
    and events (``before`` local to ``first``)."""

    number: int
    path: str
    first: int
    own: int
    end: int
    last: bool
    seed: int | None
    L: int
    offs: np.ndarray
    lens: np.ndarray
    times: np.ndarray
    skip: np.ndarray
    flush: np.ndarray
    events: list = field(default_factory=list)
    context: tuple | None = None  # (t, DeviceInfo) fed first


@dataclass
class SplitPlan:
    path: str
    specs: list
    L: int
    K: int
    records: int
    bytes: int
    skipped: dict
    defects: list
    records_skipped: int
    guess: int  # the planner's seed (the first sample index)
    base: dict  # everything to cut more pieces: the index arrays, the context


# -- the planner -------------------------------------------------------------------------


class _Probe:
    """First sample index of the frames decoded from a few records at r (a fresh decoder:
    it resyncs on its own), for the planner's binary search."""

    def __init__(self, data, pc) -> None:
        self.data, self.pc = data, pc
        self.n = len(pc.lens)
        self.cache: dict = {}

    def index(self, r: int):
        if r in self.cache:
            return self.cache[r]
        out = None
        hi = r
        while out is None and hi < self.n:
            hi = min(self.n, hi + _PROBE)
            stream, ends = self.pc.scan.data_stream(self.data, r, hi)
            for _rec, it in SerialBulkDecoder().decode(stream, ends):
                if type(it) is SampleBlock:
                    out = int(it.first_index)
                    break
            if hi - r > 64 * _PROBE:
                break
        self.cache[r] = out
        return out


def _first_info(data, pc, n: int):
    stream, ends = pc.scan.data_stream(data, 0, min(n, 64))
    for _rec, it in SerialBulkDecoder().decode(stream, ends):
        if type(it) is DeviceInfo:
            return it
    return None


def _back(K: int, hop: int) -> int:
    """Warm-up before the aligned position beyond the window: the duplicate window (the
    live ring's capacity, ``Pipeline.dup_window``) less K, so that the recent gaps a late
    block is judged against are seen by the piece too."""
    return max(2 * K, K + 4096, 2 * K + hop) - K


def plan_split(path, opt, pieces: int, *, min_bytes: int = 0):
    """``(SplitPlan, "")`` cutting the capture ``path`` into at most ``pieces`` pieces,
    or ``(None, why)``: not a single serial capture (python-can logs are read from their
    start: BLF containers, text lines and SQLite rows cannot be entered mid-way by
    python-can's readers), ``--exact``, too short for two pieces of L samples, or fewer
    record bytes than ``min_bytes``."""
    opt = opt or _e.ReplayOptions()
    path = Path(path)
    if pieces < 2:
        return None, "one piece asked"
    if opt.exact:
        return None, "--exact replays read by read through the live loop"
    cfg = load_config(opt.config)
    inp = _e.open_input(path, opt, cfg)
    if not isinstance(inp, SerialCaptureInput):
        return None, (
            f"a {inp.kind} log is read from its start (python-can's readers cannot "
            "enter a BLF, ASC or CSV log mid-way): one task"
        )
    if len(inp.paths) > 1:
        return None, "a rotated set is replayed as one task"
    pcs = inp.pieces()
    pc = pcs[0]
    n = len(pc.lens)
    lens = np.asarray(pc.lens, np.int64)
    total = int(lens.sum())
    if total < min_bytes or n < 8 * pieces:
        return None, "too short to cut"
    hop, _ = hop_and_max_gap(cfg, opt.hop, opt.max_gap)
    est = _e.replay_estimator(cfg)
    K = est.window
    L = alignment(est, hop)
    back = _back(K, hop)
    with open(path, "rb") as f:
        data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        probe = _Probe(data, pc)
        i0 = probe.index(0)
        info = _first_info(data, pc, n)
        if i0 is None or info is None:
            return None, "no sample frames or DeviceInfo at its start"

        def pos(r):
            v = probe.index(r)
            return None if v is None else (v - i0) & _U32

        def rec_at(target: int, lo: int, hi: int) -> int:
            """The first record in [lo, hi) whose frames start at a guessed position ≥
            target (positions rising: a clean capture)."""
            while lo < hi:
                mid = (lo + hi) // 2
                p = pos(mid)
                if p is None or p < target:
                    lo = mid + 1
                else:
                    hi = mid
            return lo

        cum = np.cumsum(lens)
        cuts = []  # (first, own)
        last_own = last_A = 0
        for k in range(1, pieces):
            t = int(np.searchsorted(cum, total * k / pieces))
            p = pos(min(t, n - 1))
            if p is None:
                continue
            A = max(L, int(round(p / L)) * L, last_A + L)  # one cut per multiple of L
            own = rec_at(A + K + 1, last_own + 1, n) + 1
            first = max(0, rec_at(A - back, 0, own) - _WARM_RECORDS)
            if own >= n - 1 or own <= last_own + 1 or first <= 0:
                continue
            cuts.append((first, own))
            last_own, last_A = own, A
    finally:
        data.close()
    if not cuts:
        return None, f"too short to cut at multiples of L = {L} samples"
    base = dict(
        offs=np.asarray(pc.scan.offs, np.int64),
        lens=lens,
        times=np.asarray(pc.times, float),
        skip=np.asarray(pc.skip, bool),
        flush=np.asarray(pc.flush, bool),
        events=list(pc.events),
        context0=inp.context,
        info=info,
        n=n,
    )
    bounds = [(0, 0)] + cuts
    specs = [
        _spec(
            str(path),
            base,
            i,
            first,
            own,
            bounds[i + 1][1] if i + 1 < len(bounds) else n,
            None if i == 0 else i0,
            L,
        )
        for i, (first, own) in enumerate(bounds)
    ]
    plan = SplitPlan(
        str(path),
        specs,
        L,
        K,
        records=n,
        bytes=total,
        skipped=dict(inp.skipped),
        defects=list(inp.defects),
        records_skipped=inp.records_skipped,
        guess=i0,
        base=base,
    )
    return plan, ""


def _spec(path, base, number, first, own, end, seed, L) -> PieceSpec:
    n = base["n"]
    last = end >= n
    hi = n + 1 if last else end
    ev = [(b - first, t, e) for b, t, e in base["events"] if first <= b < hi]
    ctx = base["context0"] if first == 0 else (float(base["times"][first]), base["info"])
    return PieceSpec(
        number,
        path,
        first,
        own,
        end,
        last,
        seed,
        L,
        base["offs"][first:end],
        base["lens"][first:end],
        base["times"][first:end],
        base["skip"][first:end],
        base["flush"][first:end],
        ev,
        ctx,
    )


def _replan(plan: SplitPlan, spec: PieceSpec, anchor: int) -> PieceSpec:
    """``spec`` seeded by ``anchor`` (the first sample index after the latest restart the
    pieces before it saw), its warm-up moved to the multiple of L before its owned
    records on that grid — or to before the restart when it is closer than K."""
    base = plan.base
    pc = CapturePiece()
    pc.scan = _Records(base["offs"], base["lens"])
    pc.lens = base["lens"]
    half = 1 << 31
    with open(plan.path, "rb") as f:
        data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        probe = _Probe(data, pc)

        def after(r: int, target: int) -> bool:
            v = probe.index(r)
            if v is None:
                return False
            p = (v - anchor) & _U32
            return target <= p < half

        def rec_at(target: int, lo: int, hi: int) -> int:
            while lo < hi:
                mid = (lo + hi) // 2
                if after(mid, target):
                    hi = mid
                else:
                    lo = mid + 1
            return lo

        v = probe.index(spec.own)
        if v is None:
            return spec
        p_own = (v - anchor) & _U32
        A = (p_own - plan.K - 1) // plan.L * plan.L if p_own < half else -1
        A = max(A, 0) - _back(plan.K, 1)
        first = max(0, rec_at(max(A, 0), 0, spec.own) - _WARM_RECORDS)
    finally:
        data.close()
    if first >= spec.own:
        first = max(0, spec.own - _WARM_RECORDS)
    return _spec(plan.path, base, spec.number, first, spec.own, spec.end, anchor, plan.L)


# -- one piece ---------------------------------------------------------------------------


class _Records:
    """The index of a piece's records (absolute offsets into the file's bytes)."""

    def __init__(self, offs, lens) -> None:
        self.offs, self.lens = offs.tolist(), lens.tolist()

    def data_stream(self, data, a: int, b: int):
        mv = memoryview(data)
        lens = self.lens[a:b]
        stream = b"".join(mv[o : o + n] for o, n in zip(self.offs[a:b], lens, strict=True))
        return stream, np.cumsum(np.asarray(lens, dtype=np.int64))


class _Own:
    """The marker of the first owned record among a piece's operations."""

    kind = "own"


class _RangeInput(SerialCaptureInput):
    """A piece's records of one capture, read through a memory map (only their pages)."""

    def __init__(self, spec: PieceSpec) -> None:
        super().__init__(Path(spec.path))
        self.spec = spec
        pc = CapturePiece()
        pc.path = Path(spec.path)
        pc.scan = _Records(spec.offs, spec.lens)
        pc.times = spec.times
        pc.lens = spec.lens.tolist()
        pc.seqs = [None] * len(pc.lens)
        own = spec.own - spec.first
        # the marker first among the events before its record (sorted stably)
        pc.events = [(own, float(spec.times[own]) if own < len(spec.times) else 0.0, _Own)]
        pc.events += list(spec.events)
        pc.number = None
        pc.skip, pc.flush = spec.skip, spec.flush
        pc.gap_before = False
        self._pieces = [pc]
        self._context = spec.context
        self.on_own = None
        self._own_at_start = False

    def _event_batch(self, t_ev: float, event):
        if event is _Own:  # the first record the piece owns: nothing to yield
            if not self._own_at_start and self.on_own is not None:
                self.on_own()
            return
        yield from super()._event_batch(t_ev, event)

    def _walk(self):
        pc = self._pieces[0]
        with open(pc.path, "rb") as f:
            data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            yield pc, data
        finally:
            data.close()

    def batches(self):
        self.records = 0
        own_at_start = self.spec.own == self.spec.first
        if own_at_start and self.on_own is not None:
            self.on_own()
        if self._context is not None:
            yield np.array([self._context[0]]), [self._context[1]]
        self._own_at_start = own_at_start
        for pc, data in self._walk():
            yield from self._piece_batches(pc, data)
        if self.spec.last:
            tail = self.bulk.flush()
            if tail:
                yield np.full(len(tail), float(self.spec.times[-1])), tail


class _PlacedSliding(SlidingEstimator):
    """The sliding estimator of a piece: its first sample is put at its position since
    the window's restart (``seed``: that restart's first sample index), and no window
    starting before the next multiple of L is computed (its chunk or blocks would begin
    before the piece's first sample). After a restart it is the plain estimator."""

    def __init__(self, est, hop, capacity, seed, L) -> None:
        super().__init__(est, hop=hop, capacity=capacity)
        self.seed, self.L = seed, int(L)
        self.origin = 0
        self.started = False
        self.fresh = False
        self.owned = False
        self.anchors: list = []  # (index of a restart's first sample, owned)

    def restart(self) -> None:
        super().restart()
        self.origin = 0
        self.fresh = True

    def _first(self, index: int) -> None:
        if not self.started:
            self.started = True
            if self.seed is not None:
                self.fresh = False
                P = (index - self.seed) & _U32
                O = -(-P // self.L) * self.L
                self.ring.count = P
                self.evaluator.start_at(O)
                self.origin = O
                return
        if self.fresh:
            self.fresh = False
            self.anchors.append((index & _U32, self.owned))

    def push(self, first_index, values, valid=True) -> Estimates:
        if self.fresh or not self.started:
            self._first(int(first_index))
        return super().push(first_index, values, valid)

    def push_one(self, index: int, value: float) -> Estimates:
        if self.fresh or not self.started:
            self._first(int(index))
        if self.ring.count + 1 - self.K < self.origin:
            self.ring.write_one(value, index)
            return Estimates.empty()
        return super().push_one(index, value)

    def _windows(self, n_new: int) -> Estimates:
        room = self.ring.count - self.K + 1 - self.origin
        if room <= 0:
            return Estimates.empty()
        return super()._windows(min(n_new, room))


def _signature(pipe, inp) -> tuple:
    """What crosses a cut and decides what comes after it: the pipeline's carried state
    and the bulk decoder's (a partial frame, whether it was in sync)."""
    return (*pipe.carried_state(), inp.bulk.dec.buffered, inp.bulk.synced)


def _snapshot(pipe, inp, timing, spec) -> dict:
    sl = pipe.sliding
    if sl.started:
        exact = max(0, sl.ring.count - sl.K + 1) >= sl.origin
    else:
        exact = spec.seed is None
    return dict(
        stats=pipe.stats.as_dict(),
        gaps=pipe.tracker.gaps,
        lost=pipe.tracker.samples_lost,
        dec=dict(inp.decoder_stats()),
        timing=len(timing.t),
        windows=pipe.stats.windows,
        sig=_signature(pipe, inp),
        exact=exact,
    )


# the output columns a piece returns (the phase is computed from the states on first use)
_FIELDS = tuple(c for c in _e.COLUMNS if c != "phase")


def replay_piece(spec: PieceSpec, opt) -> dict:
    """Replay one piece: its owned estimates (the columns, the states), Output frames
    (``keep_outputs``), receive times, counters at its two ends and the pipeline's
    state at them (``sig``), the restarts it saw (``anchors``)."""
    opt = replace(opt or _e.ReplayOptions(), progress=False)  # pieces: no bars of their own
    cfg = load_config(opt.config)
    inp = _RangeInput(spec)
    clock = _e.ReplayClock()
    pipe, hop = _e.replay_pipeline(cfg, opt, inp, clock)
    pipe.sliding = _PlacedSliding(pipe.est, hop, pipe.sliding.ring.capacity, spec.seed, spec.L)
    timing = _e.Timing(inp.index_bits)
    snaps = {}

    def own():
        pipe.sliding.owned = True
        snaps["a"] = _snapshot(pipe, inp, timing, spec)

    inp.on_own = own
    cols, outputs = _e.run_fast(inp, pipe, clock, opt, timing)
    if "a" not in snaps:  # no operation at or after its first owned record
        own()
    b = snaps["b"] = _snapshot(pipe, inp, timing, spec)
    wa, wb = snaps["a"]["windows"], b["windows"]
    ta, tb = snaps["a"]["timing"], b["timing"]
    out = {k: np.asarray(cols[k])[wa:wb] for k in _FIELDS}
    s, c = cols.states
    out["alpha_s"], out["alpha_c"] = s[wa:wb], c[wa:wb]
    return dict(
        number=spec.number,
        columns=out,
        outputs=outputs[wa:wb] if outputs else [],
        timing=(timing.t[ta:tb], timing.first[ta:tb], timing.n[ta:tb]),
        a=snaps["a"],
        b=b,
        anchors=[a for a, owned in pipe.sliding.anchors if owned],
        info=pipe.info,
        delta0=pipe.delta0,
        require_info=pipe.require_info,
    )


# -- stitching ---------------------------------------------------------------------------


def _joins(prev: dict, cur: dict) -> bool:
    """The cut between two pieces holds: the piece after computed every window of its
    records, from the state the piece before left."""
    return bool(cur["a"]["exact"]) and prev["b"]["sig"] == cur["a"]["sig"]


def _delta(parts, key) -> dict:
    out: dict = {}
    for r in parts:
        a, b = r["a"][key], r["b"][key]
        for k, v in b.items():
            out[k] = out.get(k, 0) + v - a.get(k, 0)
    return out


class _Stats:
    def __init__(self, d: dict) -> None:
        self._d = d
        for k, v in d.items():
            setattr(self, k, v)

    def as_dict(self) -> dict:
        return dict(self._d)


class _Tracker:
    def __init__(self, gaps: int, lost: int) -> None:
        self.gaps, self.samples_lost = gaps, lost


class _Pipe:
    """What ``engine._summary`` reads of a pipeline, from the pieces."""

    def __init__(self, parts, est) -> None:
        self.stats = _Stats(_delta(parts, "stats"))
        self.tracker = _Tracker(
            sum(r["b"]["gaps"] - r["a"]["gaps"] for r in parts),
            sum(r["b"]["lost"] - r["a"]["lost"] for r in parts),
        )
        self.info = parts[-1]["info"]
        self.delta0 = parts[-1]["delta0"]
        self.require_info = parts[-1]["require_info"]
        self.est = est


class _Inp:
    """What ``engine._summary`` reads of an input, from the plan and the pieces."""

    kind = "serial"

    def __init__(self, plan: SplitPlan, parts) -> None:
        from collections import Counter

        self.records = self.frames_read = plan.records
        self.bytes = plan.bytes
        self.skipped = Counter(plan.skipped)
        self.defects = list(plan.defects)
        self.paths = [Path(plan.path)]
        self.records_skipped = plan.records_skipped
        self._dec = _delta(parts, "dec")

    def decoder_stats(self) -> dict:
        return self._dec

    def timing_arrays(self):
        return None


def stitch(plan: SplitPlan, parts: list, opt, elapsed: float):
    """The pieces' owned estimates, frames and counters as the one ReplayResult of the
    sequential replay."""
    cfg = load_config(opt.config)
    est = _e.replay_estimator(cfg)
    hop, _ = hop_and_max_gap(cfg, opt.hop, opt.max_gap)
    cat = {k: np.concatenate([r["columns"][k] for r in parts]) for k in parts[0]["columns"]}
    estimates = Estimates(
        cat["sample_index"],
        cat["alpha_h"],
        cat["alpha_c"],
        cat["alpha_s"],
        cat["amplitude"],
        cat["delta_alpha_h"],
        cat["alpha_0h"],
        cat["acceleration"],
        cat["sigma_acceleration"],
        cat["missing"],
        (cat["flags"] & _FAULT) != 0,
        cat["chi2"],
        cat["mismatch"],
    )
    cols = _e.columns_of([(estimates, cat["flags"], cat["time"])])
    timing = _e.Timing(32)
    for r in parts:
        t, first, n = r["timing"]
        timing.t += t
        timing.first += first
        timing.n += n
    pipe = _Pipe(parts, est)
    inp = _Inp(plan, parts)
    path = Path(plan.path)
    summary = _e.summary_of(path, inp, pipe, cols, timing, elapsed, hop, opt)
    if pipe.stats.samples_in == 0 or (pipe.require_info and pipe.info is None):
        return None  # nothing usable: the plain replay says why
    outputs = []
    if opt.keep_outputs:
        k = 0
        for r in parts:
            for t, o in r["outputs"]:
                outputs.append((t, replace(o, sequence=k & _U32)))
                k += 1
    return _e.ReplayResult(str(path), "serial", cols, summary, pipe.delta0, outputs)


def replay_split(path, opt, run, pieces: int, *, min_bytes: int = 0, log=None):
    """Replay the capture ``path`` cut in up to ``pieces`` pieces: ``run(specs, opt)``
    returns ``replay_piece``'s results in order (a Dask cluster's map, a process pool's,
    or a plain loop). Returns ``(ReplayResult, info)`` — the stitched result, the same as
    ``replay_file(path, opt)``'s but for ``elapsed_s``/``samples_per_s`` — or ``(None,
    why)`` when the capture is not cut (``plan_split``'s reason): replay it whole.
    ``info``: {"pieces": n, "planned": n planned, "reseeded": pieces re-run with the
    restart the pieces before them saw, "merged": cuts that did not hold (re-run as one
    piece with the piece before)}."""
    opt = opt or _e.ReplayOptions()
    t0 = time.perf_counter()
    plan, why = plan_split(path, opt, pieces, min_bytes=min_bytes)
    if plan is None:
        return None, why
    specs = list(plan.specs)
    parts = list(run(specs, opt))
    reruns = 0
    # a restart the guess did not know of: the pieces after it seeded by the first sample
    # after the latest restart the pieces before them saw, re-run together
    anchor = parts[0]["anchors"][-1] if parts[0]["anchors"] else plan.guess
    again = []
    for i in range(1, len(parts)):
        # (a piece that joins the one before may still be wrong with it: same guess)
        if specs[i].seed != anchor:
            specs[i] = _replan(plan, specs[i], anchor)
            again.append(i)
        if parts[i]["anchors"]:
            anchor = parts[i]["anchors"][-1]
    if again:
        for i, r in zip(again, run([specs[i] for i in again], opt), strict=True):
            parts[i] = r
        reruns += len(again)
    i = 1
    while i < len(parts):
        if _joins(parts[i - 1], parts[i]):
            i += 1
            continue
        # the cut does not hold: the two pieces as one, from the first one's start
        merged = _spec(
            plan.path,
            plan.base,
            specs[i - 1].number,
            specs[i - 1].first,
            specs[i - 1].own,
            specs[i].end,
            specs[i - 1].seed,
            plan.L,
        )
        specs[i - 1 : i + 1] = [merged]
        parts[i - 1 : i + 1] = list(run([merged], opt))
        i = max(1, i - 1)
    merged_cuts = len(plan.specs) - len(specs)
    elapsed = time.perf_counter() - t0
    res = stitch(plan, parts, opt, elapsed)
    if res is None:
        return None, "nothing usable"
    if log is not None and merged_cuts:
        log(f"note: {Path(path).name}: {merged_cuts} cut(s) did not hold; re-run as one piece")
    return res, {
        "pieces": len(specs),
        "planned": len(plan.specs),
        "reseeded": reruns,
        "merged": merged_cuts,
    }


def run_local(specs, opt):
    """``replay_split``'s ``run`` in this process (tests, reference)."""
    return [replay_piece(s, opt) for s in specs]


def pool_runner(executor):
    """``run`` on a ``concurrent.futures`` executor (``--jobs``)."""

    def run(specs, opt):
        return list(executor.map(replay_piece, specs, [opt] * len(specs)))

    return run


# -- when to cut -------------------------------------------------------------------------


def parse_split(text) -> int | str:
    """``--split``: ``auto`` (cut long captures when there are more workers than
    recordings), ``off`` (never), or N ≥ 2 pieces for every capture that can be cut."""
    t = str(text).strip().lower()
    if t in ("auto", "off"):
        return t
    try:
        n = int(t)
    except ValueError:
        n = -1
    if n == 1 or n == 0:
        return "off"
    if not 2 <= n <= 4096:
        raise ValueError(f"--split {text}: give auto, off or a number of pieces 2 … 4096")
    return n


def split_pieces(split, workers: int, recordings: int) -> tuple[int, int]:
    """(pieces per capture, least record bytes to cut one) for ``split`` with
    ``workers`` workers and ``recordings`` recordings; pieces < 2: no cutting."""
    if split == "off" or split is None:
        return 0, 0
    if split == "auto":
        if workers <= recordings:
            return 0, 0
        return max(1, workers // max(1, recordings)), SPLIT_MIN_BYTES
    return int(split), 0


def may_split(path, min_bytes: int = 0) -> bool:
    """Cheap: a serial capture by its name, of at least ``min_bytes`` (the planner
    decides the rest)."""
    if not str(path).lower().endswith(".artcap"):
        return False
    try:
        return os.path.getsize(path) >= min_bytes
    except OSError:
        return False


class _LazyPool:
    """``run`` on a process pool started at its first use (most replays cut nothing)."""

    def __init__(self, jobs: int) -> None:
        self.jobs, self.ex = jobs, None

    def __call__(self, specs, opt):
        if self.ex is None:
            from concurrent.futures import ProcessPoolExecutor

            self.ex = ProcessPoolExecutor(max_workers=self.jobs)
        return pool_runner(self.ex)(specs, opt)

    def close(self) -> None:
        if self.ex is not None:
            self.ex.shutdown()


def replay_split_result(path: str, opt, run, pieces: int, min_bytes: int, writer=None, log=None):
    """``replay_files``' tuple for one capture replayed cut (None when it is not cut):
    the outputs written here by ``writer`` from the stitched result, whose ``split``
    attribute is ``replay_split``'s info."""
    try:
        res, info = replay_split(path, opt, run, pieces, min_bytes=min_bytes, log=log)
        if res is None:
            return None
        extra = writer(res) if writer is not None else None
    except (ValueError, OSError) as exc:
        return str(path), None, str(exc), isinstance(exc, _e.NothingUsable)
    if writer is not None:
        res.columns = {}
        res.outputs = []
    res.split = info
    return str(path), res, extra, False


def replay_files_split(paths, opt, *, jobs: int, split, writer=None, progress=None, log=None):
    """``replay_files`` with the long captures cut (``split``: ``parse_split``'s) over a
    local process pool of ``jobs`` workers; the other recordings as ``replay_files``
    replays them."""
    paths = [str(p) for p in paths]
    pieces, min_bytes = split_pieces(split, jobs, len(paths))
    out: list = [None] * len(paths)
    if pieces >= 2 and jobs >= 2:
        run = _LazyPool(jobs)
        try:
            for i, p in enumerate(paths):
                if may_split(p, min_bytes):
                    out[i] = replay_split_result(p, opt, run, pieces, min_bytes, writer, log)
        finally:
            run.close()
    rest = [i for i, r in enumerate(out) if r is None]
    if rest:
        done = _e.replay_files(
            [paths[i] for i in rest], opt, jobs=jobs, writer=writer, progress=progress
        )
        for i, r in zip(rest, done, strict=True):
            out[i] = r
    return out
