"""The live loop: a reader thread, the pipeline on the main thread, sinks, health.

    reader thread:  source.read() ─► (t, chunk) ─► capture queue (everything, always)
                                                └► pipeline queue
    main thread:    drain the queue ─► source.decode ─► Pipeline.feed_many (vectorized
                    steps of ≤ ~max_step_samples) ─► Output frames ─► sinks; Health ~1 Hz

The reader only reads and enqueues, so a slow estimator never stalls the port or the
capture. When the oldest queued chunk is older than ``max_lag`` s, its samples are
accounted (index tracker, counters: ``samples_behind``) but not estimated and the
window restarts — the drop shows in the estimates, never in the capture; so is the oldest
read while more is queued than the estimator can take within ``max_lag`` (a burst), and
whatever is still queued ``stop_budget`` s after a stop. Stalls (bytes but no frame,
nothing at all) are said after ``stall_after`` s (``info()["stall"]``). A failing
source (``LinkError``) is reopened with exponential backoff; the window restarts.

The source is an ``accel_rt.interfaces.Source``, each sink an ``accel_rt.interfaces.Sink``
and the capture an ``accel_rt.interfaces.Capture`` (their contracts, and the defaults of
the optional parts, are in that module). ``handle(batch, now)`` and ``health_tick(now)``
are the loop's two steps, public so that a replay drives them with recorded reads and
times (``accel_rt.replay``).
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time

import numpy as np

from firmware_protocol import HealthState, SampleBlock

from ..drivers.capture import FLUSH, LINK_LOST, LINK_RESTORED, SKIPPED
from .pipeline import Pipeline, Samples

__all__ = ["Runtime", "MAX_STEP_SAMPLES", "live_steps"]

#: samples per live estimation step, about (``Runtime(max_step_samples=…)``)
MAX_STEP_SAMPLES = 32768


def live_steps(est, hop: int) -> tuple[int, bool]:
    """``(max_step_samples, compiled)`` for ``accel-rt run``: whether its estimation
    steps need the compiled (numba) loops, loaded and warmed at start, and the steps'
    size. General noise (direct sums, compiled only), and sliding plans where a step of
    ``MAX_STEP_SAMPLES`` completes ``COMPILED_MIN`` windows or more (hop 1 … 8): the
    compiled loops, full steps (bursts at millions of samples/s). Otherwise (hop ≥ 9: a
    10 kHz run at hop 10) steps of ``COMPILED_MIN // 2`` samples, below the compiled
    loops' threshold in samples and windows even with a read added (a large read is cut
    into steps of that size too): numba and its LLVM (~110 MB of RSS) are never loaded;
    the numpy path takes such steps at a hundred times 10 kHz (a frame holds at most 256
    samples; should a step still reach them, the loops load at that first use, from
    numba's cache)."""
    from ..estimation.evaluate import COMPILED_MIN, backend

    plan = getattr(est, "plan", None)
    if plan is None or not getattr(plan, "sliding", True):
        return MAX_STEP_SAMPLES, True
    if backend(-(-MAX_STEP_SAMPLES // max(1, int(hop)))) == "compiled":
        return MAX_STEP_SAMPLES, True
    return COMPILED_MIN // 2, False


def _size(item) -> int:
    """What a queued item weighs for a step: bytes of a serial read, messages of a CAN
    read, 1 for an event."""
    return len(item[2]) if item[0] == "data" else 1


def _samples(items) -> int:
    """Samples among decoded items (SampleBlock angles, Samples values)."""
    n = 0
    for it in items:
        if type(it) is SampleBlock:
            n += len(it.angles)
        elif type(it) is Samples:
            n += np.size(it.values)
    return n


def _times_of(index, ends: list, walls: list) -> np.ndarray:
    """Per estimate, the time of the read whose samples include ``index`` (reads in
    order; ``ends[k]``: the unwrapped index after read k, None before any sample)."""
    w = np.asarray(walls, float)
    if len(w) == 1:
        return np.full(len(index), w[0])
    e = np.asarray([-1 if x is None else x for x in ends], np.int64)
    if np.all(e[1:] >= e[:-1]):
        k = np.searchsorted(e, index, side="right")
        return w[np.minimum(k, len(w) - 1)]
    # the index restarted inside this step (reset, reconnect): walk both in order
    el = e.tolist()
    start = [-1] + [a if a <= b else -1 for a, b in zip(el[:-1], el[1:], strict=True)]
    out = np.empty(len(index))
    k = 0
    for j, i in enumerate(np.asarray(index).tolist()):
        while k < len(el) - 1 and not start[k] <= i < el[k]:
            k += 1
        out[j] = w[k]
    return out


class Runtime:
    def __init__(
        self,
        source,
        pipeline: Pipeline,
        sinks=(),
        capture=None,
        *,
        health_period: float = 1.0,
        duration: float | None = None,
        max_lag: float = 2.0,
        backoff: tuple[float, float] = (0.05, 2.0),
        log=None,
        open_timeout: float | None = None,
        max_step_samples: int = MAX_STEP_SAMPLES,
        stop_budget: float = 0.15,
        stall_after: float = 3.0,
        stall_repeat: float = 30.0,
    ) -> None:
        self.source = source
        self.pipeline = pipeline
        self.sinks = list(sinks)
        self.capture = capture
        self.health_period = health_period
        self.duration = duration
        self.max_lag = max_lag
        self.backoff = backoff
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.open_timeout = open_timeout
        # bounded work: at most about max_step_samples per estimation step (lag and stop
        # are looked at again between steps); after a stop, what is still queued beyond
        # stop_budget s of estimating is skipped (samples_behind, SKIPPED in the capture)
        self.max_step_samples = max(1, int(max_step_samples))
        self.stop_budget = stop_budget
        self._stop_at: float | None = None
        self.samples_skipped_at_stop = 0
        # stalls: bytes but no frame, or nothing at all, for stall_after s (said again
        # every stall_repeat s or when it changes); sources with ``bytes_in`` only
        self.stall_after = stall_after
        self.stall_repeat = stall_repeat
        self.stall: str | None = None  # the current stall sentence, or None
        self._stall_kind: str | None = None
        self._stall_said = -math.inf
        self._prog = None  # (t, frames_ok, bytes_in, bytes handled) at the last frame
        self._handled = 0  # bytes (serial) / messages (CAN) decoded by the main thread
        self._queued = 0  # … queued by the reader (only the reader writes it)
        self._units = 0  # bytes / messages decoded, and the samples they held
        self._unit_samples = 0
        self.step_rate: float | None = None  # samples/s: the best estimation step seen
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self.reconnects = 0
        self.link_failures = 0
        self.outputs = 0
        self.sink_errors = 0
        self._err_lock = threading.Lock()
        self.output_error: str | None = None  # the latest output failure, one sentence
        self.output_reports = 0  # failure sentences said
        self._sink_said: dict = {}  # id(sink) → the last error text said for it
        for out in [capture, *self.sinks]:
            if out is not None:
                try:
                    out.on_error = self._output_failed
                except AttributeError:  # a read-only on_error: the sink says nothing
                    pass
        self.chunks = 0
        self.started = None
        self.last_health = None
        self._reader = None
        self.last_estimates = None
        self._last_seq = None  # capture seq of the latest read handled

    def stop(self, *_) -> None:
        """Ask the loop to end (safe from a signal handler or another thread)."""
        if self._stop_at is None:
            self._stop_at = time.monotonic()
        self._stop.set()

    # -- reader thread -----------------------------------------------------------------
    def _read_loop(self) -> None:
        src, q, cap = self.source, self._q, self.capture
        lo, hi = self.backoff
        seq = 0  # the capture's data record number of each read (SerialCapture counts alike)
        wall, mono = time.time, time.monotonic
        while not self._stop.is_set():
            try:
                chunk = src.read()
            except Exception as exc:  # noqa: BLE001 - LinkError or anything: reconnect
                self.link_failures += 1
                if cap is not None:
                    cap.put_event(wall(), LINK_LOST, str(exc))  # a replay restarts here too
                q.put(("lost", mono(), str(exc)))
                src.close()
                delay = lo
                while not self._stop.wait(delay):
                    try:
                        src.open()
                    except Exception:  # noqa: BLE001
                        delay = min(hi, delay * 2)
                        continue
                    self.reconnects += 1
                    if cap is not None:
                        cap.put_event(wall(), LINK_RESTORED)
                    q.put(("restored", mono(), None))
                    break
                continue
            if chunk:
                t, tw = mono(), wall()
                if cap is not None:
                    cap.put(tw, chunk)
                self._queued += len(chunk)
                q.put(("data", t, chunk, tw, seq))
                seq += 1

    # -- main loop ---------------------------------------------------------------------
    def run(self, *, source_open: bool = False) -> dict:
        """Open the source, run until stop() or the duration, close; return a summary.
        ``source_open``: the caller opened it already (``accel-rt run`` does, before it
        builds the estimator, so that the port or bus holds what arrives meanwhile)."""
        src, pipe = self.source, self.pipeline
        if pipe.max_gap > 0:
            pipe.sliding.prepare_masked()  # one-time cost here, not at the first live gap
        if not source_open:
            src.open()  # LinkError here is the caller's "missing port" error
        self.started = t0 = time.monotonic()
        self.last_health = t0
        src.request_info()
        self._reader = threading.Thread(target=self._read_loop, name="reader", daemon=True)
        self._reader.start()
        deadline = None if self.duration is None else t0 + self.duration
        q = self._q
        flushed_silence = False
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if deadline is not None and now >= deadline:
                    break
                timeout = min(0.05, self.health_period)
                if deadline is not None:
                    timeout = max(0.0, min(timeout, deadline - now))
                try:
                    first = q.get(timeout=timeout)
                except queue.Empty:
                    first = None
                batch = []
                if first is not None:
                    # a bounded step: about 8 estimation steps' worth of bytes at most
                    # (serial ≥ 4 bytes per sample; CAN: messages), so health, stalls,
                    # the lag and a stop are looked at again soon, even in a burst
                    batch.append(first)
                    size, cap = _size(first), 8 * self.max_step_samples
                    try:
                        while len(batch) < 100000 and size < cap:
                            item = q.get_nowait()
                            batch.append(item)
                            size += _size(item)
                    except queue.Empty:
                        pass
                if batch:
                    flushed_silence = False
                    self.handle(batch)
                now = time.monotonic()
                self._check_stall(now)
                if not batch and pipe.silent() and not flushed_silence:
                    # SPEC §7: a frame cut off by silence is dropped after the NO_DATA timeout
                    if src.decoder_buffered():
                        if self.capture is not None and self._last_seq is not None:
                            # where it happened, so a replay drops the same bytes
                            self.capture.put_event(time.time(), FLUSH, self._last_seq)
                        pipe.feed(src.flush_decoder(), now)
                    flushed_silence = True
                if now - self.last_health >= self.health_period:
                    self.health_tick(now)
        finally:
            if self._stop_at is None:
                self._stop_at = time.monotonic()  # the duration ended (or an exception)
            self._stop.set()
            if self._reader is not None:
                self._reader.join(timeout=2.0)
            # whatever the reader had queued (already captured) is still estimated for
            # stop_budget s after the stop; the rest goes through the skip path
            rest = []
            try:
                while True:
                    rest.append(q.get_nowait())
            except queue.Empty:
                pass
            if rest:
                self.handle(rest)
            self.health_tick(time.monotonic())
            src.close()
            if self.capture is not None:
                try:
                    self.capture.close()
                except Exception as exc:  # noqa: BLE001
                    self._output_failed(f"closing the capture failed: {exc}")
            for s in self.sinks:
                try:
                    s.close()
                except Exception as exc:  # noqa: BLE001
                    self._sink_error(s, exc)
        return self.summary()

    def handle(self, batch, now: float | None = None, *, final: bool = False) -> None:
        """Decode and estimate what the reader queued: ``("data", t, bytes[, t_unix,
        seq])``, ``("lost", t, text)``, ``("restored", t, None)``; replay also passes
        ``("skip", t, bytes)`` (a read the live run did not estimate) and ``("flush", t,
        None)`` (the live run's silence flush). ``t``: the monotonic time of the read.

        Live (not ``final``): estimated in steps of about ``max_step_samples`` samples
        (whole reads); before each read, one older than ``max_lag`` s at ``now`` (default
        ``time.monotonic()``, read again after each step) — or any read once
        ``stop_budget`` s have passed since a stop — is skipped (``Pipeline.skip``: counted
        in ``samples_behind``, a SKIPPED event in the capture per run of skipped reads,
        so a replay skips the same reads). ``final`` (replay) estimates every data read,
        whatever its age."""
        src, pipe = self.source, self.pipeline
        if now is None:
            now = time.monotonic()
        feed: list = []
        walls: list = []
        n_feed = 0  # samples decoded into ``feed``
        cap = self.max_step_samples
        if self._stop_at is not None:
            cap = min(cap, 8192)  # stopping: small steps, the budget is looked at often
        skipped = None  # (first, last) capture seq of the current run of skipped reads
        for item in batch:
            kind, t, payload = item[0], item[1], item[2]
            if kind == "data":
                self.chunks += 1
                self._handled += len(payload)
                if not final and (
                    now - t > self.max_lag or self._past_stop(now) or self._hopeless()
                ):
                    if feed:  # in order: what came before is estimated first
                        self._feed(feed, walls)
                        feed, walls, n_feed = [], [], 0
                    before = pipe.stats.samples_behind
                    items = src.decode(payload)
                    self._units += len(payload)
                    self._unit_samples += _samples(items)
                    pipe.skip(items, t)
                    if self._stop_at is not None and now - t <= self.max_lag:
                        self.samples_skipped_at_stop += pipe.stats.samples_behind - before
                    if len(item) > 4:
                        skipped = (item[4] if skipped is None else skipped[0], item[4])
                else:
                    if skipped is not None:
                        self._skipped(skipped)
                        skipped = None
                    n0 = n_feed
                    if type(payload) is list:
                        # CAN: each message with its own receive time, the one a log keeps
                        for m in payload:
                            items = src.decode((m,))
                            feed.append((t, items))
                            walls.append(m.timestamp)
                            n_feed += _samples(items)
                    else:
                        items = src.decode(payload)
                        wall = item[3] if len(item) > 3 else t
                        k = _samples(items)
                        if k > cap and len(items) > 1 and not final:
                            # a large read (a backlog drained at once): in steps of about
                            # cap samples too, so a step keeps the size live_steps chose
                            part, m = [], 0
                            for it in items:
                                part.append(it)
                                m += _samples((it,))
                                if m >= cap:
                                    feed.append((t, part))
                                    walls.append(wall)
                                    self._feed(feed, walls)
                                    feed, walls, n_feed, part, m = [], [], 0, [], 0
                            if part:
                                feed.append((t, part))
                                walls.append(wall)
                                n_feed += m
                            n0 = n_feed - k  # the read's samples, counted below
                        else:
                            feed.append((t, items))
                            walls.append(wall)
                            n_feed += k
                    self._units += len(payload)
                    self._unit_samples += n_feed - n0
                    if n_feed >= cap and not final:
                        self._feed(feed, walls)  # one bounded step
                        feed, walls, n_feed = [], [], 0
                        now = time.monotonic()  # the lag and a stop, looked at again
                        if self._stop_at is not None:
                            cap = min(cap, 8192)
                if len(item) > 4:
                    self._last_seq = item[4]
                continue
            if kind == "skip":
                self.chunks += 1
                pipe.skip(src.decode(payload), t)
                continue
            if feed:
                self._feed(feed, walls)
                feed, walls, n_feed = [], [], 0
            if kind == "flush":
                pipe.feed(src.flush_decoder(), t)
            elif kind == "lost":
                pipe.link_lost()
                self.log(f"link lost: {payload}; reconnecting")
            else:
                src.reset_decoder()
                pipe.link_restored()
                self.log("link restored; window restarted")
                src.request_info()
        if skipped is not None:
            self._skipped(skipped)
        if feed:
            self._feed(feed, walls)

    def _hopeless(self) -> bool:
        """More is queued than the estimator can take before it is ``max_lag`` s old (the
        backlog in samples, from the bytes queued and the samples per byte seen so far,
        over the measured step rate): the oldest read is skipped now rather than after
        it aged, so the backlog — and the work at a stop — stay bounded in a burst."""
        rate = self.step_rate
        if rate is None or not self._units:
            return False
        backlog = (self._queued - self._handled) * self._unit_samples / self._units
        return backlog > rate * self.max_lag

    def _past_stop(self, now: float) -> bool:
        """A stop was asked (or the duration ended) more than ``stop_budget`` s ago."""
        at = self._stop_at
        return at is not None and now - at > self.stop_budget

    def _skipped(self, seqs) -> None:
        """A run of reads not estimated: in the capture, so a replay skips the same reads
        (samples_behind)."""
        if self.capture is not None:
            self.capture.put_event(time.time(), SKIPPED, seqs)

    # -- stalls ------------------------------------------------------------------------
    def _check_stall(self, now: float) -> None:
        """Bytes (CAN: our messages) arrive but no frame decodes, or nothing arrives, for
        ``stall_after`` s: one sentence on stderr (again every ``stall_repeat`` s or when
        it changes), in ``info()["stall"]`` and the status line until frames decode.
        Only for sources that count what they receive (``bytes_in`` not None)."""
        src = self.source
        if src.bytes_in is None or self.stall_after is None:
            return
        if not self.pipeline.linked:  # the link loss is said already; time it anew after
            self._prog, self.stall, self._stall_kind = None, None, None
            return
        frames = src.link_stats().get("frames_ok", 0)
        rx = src.bytes_in
        prog = self._prog
        if prog is None or frames != prog[1]:
            if prog is not None and self.stall is not None:
                self.log(f"{src.describe}: accel-rt frames decode again")
            self._prog = (now, frames, rx, self._handled)
            self.stall, self._stall_kind = None, None
            return
        since = now - prog[0]
        if since < self.stall_after:
            return
        if self._handled > prog[3]:
            kind, amount = "garbage", rx - prog[2]
        elif rx > prog[2]:
            return  # received but not decoded yet: the estimator is behind, not a stall
        else:
            kind, amount = "silent", since
        text = src.stall_text(kind, amount, since)
        self.stall = text
        if kind != self._stall_kind or now - self._stall_said >= self.stall_repeat:
            self._stall_kind = kind
            self._stall_said = now
            self.log(text)

    def _feed(self, feed, walls) -> None:
        ends: list = []
        st = self.pipeline.stats
        n0, t0 = st.samples_in, time.perf_counter()
        est = self.pipeline.feed_many(feed, ends)
        n, dt = st.samples_in - n0, time.perf_counter() - t0
        # steps big enough to time (hop ≥ 9 runs take steps of 2048: live_steps)
        if n >= min(4096, self.max_step_samples // 2) and dt > 0:  # the estimator's rate
            r = n / dt
            # the best rate seen: the first steps include one-time costs (compiling, cold
            # caches), and an underestimate would skip input the estimator could have
            # taken; a truly slower estimator still meets the --max-lag rule
            self.step_rate = r if self.step_rate is None else max(self.step_rate, r)
        if len(est):
            self._publish(est, _times_of(est.index, ends, walls))

    def _publish(self, est, t_est) -> None:
        """``t_est``: per estimate, the Unix receive time of the read that carried the
        window's newest sample (the capture record's time)."""
        if not len(est):
            return
        self.last_estimates = est
        frames = self.pipeline.outputs(est)
        self.outputs += len(frames)
        for s in self.sinks:
            try:
                s.publish(frames, est, t_est)
            except Exception as exc:  # noqa: BLE001 - a sink never stops the pipeline
                self._sink_error(s, exc)

    def info(self) -> dict:
        """Everything the status line, the JSON health records and the summary show."""
        pipe = self.pipeline
        d = {"state": HealthState(pipe.state).name}
        d.update(self.source.link_stats())
        d.update(gaps=pipe.tracker.gaps, samples_lost=pipe.tracker.samples_lost)
        d.update(pipe.stats.as_dict())
        d.update(
            rate_hz=pipe.rate_hz,
            mean_rate_hz=pipe.mean_rate_hz,
            jitter_rms_s=pipe.jitter_rms,
            jitter_max_s=pipe.jitter_max,
            outputs=self.outputs,
            reconnects=self.reconnects,
            link_failures=self.link_failures,
        )
        d["decoder"] = self.source.decoder_stats()
        d["publish_errors"] = sum(s.errors for s in self.sinks)
        d["sink_errors"] = self.sink_errors
        d.update(self._output_info())
        d["samples_skipped_at_stop"] = self.samples_skipped_at_stop
        d["stall"] = self.stall
        if self.source.bytes_in is not None:
            d["bytes_in"] = self.source.bytes_in
        return d

    def _output_info(self) -> dict:
        """Per output (capture, CSV, JSON lines, own publish port/bus): what was written,
        what was lost, the latest failure; ``output_errors`` counts every failed write."""
        d: dict = {}
        outs = []
        errors = self.sink_errors
        cap = self.capture
        if cap is not None:
            d.update(cap.counts())
            errors += cap.write_errors
            outs.append(
                {
                    "output": "capture",
                    "file": str(cap.path),
                    "files": [str(p) for p in cap.files],
                    "records": cap.records,
                    "bytes": cap.bytes,
                    "records_lost": cap.records_lost,
                    "bytes_lost": cap.bytes_lost,
                    "write_errors": cap.write_errors,
                    "error": cap.error,
                }
            )
            if cap.records_lost and not cap.write_errors:
                errors += 1
            d["capture_backlog"] = cap.backlog
        for s in self.sinks:
            st = s.stats()
            if st is None:
                continue
            if st.get("output") == "publish":
                if not st.get("own"):
                    continue
                errors += s.errors
            else:
                errors += st.get("write_errors", 0) or (1 if st.get("rows_lost") else 0)
            outs.append(st)
        d["outputs_written"] = outs
        d["output_errors"] = errors
        d["output_error"] = self.output_error
        return d

    def _output_failed(self, sentence: str) -> None:
        """An output said it cannot write (any thread): at once on stderr, then in the
        status line and the health records (``output_error``)."""
        failing = sentence.startswith(("cannot ", "closing "))
        with self._err_lock:
            if failing:
                self.output_error = sentence
                self.output_reports += 1
        self.log(f"{sentence}; estimating goes on" if failing else sentence)

    def health_tick(self, now: float) -> None:
        """One health period ends at ``now`` (monotonic): the pipeline's housekeeping and
        rate/jitter period, a Health frame and ``info()`` to every sink, and a DeviceInfo
        request while the pipeline waits for one."""
        pipe = self.pipeline
        pipe.tick(now)
        pipe.end_period(now)
        self.last_health = now
        frame = pipe.health(self.source.link_stats())
        info = self.info()
        for s in self.sinks:
            try:
                s.health(frame, info)
            except Exception as exc:  # noqa: BLE001
                self._sink_error(s, exc)
        if pipe.state == HealthState.INIT:
            self.source.request_info()

    def _sink_error(self, sink, exc) -> None:
        """A sink raised: counted; its first error and each different one are said."""
        self.sink_errors += 1
        name = sink.name or type(sink).__name__
        text = f"cannot publish to {name}: {type(exc).__name__}: {exc}"
        if self._sink_said.get(id(sink)) != text:
            self._sink_said[id(sink)] = text
            self._output_failed(text)

    def summary(self) -> dict:
        d = self.info()
        d["output_failed"] = bool(d["output_errors"])
        d["elapsed_s"] = time.monotonic() - (self.started or time.monotonic())
        return d
