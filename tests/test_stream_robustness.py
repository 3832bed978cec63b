"""Pipeline robustness (protocol maintainer's review): clamped outputs, unsupported protocol
versions, and the duplicate window on 16-bit CAN indices."""

import dataclasses
import math
import warnings

import numpy as np
import pytest

from accel_rt import sim
from accel_rt.estimation import WhiteNoise, WindowEstimator
from accel_rt.stream import Pipeline
from accel_rt.stream import pipeline as pipeline_mod
from firmware_protocol import (
    DecodeError,
    DeviceInfo,
    ErrorReason,
    HealthState,
    InfoFlags,
    OutputFlags,
    SampleBlock,
    SampleStatus,
)

OMEGA = 2 * np.pi * 5.0
K = 120
INFO = DeviceInfo(7, sample_interval_ns=1_000_000, flags=InfoFlags.BOOT)


@pytest.fixture(scope="module")
def est():
    return WindowEstimator(
        OMEGA,
        1e-3,
        K,
        noise=WhiteNoise(1e-6),
        xi=1e-3,
        basis="damped",
        compensation="refined",
        k_alpha=100.0,
    )


@pytest.fixture(scope="module")
def counts():
    rec = sim.simulate(
        600,
        1e-3,
        OMEGA,
        amplitude=np.deg2rad(2),
        phase=0.3,
        xi=1e-3,
        acceleration=9.80665,
        k_alpha=100.0,
        sigma_white=1e-6,
        lsb=1e-9,
        seed=4,
    )
    return np.rint(rec.angle / 1e-9).astype(np.int64)


def blocks(counts, start, stop, n=10):
    return [
        SampleBlock(i, tuple(int(c) for c in counts[i : min(i + n, stop)]), SampleStatus.VALID)
        for i in range(start, stop, n)
    ]


def _with_acceleration(r, values):
    acc = np.asarray(values, dtype=float)
    return dataclasses.replace(r, acceleration=np.resize(acc, r.acceleration.shape))


@pytest.mark.parametrize(
    "bad",
    [math.nan, math.inf, -math.inf, 1e11, -1e11, 9.3e9],
    ids=["nan", "inf", "-inf", "1e11", "-1e11", "just-over"],
)
def test_non_finite_or_out_of_range_estimate_is_clamped_with_fault(est, counts, bad):
    p = Pipeline(est)
    r = p.feed([INFO] + blocks(counts, 0, K + 3))
    assert len(r) == 4
    good = r.acceleration.copy()
    r = _with_acceleration(r, [good[0], bad, good[2], good[3]])
    frames = p.outputs(r)  # never raises (a value beyond int64 used to crash the host)
    assert frames[0].flags == OutputFlags.TRACKING and not frames[0].flags & OutputFlags.FAULT
    f = frames[1]
    assert f.flags & OutputFlags.FAULT
    if math.isnan(bad):
        assert f.acceleration_nms2 == 0
    elif bad > 0:
        assert f.acceleration_nms2 == 2**63 - 1
    else:
        assert f.acceleration_nms2 == -(2**63)
    assert frames[2].flags == OutputFlags.TRACKING
    assert p.stats.outputs_clamped == 1
    assert [x.sequence for x in frames] == [0, 1, 2, 3]


def test_largest_in_range_estimate_is_sent_exactly(est, counts):
    p = Pipeline(est)
    r = p.feed([INFO] + blocks(counts, 0, K))
    (f,) = p.outputs(_with_acceleration(r, [-9.2e9]))
    assert f.acceleration_nms2 == round(-9.2e18) and not f.flags & OutputFlags.FAULT


def _acc(nm: float) -> float:
    """An acceleration (m/s²) whose value in nm/s² (× 1e9) is the float nearest ``nm``
    from below."""
    x = nm / 1e9
    while x * 1e9 > nm:
        x = float(np.nextafter(x, -np.inf))
    return x


# NaN, ±inf, the int64 ends (2**63 - 1024 and 2**63 do not fit), far out, ordinary, halves
EDGES = [
    math.nan,
    math.inf,
    -math.inf,
    _acc(-(2.0**63)),
    _acc(2.0**63 - 2048),
    _acc(2.0**63 - 1024),
    _acc(2.0**63),
    1e11,
    -1e11,
    9.80665,
    -1.5e-9,
    2.5e-9,
]


def test_frames_and_bulk_flags_follow_one_rule(est, counts):
    """``outputs`` (the live frames) and ``output_flags`` (the replay's columns) agree on
    flags and clamp counts for every edge value, degraded and faulted windows included;
    values that fit are sent rounded half to even, the others clamped as the rule says."""
    from accel_rt.stream.framing import frame_fields

    p = Pipeline(est)
    r = p.feed([INFO] + blocks(counts, 0, K + len(EDGES) - 1))
    n = len(r)
    assert n == len(EDGES)
    rng = np.random.default_rng(3)
    r = dataclasses.replace(
        _with_acceleration(r, EDGES), missing=rng.integers(0, 3, n), fault=rng.random(n) < 0.5
    )
    a, b = Pipeline(est), Pipeline(est)
    frames = a.outputs(r)
    flags = b.output_flags(r)
    assert flags.tolist() == [f.flags for f in frames]
    assert a.stats.outputs_clamped == b.stats.outputs_clamped == 7
    assert a.framing.sequence == b.framing.sequence == n
    for f, acc, miss, fault in zip(frames, r.acceleration, r.missing, r.fault, strict=True):
        assert (f.acceleration_nms2, f.flags) == frame_fields(acc * 1e9, miss, fault)[:2]
        assert bool(f.flags & OutputFlags.GAP_DEGRADED) == bool(miss > 0)
        assert bool(f.flags & OutputFlags.TRACKING) == (miss == 0)
    sent = [f.acceleration_nms2 for f in frames]
    top = int(EDGES[4] * 1e9)
    assert 2**63 - 4096 <= top <= 2**63 - 2048
    assert sent == [
        0,
        2**63 - 1,
        -(2**63),
        -(2**63),
        top,
        2**63 - 1,
        2**63 - 1,
        2**63 - 1,
        -(2**63),
        9_806_650_000,
        -2,
        2,
    ]  # halves to even
    clamped = [True] * 3 + [False] * 2 + [True] * 4 + [False] * 3
    for f, c, fault in zip(frames, clamped, r.fault, strict=True):
        assert bool(f.flags & OutputFlags.FAULT) == (c or fault)


