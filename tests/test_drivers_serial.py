"""Serial source over real pseudo-terminals: live output ≡ batch, publishing back on the
port, faults counted in health frames, capture complete, reconnect after unplug."""

import os
import threading
import time

import numpy as np
import pytest

from accel_rt import sim
from accel_rt.config import from_dict
from accel_rt.drivers import SerialCapture, SerialPublisher, SerialSource, read_capture
from accel_rt.emulator import raw_pty
from accel_rt.stream import Pipeline
from accel_rt.stream.runtime import Runtime
from firmware_protocol import (
    DeviceInfo,
    Health,
    InfoFlags,
    Output,
    Request,
    SampleBlock,
    SerialDecoder,
    encode_serial,
)

K = 200
CFG = from_dict({"estimator": {"window": K, "compensation": "paper"}}, "test")


def angles(n, seed=2):
    rec = sim.simulate(
        n,
        1e-3,
        CFG.instrument.omega,
        amplitude=np.deg2rad(2),
        phase=0.3,
        xi=1e-3,
        acceleration=9.80665,
        k_alpha=100.0,
        sigma_white=1e-6,
        sigma_ar1=5e-7,
        rho=0.95,
        lsb=1e-9,
        seed=seed,
    )
    return np.rint(rec.angle / 1e-9).astype(np.int64)


def wire(counts, start, stop, n=10):
    return [
        encode_serial(SampleBlock(i, tuple(int(c) for c in counts[i : min(i + n, stop)]), 1))
        for i in range(start, stop, n)
    ]


class DeviceSide:
    """Reads the master: collects what the host publishes."""

    def __init__(self, master):
        self.master = master
        self.frames = []
        self.dec = SerialDecoder()
        self._stop = False
        self.t = threading.Thread(target=self._loop, daemon=True)
        self.t.start()

    def _loop(self):
        import select

        while not self._stop:
            r, _, _ = select.select([self.master], [], [], 0.05)
            if not r:
                continue
            try:
                data = os.read(self.master, 65536)
            except OSError:
                return
            self.frames += [f for f in self.dec.feed(data) if not hasattr(f, "reason")]

    def outputs(self):
        return [f for f in self.frames if isinstance(f, Output)]

    def wait_outputs(self, n, timeout=20.0):
        end = time.monotonic() + timeout
        while len(self.outputs()) < n and time.monotonic() < end:
            time.sleep(0.02)
        return self.outputs()

    def wait_request(self, timeout=20.0):
        """The host sends a Request once it has the port open (opening flushes input)."""
        end = time.monotonic() + timeout
        while not any(isinstance(f, Request) for f in self.frames) and time.monotonic() < end:
            time.sleep(0.01)

    def stop(self):
        self._stop = True
        self.t.join(1)


def write_all(master, chunks, pause_every=20, pause=0.002):
    for k, c in enumerate(chunks):
        os.write(master, c)
        if k % pause_every == pause_every - 1:
            time.sleep(pause)


def start_runtime(url, capture=None, **kw):
    est = CFG.build_estimator()
    src = SerialSource(url, timeout=0.01)
    pipe = Pipeline(est, hop=1, max_gap=CFG.estimator.max_gap)
    rt = Runtime(
        src,
        pipe,
        [SerialPublisher(src)],
        capture,
        health_period=0.2,
        backoff=(0.02, 0.2),
        log=lambda m: None,
        **kw,
    )
    th = threading.Thread(target=rt.run, daemon=True)
    th.start()
    return rt, th, est


