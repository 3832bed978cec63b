"""A single-sensor host on a protocol 1.2 link that carries several sensors: it serves
sensor 0 and counts the others' frames (never mixing their samples into its window)."""

import numpy as np

from accel_rt import sim
from accel_rt.estimation import WhiteNoise, WindowEstimator
from accel_rt.stream import Pipeline
from firmware_protocol import DeviceInfo, SampleBlock, SerialDecoder, encode_serial

OMEGA, DELTA0, K = 2 * np.pi * 5.0, 1e-3, 300


def _frames(angle, sensor, per=20):
    counts = np.rint(angle * 1e9).astype(np.int64).tolist()
    out = [encode_serial(DeviceInfo(1, 1_000_000, 1_000_000, sensor=sensor))]
    for i in range(0, len(counts), per):
        out.append(encode_serial(SampleBlock(i, counts[i : i + per], 1, sensor=sensor)))
    return out


def _run(stream: bytes):
    est = WindowEstimator(OMEGA, DELTA0, K, noise=WhiteNoise(1e-6), compensation="none")
    pipe = Pipeline(est, hop=25)
    r = pipe.feed(list(SerialDecoder().feed(stream)), 0.0)
    return pipe, r


def test_other_sensors_frames_are_counted_not_estimated():
    a = sim.simulate(3000, DELTA0, OMEGA, amplitude=0.01, phase=0.2, acceleration=0.3,
                     k_alpha=1.0, sigma_white=1e-6, seed=1).angle  # fmt: skip
    b = sim.simulate(3000, DELTA0, OMEGA * 1.03, amplitude=0.02, phase=1.0, acceleration=-0.5,
                     k_alpha=1.0, sigma_white=1e-6, seed=2).angle  # fmt: skip
    fa, fb = _frames(a, 0), _frames(b, 1)
    mixed = b"".join(x for pair in zip(fa, fb, strict=True) for x in pair)
    alone_pipe, alone = _run(b"".join(fa))
    pipe, r = _run(mixed)
    assert pipe.stats.other_sensor_frames == len(fb)  # every frame of sensor 1, no more
    assert alone_pipe.stats.other_sensor_frames == 0
    assert pipe.stats.samples_in == alone_pipe.stats.samples_in == a.size
    assert pipe.stats.gaps == 0 and pipe.stats.duplicates == 0
    assert np.array_equal(r.index, alone.index)
    assert np.array_equal(r.alpha_h, alone.alpha_h)  # sensor 1's samples never entered
