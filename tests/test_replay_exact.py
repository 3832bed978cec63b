"""Capture → replay: the live loop's estimates, flags and counters, bit for bit, by the exact
path and by the bulk path, however the live loop happened to batch its reads."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from accel_rt.config import from_dict, load_config
from accel_rt.drivers import SerialCapture
from accel_rt.interfaces import SinkBase, SourceBase
from accel_rt.replay import ReplayOptions, replay_file, synth
from accel_rt.stream import Pipeline
from accel_rt.stream.runtime import Runtime
from firmware_protocol import SerialDecoder, encode_serial

FLOATS = ("alpha_h", "alpha_0h", "acceleration", "sigma_acceleration", "amplitude", "delta_alpha_h")


def _config(tmp_path):
    text = "[estimator]\nwindow = 400\nmax_gap = 20\n"
    p = tmp_path / "inst.toml"
    p.write_text(text)
    return str(p)


def _chunks(seed=3, n=6000):
    cfg = load_config(None)
    counts, dt = synth.angles(n, seed=seed, config=cfg)
    status = np.ones(n, np.int64)
    status[3000:3012] = 0  # invalid samples (masked)
    status[4500:4503] = 5  # SENSOR_FAULT
    units = synth.frames(counts, dt, 10, status=status)
    del units[200]  # a lost frame: a gap of 10 samples
    chunks = []
    for k, (_, fr) in enumerate(units):
        data = b"".join(encode_serial(f) for f in fr)
        if k == 120:
            data = b"\x13\x37garbage" + data
        if k == 300:
            data = bytearray(data)
            data[30] ^= 0x40  # a bit flip: bad CRC
            data = bytes(data)
        chunks.append(data)
    return chunks


class _LockstepSerial(SourceBase):
    """A serial source that hands over the next recorded read only once the pipeline has
    decoded the previous one, so each read is one live batch, as when the loop keeps up."""

    index_bits = 32
    kind = "serial"

    def __init__(self, chunks, on_end) -> None:
        self.chunks = list(chunks)
        self.dec = SerialDecoder()
        self.ready = threading.Event()
        self.ready.set()
        self.on_end = on_end

    def open(self):
        pass

    def close(self):
        pass

    def read(self):
        if not self.ready.wait(5.0):
            raise AssertionError("pipeline stalled")
        if not self.chunks:
            self.on_end()
            return b""
        self.ready.clear()
        return self.chunks.pop(0)

    def decode(self, chunk):
        out = list(self.dec.feed(chunk))
        self.ready.set()
        return out

    def link_stats(self):
        return {"frames_ok": self.dec.stats.frames_ok}

    def decoder_stats(self):
        return self.dec.stats.as_dict()


class _BurstSerial(_LockstepSerial):
    """Reads as fast as the reader thread can take them: the live loop drains whatever
    has queued up, so its batches hold many reads, cut wherever the threads happened to
    be (not reproducible, and not in the capture)."""

    def read(self):
        if not self.chunks:
            self.on_end()
            return b""
        k = len(self.chunks) % 3 + 1  # uneven reads: 1–3 recorded chunks each
        data = b"".join(self.chunks[:k])
        del self.chunks[:k]
        return data

    def decode(self, chunk):
        return list(self.dec.feed(chunk))


class _Sink(SinkBase):
    def __init__(self):
        self.parts = []

    def publish(self, frames, est, t):
        self.parts.append((est, [f.flags for f in frames]))


def _live(tmp_path, cfg_path, source=_LockstepSerial):
    cfg = load_config(cfg_path)
    est = cfg.build_estimator()
    pipe = Pipeline(
        est,
        hop=cfg.estimator.hop,
        max_gap=cfg.estimator.max_gap,
        index_bits=32,
        require_info=True,
        angle_lsb=cfg.instrument.angle_lsb,
    )
    cap_path = tmp_path / "live.artcap"
    cap = SerialCapture(cap_path)
    sink = _Sink()
    rt = None
    src = source(_chunks(), lambda: rt.stop())
    rt = Runtime(src, pipe, [sink], cap, health_period=0.5, log=lambda m: None)
    rt.run()
    if source is _BurstSerial:  # the live loop did batch several reads per step
        assert len(sink.parts) < rt.chunks / 2, (len(sink.parts), rt.chunks)
    idx = np.concatenate([p[0].index for p in sink.parts])
    cols = {f: np.concatenate([getattr(p[0], f) for p in sink.parts]) for f in FLOATS}
    flags = np.concatenate([np.asarray(p[1]) for p in sink.parts])
    return cap_path, idx, cols, flags, pipe


@pytest.fixture(scope="module", params=[_LockstepSerial, _BurstSerial], ids=["lockstep", "burst"])
def live(tmp_path_factory, request):
    tmp = tmp_path_factory.mktemp("live")
    cfg = _config(tmp)
    return (cfg, *_live(tmp, cfg, request.param))


def test_exact_replay_is_bit_identical_to_the_live_run(live):
    cfg, cap, idx, cols, flags, pipe = live
    r = replay_file(cap, ReplayOptions(config=cfg, exact=True))
    assert idx.size > 4000
    assert np.array_equal(r.columns["sample_index"], idx)
    assert np.array_equal(r.columns["flags"], flags)
    for f in FLOATS:
        assert np.array_equal(r.columns[f], cols[f]), f  # bit for bit
    # and the counters are the live ones
    s = r.summary["pipeline"]
    for k in (
        "samples_in",
        "samples_used",
        "samples_invalid",
        "gaps",
        "gaps_masked",
        "restarts",
        "windows",
        "windows_degraded",
        "decode_errors",
    ):
        assert s[k] == pipe.stats.as_dict()[k], k
    assert r.summary["gaps"] == pipe.tracker.gaps == 2  # the lost frame, the bad-CRC one
    assert r.summary["skipped"]["bad_crc"] == 1


def test_fast_replay_is_bit_identical_to_the_live_run(live):
    cfg, cap, idx, cols, flags, pipe = live
    r = replay_file(cap, ReplayOptions(config=cfg))
    assert np.array_equal(r.columns["sample_index"], idx)
    assert np.array_equal(r.columns["flags"], flags)
    assert np.array_equal(r.columns["missing"] > 0, (flags & 4) > 0)
    for f in FLOATS:
        assert np.array_equal(r.columns[f], cols[f]), f  # bit for bit
    assert r.summary["pipeline"] == pipe.stats.as_dict()  # every counter
    assert r.summary["gaps"] == 2 and r.summary["samples_lost"] == 20
    assert r.summary["flags"]["fault"] > 0 and r.summary["flags"]["gap_degraded"] > 0


def test_can_capture_fast_equals_exact(tmp_path):
    import can

    cfg = from_dict({"estimator": {"window": 300, "max_gap": 20}})
    p = tmp_path / "cfg.toml"
    p.write_text(cfg.to_toml())
    n = 40000  # runs longer than half the 16-bit index range between the DeviceInfos
    counts, dt = synth.angles(n, seed=5)
    status = np.ones(n, np.int64)
    status[2000:2005] = 0
    units = synth.frames(counts, dt, 1, status=status, mask=0xFFFF)
    del units[1500:1504]  # gap
    extra = [
        can.Message(timestamp=units[10][0], is_error_frame=True),
        can.Message(
            timestamp=units[11][0], arbitration_id=0x100, is_remote_frame=True, is_extended_id=False
        ),
        can.Message(timestamp=units[12][0], arbitration_id=0x6A9, is_fd=True, data=bytes(64)),
        can.Message(
            timestamp=units[13][0], arbitration_id=0x100, data=bytes(8), is_extended_id=False
        ),  # ours, bad E2E CRC
        can.Message(timestamp=units[14][0], arbitration_id=0x321, data=b"12"),
    ]
    f = tmp_path / "cap.blf"
    synth.write_can_capture(f, units, extra=extra)
    fast = replay_file(f, ReplayOptions(config=str(p)))
    exact = replay_file(f, ReplayOptions(config=str(p), exact=True))
    for k in ("sample_index", "flags", "missing", "time"):
        assert np.array_equal(fast.columns[k], exact.columns[k]), k
    for k in FLOATS:
        assert np.array_equal(fast.columns[k], exact.columns[k]), k
    assert (
        fast.summary["skipped"]
        == exact.summary["skipped"]
        == {"bad_crc": 1, "error_frame": 1, "fd_foreign": 1, "foreign_id": 1, "remote_frame": 1}
    )
    for k in ("frames_ok", "samples_ok", "bad_crc", "counter_jumps", "foreign_ids", "messages_in"):
        assert fast.summary["decoder"][k] == exact.summary["decoder"][k], k
    assert fast.summary["gaps"] == exact.summary["gaps"] == 1
    assert fast.summary["samples_lost"] == 4
    assert fast.summary["pipeline"] == exact.summary["pipeline"]  # every counter
    assert fast.summary["pipeline"]["restarts"] == 1  # the start (the 4-sample gap is masked)
    assert fast.summary["pipeline"]["info_frames"] > 30


class _DroppingSerial(_BurstSerial):
    """Loses the port once mid-stream (the reads in flight are lost with it) and comes back
    on the first reopen: the live window restarts there, the capture records it."""

    def __init__(self, chunks, on_end) -> None:
        super().__init__(chunks, on_end)
        self.reads = 0
        self.down = False

    def open(self):
        if self.down:
            self.down = False
            del self.chunks[:1]  # a frame sent while the port was gone (a gap ≤ max_gap:
            # without the recorded event a replay would mask it instead of restarting)

    def read(self):
        self.reads += 1
        if self.reads == 150:
            self.down = True
            from accel_rt.drivers import LinkError

            raise LinkError("device reports readiness to read but returned no data")
        return super().read()


def test_link_loss_is_in_the_capture_and_replays_bit_identical(tmp_path):
    from accel_rt.drivers.capture import read_capture

    cfg = _config(tmp_path)
    cap, idx, cols, flags, pipe = _live(tmp_path, cfg, _DroppingSerial)
    assert pipe.stats.restarts_link == 1
    data_records = sum(1 for _ in read_capture(cap))
    for exact in (False, True):
        r = replay_file(cap, ReplayOptions(config=cfg, exact=exact))
        assert r.summary["pipeline"]["restarts_link"] == 1
        assert r.summary["records"] == data_records
        assert np.array_equal(r.columns["sample_index"], idx)
        assert np.array_equal(r.columns["flags"], flags)
        for f in FLOATS:
            assert np.array_equal(r.columns[f], cols[f]), (exact, f)
        for k in ("samples_in", "gaps", "restarts", "windows", "windows_degraded"):
            assert r.summary["pipeline"][k] == pipe.stats.as_dict()[k], (exact, k)
