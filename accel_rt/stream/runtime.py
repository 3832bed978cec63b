"""The live loop: a reader thread, the pipeline on the main thread, sinks, health.

    reader thread:  source.read() ─► (t, chunk) ─► capture queue (everything, always)
                                                └► pipeline queue
    main thread:    drain the queue ─► source.decode ─► Pipeline.feed (one vectorized
                    step for all that arrived) ─► Output frames ─► sinks; Health ~1 Hz

The reader only reads and enqueues, so a slow estimator never stalls the port or the
capture. When the oldest queued chunk is older than ``max_lag`` s, its samples are
accounted (index tracker, counters: ``samples_behind``) but not estimated and the
window restarts — the drop shows in the estimates, never in the capture. A failing
source (``LinkError``) is reopened with exponential backoff; the window restarts.

Sources provide ``open() close() read() decode(chunk) link_stats() decoder_stats()``
and optionally ``flush_decoder() reset_decoder() request_info()`` (see
``accel_rt.drivers``). Sinks provide ``publish(frames, estimates, t) health(frame, info)
close()``.
"""

from __future__ import annotations

import queue
import sys
import threading
import time

from firmware_protocol import HealthState

from .pipeline import Pipeline

__all__ = ["Runtime"]


class Runtime:
    def __init__(self, source, pipeline: Pipeline, sinks=(), capture=None, *,
                 health_period: float = 1.0, duration: float | None = None,
                 max_lag: float = 2.0, backoff: tuple[float, float] = (0.05, 2.0),
                 log=None, open_timeout: float | None = None) -> None:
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
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self.reconnects = 0
        self.link_failures = 0
        self.outputs = 0
        self.sink_errors = 0
        self.chunks = 0
        self.started = None
        self.last_health = None
        self._reader = None
        self.last_estimates = None

    def stop(self, *_) -> None:
        """Ask the loop to end (safe from a signal handler or another thread)."""
        self._stop.set()

    # -- reader thread -----------------------------------------------------------------
    def _read_loop(self) -> None:
        src, q, cap = self.source, self._q, self.capture
        lo, hi = self.backoff
        while not self._stop.is_set():
            try:
                chunk = src.read()
            except Exception as exc:  # noqa: BLE001 - LinkError or anything: reconnect
                self.link_failures += 1
                if cap is not None and hasattr(cap, "put_event"):
                    cap.put_event(time.time(), 1, str(exc))  # a replay restarts here too
                q.put(("lost", time.monotonic(), str(exc)))
                src.close()
                delay = lo
                while not self._stop.wait(delay):
                    try:
                        src.open()
                    except Exception:  # noqa: BLE001
                        delay = min(hi, delay * 2)
                        continue
                    self.reconnects += 1
                    if cap is not None and hasattr(cap, "put_event"):
                        cap.put_event(time.time(), 2)
                    q.put(("restored", time.monotonic(), None))
                    break
                continue
            if chunk:
                t = time.monotonic()
                if cap is not None:
                    cap.put(time.time(), chunk)
                q.put(("data", t, chunk))

    # -- main loop ---------------------------------------------------------------------
    def run(self) -> dict:
        """Open the source, run until stop() or the duration, close; return a summary."""
        src, pipe = self.source, self.pipeline
        if pipe.max_gap > 0:
            pipe.sliding.prepare_masked()  # one-time cost here, not at the first live gap
        src.open()  # LinkError here is the caller's "missing port" error
        self.started = t0 = time.monotonic()
        self.last_health = t0
        if hasattr(src, "request_info"):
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
                    batch.append(first)
                    try:
                        while len(batch) < 100000:
                            batch.append(q.get_nowait())
                    except queue.Empty:
                        pass
                if batch:
                    flushed_silence = False
                    self._handle(batch)
                now = time.monotonic()
                if not batch and pipe._silent() and not flushed_silence:
                    # SPEC §7: a frame cut off by silence is dropped after the NO_DATA timeout
                    if hasattr(src, "flush_decoder"):
                        pipe.feed(src.flush_decoder(), now)
                    flushed_silence = True
                if now - self.last_health >= self.health_period:
                    self._health(now)
        finally:
            self._stop.set()
            if self._reader is not None:
                self._reader.join(timeout=2.0)
            # whatever the reader had queued is still estimated (and already captured)
            rest = []
            try:
                while True:
                    rest.append(q.get_nowait())
            except queue.Empty:
                pass
            if rest:
                self._handle(rest, final=True)
            self._health(time.monotonic())
            src.close()
            if self.capture is not None:
                self.capture.close()
            for s in self.sinks:
                try:
                    s.close()
                except Exception as exc:  # noqa: BLE001
                    self.log(f"closing a sink failed: {exc}")
        return self.summary()

    def _handle(self, batch, final: bool = False) -> None:
        src, pipe = self.source, self.pipeline
        now = time.monotonic()
        feed: list = []
        for kind, t, payload in batch:
            if kind == "data":
                self.chunks += 1
                items = src.decode(payload)
                if not final and now - t > self.max_lag:
                    pipe.skip(items, t)
                else:
                    feed.append((t, items))
            else:
                if feed:
                    self._publish(pipe.feed_many(feed), feed[-1][0])
                    feed = []
                if kind == "lost":
                    pipe.link_lost()
                    self.log(f"link lost: {payload}; reconnecting")
                else:
                    if hasattr(src, "reset_decoder"):
                        src.reset_decoder()
                    pipe.link_restored()
                    self.log("link restored; window restarted")
                    if hasattr(src, "request_info"):
                        src.request_info()
        if feed:
            self._publish(pipe.feed_many(feed), feed[-1][0])

    def _publish(self, est, t_host) -> None:
        if not len(est):
            return
        self.last_estimates = est
        frames = self.pipeline.outputs(est)
        self.outputs += len(frames)
        for s in self.sinks:
            try:
                s.publish(frames, est, t_host)
            except Exception as exc:  # noqa: BLE001 - a sink never stops the pipeline
                self._sink_error(s, exc)

    def info(self) -> dict:
        """Everything the status line, the JSON health records and the summary show."""
        pipe = self.pipeline
        d = {"state": HealthState(pipe.state).name}
        d.update(self.source.link_stats())
        d.update(gaps=pipe.tracker.gaps, samples_lost=pipe.tracker.samples_lost)
        d.update(pipe.stats.as_dict())
        d.update(rate_hz=pipe.rate_hz, mean_rate_hz=pipe.mean_rate_hz,
                 jitter_rms_s=pipe.jitter_rms,
                 jitter_max_s=pipe.jitter_max, outputs=self.outputs,
                 reconnects=self.reconnects, link_failures=self.link_failures)
        d["decoder"] = self.source.decoder_stats()
        if self.capture is not None:
            d["capture_records"] = self.capture.records
            d["capture_backlog"] = self.capture.backlog
        d["publish_errors"] = sum(getattr(s, "errors", 0) for s in self.sinks)
        d["sink_errors"] = self.sink_errors
        return d

    def _health(self, now: float) -> None:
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
        if pipe.state == HealthState.INIT and hasattr(self.source, "request_info"):
            self.source.request_info()

    def _sink_error(self, sink, exc) -> None:
        self.sink_errors += 1
        if self.sink_errors <= 3:
            self.log(f"{type(sink).__name__} failed: {exc}")

    def summary(self) -> dict:
        d = self.info()
        d["elapsed_s"] = time.monotonic() - (self.started or time.monotonic())
        return d
