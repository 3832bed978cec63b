"""A burst of serial frames on a real pty against `accel-rt run` (a subprocess): bounded
work per step — RSS growth bounded, --max-lag applied during the burst, what could not be
estimated counted (samples_behind), SIGTERM answered within a second, every sample sent
received (issue 12, point 3). The full 3 M-sample burst is tools/bench_burst.py."""

from __future__ import annotations

import importlib.util
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_burst", TOOLS / "bench_burst.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_burst_is_estimated_in_bounded_steps_and_sigterm_is_answered_at_once():
    r = _bench().burst(samples=1_000_000, per_frame=256, max_lag=0.5, rate=2e6)
    assert r["rc"] == 0, r["stderr"]
    assert "Traceback" not in r["stderr"]
    # every sample sent is received and counted: estimated or skipped, nothing lost
    assert r["samples_in"] == r["samples_sent"], r
    assert r["gaps"] == 0 and r["samples_lost"] == 0 and r["crc_failures"] == 0
    assert r["samples_behind"] > 0, r
    assert r["samples_used"] + r["samples_behind"] == r["samples_in"]
    assert r["outputs"] > 0
    # the estimate arrays of one step, not of the whole burst (1.8 GB before)
    assert r["rss_growth_kib"] < 100 * 1024, r
    # the summary within a second of SIGTERM, the process gone soon after
    assert r["summary_after_sigterm_s"] is not None and r["summary_after_sigterm_s"] < 1.0, r
    assert r["stop_after_sigterm_s"] < 1.5, r
    if r["samples_skipped_at_stop"]:
        assert "samples still queued were not estimated" in r["stderr"]
