"""Pipeline policy: gaps masked or restarting, duplicates/out-of-order, resets, status,
16-bit wrap, health and output frames."""

import numpy as np
import pytest

from accel_rt import sim
from accel_rt.estimation import AR1Noise, WhiteNoise, WindowEstimator
from accel_rt.stream import Pipeline as _Pipeline
from accel_rt.stream import Samples
from firmware_protocol import (
    DecodeError,
    DeviceInfo,
    ErrorReason,
    HealthState,
    InfoFlags,
    Output,
    OutputFlags,
    SampleBlock,
    SampleStatus,
)


def Pipeline(*args, clock=lambda: 0.0, **kw):  # noqa: N802 - stands in for the class
    """A pipeline on a fixed clock unless a test gives one: its state is not a matter of how
    long a feed took (NO_DATA after 100 ms of wall time, reached on a loaded machine)."""
    return _Pipeline(*args, clock=clock, **kw)


OMEGA = 2 * np.pi * 5.0
K = 120


@pytest.fixture(scope="module")
def est():
    return WindowEstimator(
        OMEGA,
        1e-3,
        K,
        noise=WhiteNoise(1e-6) + AR1Noise(5e-7, 0.95),
        xi=1e-3,
        basis="damped",
        compensation="refined",
        k_alpha=100.0,
    )


@pytest.fixture(scope="module")
def counts():
    rec = sim.simulate(
        3000,
        1e-3,
        OMEGA,
        amplitude=np.deg2rad(2),
        phase=0.3,
        xi=1e-3,
        acceleration=9.80665,
        k_alpha=100.0,
        sigma_white=1e-6,
        sigma_ar1=5e-7,
        rho=0.95,
        lsb=1e-9,
        seed=4,
    )
    return np.rint(rec.angle / 1e-9).astype(np.int64)


INFO = DeviceInfo(7, sample_interval_ns=1_000_000, flags=InfoFlags.BOOT)


def blocks(counts, start, stop, n=10, status=SampleStatus.VALID, bits=32):
    return [
        SampleBlock(
            (i) & ((1 << bits) - 1), tuple(int(c) for c in counts[i : min(i + n, stop)]), status
        )
        for i in range(start, stop, n)
    ]


def test_contiguous_stream_equals_batch(est, counts):
    p = Pipeline(est)
    r = p.feed([INFO] + blocks(counts, 0, 3000))
    full = est.process(counts * 1e-9)
    np.testing.assert_allclose(r.acceleration, full.acceleration, atol=1e-12, rtol=0)
    assert p.state == HealthState.TRACKING
    outs = p.outputs(r)
    assert [o.sequence for o in outs[:3]] == [0, 1, 2]
    assert outs[0].sample_index == K - 1 and outs[-1].sample_index == 2999
    assert all(o.flags == OutputFlags.TRACKING for o in outs)
    assert outs[5].acceleration_nms2 == int(np.rint(full.acceleration[5] * 1e9))


def test_samples_before_device_info_are_discarded(est, counts):
    p = Pipeline(est)
    p.feed(blocks(counts, 0, 100))
    assert p.state == HealthState.INIT and p.stats.samples_before_info == 100
    r = p.feed([DeviceInfo(7, 1_000_000, next_sample_index=100)] + blocks(counts, 100, 400))
    assert len(r) == 300 - K + 1
    np.testing.assert_allclose(
        r.acceleration, est.process(counts[100:400] * 1e-9).acceleration, atol=1e-12, rtol=0
    )


def test_short_gap_masked_and_flagged(est, counts):
    p = Pipeline(est, max_gap=10)
    items = [INFO] + [b for b in blocks(counts, 0, 1000) if b.first_index != 500]
    r = p.feed(items)
    assert p.stats.gaps == 1 and p.stats.samples_lost == 10 and p.stats.gaps_masked == 1
    assert p.stats.restarts == 1  # only the initial DeviceInfo
    assert len(r) == 1000 - K + 1  # no window lost
    deg = r.missing > 0
    assert deg.sum() == K + 10 - 1 and r.missing.max() == 10
    outs = p.outputs(r)
    flagged = [bool(o.flags & OutputFlags.GAP_DEGRADED) for o in outs]
    assert flagged == deg.tolist()
    assert np.all(r.sigma_acceleration[deg] > r.sigma_acceleration[~deg][0])
    full = est.process(counts[:1000] * 1e-9)
    np.testing.assert_allclose(r.acceleration[~deg], full.acceleration[~deg], atol=1e-12, rtol=0)
    # masked estimates stay close to the truth of the clean ones
    assert np.max(np.abs(r.acceleration[deg] - full.acceleration[deg])) < 1e-3


def test_long_gap_restarts_window(est, counts):
    p = Pipeline(est, max_gap=5)
    items = [INFO] + [b for b in blocks(counts, 0, 1000) if b.first_index != 500]
    r = p.feed(items)
    assert p.stats.restarts_gap == 1 and p.stats.gaps_masked == 0
    assert len(r) == (500 - K + 1) + (490 - K + 1)
    assert not r.missing.any()
    second = r.index >= 510
    np.testing.assert_allclose(
        r.acceleration[second],
        est.process(counts[510:1000] * 1e-9).acceleration,
        atol=1e-12,
        rtol=0,
    )


def test_duplicates_out_of_order_and_overlap(est, counts):
    p = Pipeline(est, max_gap=20)
    b = blocks(counts, 0, 600)
    late = b[30]
    items = [INFO] + b[:30] + b[31:40] + [late, b[35], b[36]] + b[40:]
    # after b[19] (ends at 200): 5 samples overlap, and b[20] becomes a duplicate
    items.insert(21, SampleBlock(195, tuple(int(c) for c in counts[195:210])))
    r = p.feed(items)
    assert p.stats.out_of_order == 1 and p.stats.duplicates == 3
    assert p.stats.overlap_samples == 5
    assert p.health().duplicates == 4
    assert len(r) == 600 - K + 1