def test_pty_live_equals_batch_with_faults_and_capture(tmp_path):
    master, slave, name = raw_pty()
    dev = DeviceSide(master)
    cap = SerialCapture(tmp_path / "in.artcap", max_bytes=3000)
    rt, th, est = start_runtime(name, cap)
    dev.wait_request()
    x = angles(1500)
    chunks = [encode_serial(DeviceInfo(9, 1_000_000, flags=InfoFlags.BOOT))] + wire(x, 0, 1500)
    # faults: garbage, a corrupted frame (its samples become a 10-sample gap), a duplicate
    bad = bytearray(chunks[61])
    bad[20] ^= 0x10
    chunks[61] = bytes(bad)
    chunks.insert(80, b"\x00\x13garbage")
    chunks.insert(100, chunks[98])
    write_all(master, chunks)
    outs = dev.wait_outputs(1500 - K + 1)
    time.sleep(0.3)
    rt.stop()
    th.join(5)
    dev.stop()
    assert len(outs) == 1500 - K + 1
    assert [o.sequence for o in outs] == list(range(len(outs)))
    full = est.process(x * 1e-9)
    degraded = np.array([bool(o.flags & 4) for o in outs])
    got = np.array([o.acceleration_nms2 for o in outs])
    want = np.rint(full.acceleration * 1e9).astype(np.int64)
    assert degraded.sum() == K + 10 - 1
    assert np.max(np.abs(got[~degraded] - want[~degraded])) <= 1
    health = [f for f in dev.frames if isinstance(f, Health)][-1]
    assert (health.gaps, health.samples_lost, health.duplicates) == (1, 10, 1)
    assert health.crc_failures == 1 and health.resyncs >= 2
    assert any(isinstance(f, Request) for f in dev.frames)  # the host asked for DeviceInfo
    # capture: every byte written, in order, over rotated files
    assert len(cap.files) > 1
    data = b"".join(d for p in cap.files for _, d in read_capture(p))
    assert data == b"".join(chunks)
    os.close(master)
    os.close(slave)


def test_pty_reconnect_after_unplug(tmp_path):
    link = tmp_path / "sensor"
    master, slave, name = raw_pty()
    os.symlink(name, link)
    dev = DeviceSide(master)
    rt, th, est = start_runtime(str(link))
    dev.wait_request()
    x = angles(1200)
    write_all(
        master, [encode_serial(DeviceInfo(9, 1_000_000, flags=InfoFlags.BOOT))] + wire(x, 0, 500)
    )
    assert len(dev.wait_outputs(500 - K + 1)) == 500 - K + 1
    # unplug: the port disappears; a new one appears under the same link
    dev.stop()
    os.close(master)
    os.close(slave)
    time.sleep(0.2)
    master, slave, name = raw_pty()
    tmp = tmp_path / "sensor.new"
    os.symlink(name, tmp)
    os.replace(tmp, link)
    dev = DeviceSide(master)
    end = time.monotonic() + 10
    while rt.reconnects < 1 and time.monotonic() < end:
        time.sleep(0.02)
    write_all(
        master,
        [encode_serial(DeviceInfo(9, 1_000_000, next_sample_index=500))] + wire(x, 500, 1200),
    )
    outs = dev.wait_outputs(700 - K + 1)
    time.sleep(0.2)
    rt.stop()
    th.join(5)
    dev.stop()
    assert rt.reconnects == 1 and rt.link_failures == 1
    assert rt.pipeline.stats.restarts_link == 1
    assert len(outs) == 700 - K + 1  # window restarted after the reconnect
    assert outs[0].sample_index == 500 + K - 1
    want = np.rint(est.process(x[500:1200] * 1e-9).acceleration * 1e9)
    assert np.max(np.abs(np.array([o.acceleration_nms2 for o in outs]) - want)) <= 1
    os.close(master)
    os.close(slave)


def test_serial_source_reads_what_is_waiting():
    master, slave, name = raw_pty()
    src = SerialSource(name, timeout=0.05)
    src.open()
    frame = encode_serial(SampleBlock(0, (1, 2, 3)))
    os.write(master, frame[:5])
    time.sleep(0.02)
    t0 = time.monotonic()
    got = src.read()
    assert got == frame[:5]  # what was waiting, not a whole frame
    assert time.monotonic() - t0 < 0.04  # no wait for the rest of the frame
    assert src.decode(got) == []
    t0 = time.monotonic()
    assert src.read() == b"" and time.monotonic() - t0 < 0.5  # short timeout when idle
    os.write(master, frame[5:])
    time.sleep(0.02)
    assert src.decode(src.read()) == [SampleBlock(0, (1, 2, 3))]
    src.close()
    with pytest.raises(Exception, match="cannot open serial port"):
        SerialSource("/dev/does-not-exist").open()
    os.close(master)
    os.close(slave)