def test_restart_reasons_count_their_own_counter(est, counts):
    from accel_rt.stream.restarts import RestartReason

    p = Pipeline(est)
    p.feed([INFO] + blocks(counts, 0, 300))
    assert p.last_restart is RestartReason.INFO and p.stats.restarts_info == 1
    p.feed(blocks(counts, 400, 500))  # a gap of 100 > max_gap
    assert p.last_restart is RestartReason.GAP and p.stats.restarts_gap == 1
    p.link_restored()
    assert p.last_restart is RestartReason.LINK and p.stats.restarts_link == 1
    p.skip(blocks(counts, 500, 520))  # behind: counted in restarts only
    assert p.last_restart is RestartReason.BEHIND and RestartReason.BEHIND.counter is None
    assert p.stats.restarts == 4
    assert {r.counter for r in RestartReason} - {None} <= set(p.stats.as_dict())


def test_a_merged_run_on_a_larger_ring_equals_the_frames_one_by_one(est, counts):
    """``Pipeline(capacity=…)`` with ``feed_merged`` (the fast replay) gives the estimates
    and counters of the default pipeline fed frame by frame; the duplicate window is the
    default ring's."""
    from accel_rt.replay.decode import make_block

    live = Pipeline(est)
    r_live = live.feed([INFO] + blocks(counts, 0, 600))
    big = Pipeline(est, capacity=est.window + 5000)
    assert big.sliding.ring.capacity > live.sliding.ring.capacity
    assert big.dup_window == live.dup_window == live.sliding.ring.capacity
    big.feed([INFO])
    r_big = big.feed_merged(make_block(0, counts[:600].astype(np.int64), 1), 0.0, 60)
    assert big.stats.as_dict() == live.stats.as_dict()
    for f in ("index", "acceleration", "sigma_acceleration", "missing"):
        assert np.array_equal(getattr(r_big, f), getattr(r_live, f)), f


def test_silent_at_a_given_time(est, counts):
    p = Pipeline(est, clock=lambda: 0.0)
    assert not p.silent(100.0)  # nothing received yet
    p.feed([INFO] + blocks(counts, 0, 20), 5.0)
    assert not p.silent(5.05) and p.silent(5.2)  # ≥ 100 ms: 3 × 10 ms frames is less
    assert p.silent() is False  # the clock says 0.0


def test_unsupported_version_forgets_the_device_info(est, counts):
    p = Pipeline(est)
    p.feed([INFO] + blocks(counts, 0, 300))
    assert p.state == HealthState.TRACKING and p.info is not None
    ev = DecodeError(ErrorReason.UNSUPPORTED_VERSION, 20, "version 9")
    p.feed([ev] + blocks(counts, 300, 400))
    assert p.info is None and p.state == HealthState.INIT
    assert p.stats.unsupported_version == 1
    assert p.stats.samples_before_info == 100  # discarded until a new DeviceInfo
    assert p.stats.as_dict()["unsupported_version"] == 1  # in the summary/health info
    r = p.feed([DeviceInfo(7, 1_000_000, flags=InfoFlags.BOOT)] + blocks(counts, 0, 200))
    assert p.info is not None and len(r) == 200 - K + 1
    # other decode errors keep the DeviceInfo
    p.feed([DecodeError(ErrorReason.BAD_CRC, 20, "crc")])
    assert p.info is not None and p.stats.unsupported_version == 1


def test_unsupported_version_before_any_info_is_counted(est):
    p = Pipeline(est)
    p.feed([DecodeError(ErrorReason.UNSUPPORTED_VERSION, 20, "v2")])
    assert p.stats.unsupported_version == 1 and p.state == HealthState.INIT


def test_runtime_info_shows_unsupported_version(est):
    from accel_rt.interfaces import SourceBase
    from accel_rt.stream.runtime import Runtime

    class Src(SourceBase):
        def link_stats(self):
            return {}

        def decoder_stats(self):
            return {}

    p = Pipeline(est)
    p.feed([DecodeError(ErrorReason.UNSUPPORTED_VERSION, 20, "v2")])
    assert Runtime(Src(), p).info()["unsupported_version"] == 1


def test_large_duplicate_window_on_can_warns_once(est, monkeypatch):
    monkeypatch.setattr(pipeline_mod, "_warned_dup_window", False)
    with pytest.warns(RuntimeWarning, match="restart can no longer be seen") as rec:
        Pipeline(est, index_bits=16, dup_window=32768)
        Pipeline(est, index_bits=16, dup_window=40000)
    assert len([w for w in rec if "duplicate window" in str(w.message)]) == 1
    msg = str(rec[0].message)
    assert "32768" in msg and "16-bit" in msg


@pytest.mark.parametrize("bits,window", [(16, 32767), (16, None), (32, 40000)])
def test_no_warning_below_half_the_index_range(est, monkeypatch, bits, window):
    monkeypatch.setattr(pipeline_mod, "_warned_dup_window", False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Pipeline(est, index_bits=bits, dup_window=window)