def test_counter_reset_and_boot_restart(est, counts):
    p = Pipeline(est, dup_window=300)
    p.feed([INFO] + blocks(counts, 0, 1000))
    # device restarts silently: index back to 0
    p.feed(blocks(counts, 0, 200))
    assert p.stats.resets == 1 and p.stats.restarts_reset == 1
    p.feed([DeviceInfo(7, 1_000_000, flags=InfoFlags.BOOT)] + blocks(counts, 0, 300))
    assert p.stats.resets == 2 and p.stats.restarts_info == 2
    # a periodic DeviceInfo consistent with the stream does not restart
    p.feed([DeviceInfo(7, 1_000_000, next_sample_index=300)] + blocks(counts, 300, 400))
    assert p.stats.restarts == 3
    assert p.health().resets == 2


def test_invalid_status_is_missing_and_long_runs_restart(est, counts):
    p = Pipeline(est, max_gap=10)
    items = [INFO]
    for b in blocks(counts, 0, 1000, n=5):
        st = SampleStatus.VALID | SampleStatus.SATURATED if 400 <= b.first_index < 405 else b.status
        st = 0 if 700 <= b.first_index < 720 else st  # 20 samples not VALID: > max_gap
        items.append(SampleBlock(b.first_index, b.angles, st))
    r = p.feed(items)
    assert p.stats.samples_invalid == 25
    assert p.stats.restarts_invalid == 1
    # 700..709 were masked while the run was still ≤ max_gap; at 715 it passed it
    assert r.missing.max() == 10
    assert len(r) == (710 - K + 1) + (280 - K + 1)


def test_sensor_fault_flags_outputs(est, counts):
    p = Pipeline(est)
    r = p.feed([INFO] + blocks(counts, 0, 300))
    r2 = p.feed([SampleBlock(300, (1, 2, 3), SampleStatus.VALID | SampleStatus.SENSOR_FAULT)])
    assert p.state == HealthState.FAULT
    assert all(o.flags & OutputFlags.FAULT for o in p.outputs(r2))
    assert len(r) and p.stats.samples_invalid == 3


def test_16_bit_index_wraps_on_can(est, counts):
    p = Pipeline(est, index_bits=16)
    x = np.tile(counts, 30)[:70000]
    items = [DeviceInfo(7, 1_000_000, next_sample_index=0)]
    items += [
        SampleBlock(i & 0xFFFF, tuple(int(c) for c in x[i : i + 14])) for i in range(0, x.size, 14)
    ]
    r = p.feed(items)
    assert len(r) == x.size - K + 1 and p.stats.gaps == 0 and p.stats.restarts == 1
    assert r.index[-1] == x.size - 1  # unwrapped
    assert p.outputs(r)[-1].sample_index == x.size - 1


def test_samples_without_info_dbc_style(est, counts):
    p = Pipeline(est, require_info=False)
    r = p.feed([Samples(None, counts[i : i + 1] * 1e-9) for i in range(400)])
    assert len(r) == 400 - K + 1
    r = p.feed([Samples(None, np.array([np.nan]))])
    assert p.stats.samples_invalid == 1 and r.missing[-1] == 1


def test_health_frame_and_decode_errors(est, counts):
    p = Pipeline(est)
    p.feed([INFO, DecodeError(ErrorReason.BAD_CRC, 10), Output(0, 0, 0, 0.0, 0.0)])
    assert p.stats.decode_errors == 1 and p.stats.other_frames == 1
    h = p.health({"frames_ok": 5, "crc_failures": 2, "resyncs": 1})
    assert (h.state, h.frames_ok, h.crc_failures, h.resyncs) == (HealthState.WARMING_UP, 5, 2, 1)


def test_rate_and_jitter(est, counts):
    t = [0.0]
    p = Pipeline(est, clock=lambda: t[0])
    p.end_period(0.0)
    for k, b in enumerate([INFO] + blocks(counts, 0, 1000)):
        t[0] = k * 0.010 + (0.002 if k % 2 else 0.0)
        p.feed([b], t[0])
    p.end_period(t[0])
    assert p.rate_hz == pytest.approx(1000.0, rel=0.05)
    assert p.jitter_rms == pytest.approx(0.002, rel=0.05)  # ±2 ms arrival alternation


def test_single_sample_frames_scalar_path_equals_batch_k2000():
    from accel_rt.config import DEFAULT

    est = DEFAULT.build_estimator()  # K = 2000, white + AR(1), refined compensation
    rec = sim.simulate(
        3000,
        1e-3,
        DEFAULT.instrument.omega,
        amplitude=np.deg2rad(2),
        phase=0.3,
        xi=1e-3,
        acceleration=9.80665,
        k_alpha=100.0,
        sigma_white=1e-6,
        sigma_ar1=5e-7,
        rho=0.95,
        lsb=1e-9,
        seed=8,
    )
    counts = np.rint(rec.angle / 1e-9).astype(np.int64)
    p = Pipeline(est)

    parts = [p.feed([INFO])]
    parts += [p.feed([SampleBlock(i, (int(counts[i]),))]) for i in range(counts.size)]
    acc = np.concatenate([r.acceleration for r in parts if len(r)])
    full = est.process(counts * 1e-9)
    np.testing.assert_allclose(acc, full.acceleration, rtol=0, atol=1e-12)
    r = parts[-1]
    np.testing.assert_allclose(r.delta_alpha_h, full.delta_alpha_h[-1:], rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.amplitude, full.amplitude[-1:], rtol=0, atol=1e-15)
