"""Long recordings end to end: rotated captures (serial and CAN) replay as one recording,
bit for bit the live run; concatenated pieces, pieces alone, missing pieces; the live
run's skipped reads and silence flushes; damaged and truncated captures of every version."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from accel_rt.cli import main
from accel_rt.config import from_dict, load_config
from accel_rt.drivers.capture import (
    CAPTURE_MAGIC,
    CanCapture,
    SerialCapture,
    read_capture,
    scan_capture,
)
from accel_rt.interfaces import SinkBase, SourceBase
from accel_rt.replay import ReplayOptions, expand_inputs, replay_file, synth
from accel_rt.stream import Pipeline
from accel_rt.stream.runtime import Runtime
from firmware_protocol import CanLayout, SerialDecoder, encode_serial
from firmware_protocol.can_codec import INFO_IDENTITY, INFO_SCALE, INFO_TIMING

FLOATS = ("alpha_h", "alpha_0h", "acceleration", "sigma_acceleration", "amplitude", "delta_alpha_h")


def _config(tmp_path, window=400):
    p = tmp_path / "inst.toml"
    p.write_text(f"[estimator]\nwindow = {window}\nmax_gap = 20\n")
    return str(p)


def _chunks(n=6000, seed=3, info_period=1.0):
    cfg = load_config(None)
    counts, dt = synth.angles(n, seed=seed, config=cfg)
    units = synth.frames(counts, dt, 10, info_period=info_period)
    del units[200]  # a lost frame: a gap of 10 samples
    return [b"".join(encode_serial(f) for f in fr) for _, fr in units]


class _Source(SourceBase):
    """Hands the recorded reads to the reader thread as fast as it takes them (several
    per live batch), with the live source's decoder API; optional hooks make the
    estimator lag (``slow``: {read number: seconds of sleep in decode}) or the line go
    silent after a cut-off frame (``stall``: {read number: seconds})."""

    index_bits = 32
    kind = "serial"

    def __init__(self, chunks, on_end, slow=None, stall=None, pace=0.0) -> None:
        self.chunks = list(chunks)
        self.pace = pace
        self.dec = SerialDecoder()
        self.on_end = on_end
        self.slow = slow or {}
        self.stall = stall or {}
        self.reads = 0
        self.decodes = 0

    def open(self):
        pass

    def close(self):
        pass

    def read(self):
        if not self.chunks:
            self.on_end()
            return b""
        self.reads += 1
        if self.pace:
            time.sleep(self.pace)
        if self.reads in self.stall:
            time.sleep(self.stall[self.reads])
        return self.chunks.pop(0)

    def decode(self, chunk):
        self.decodes += 1
        if self.decodes in self.slow:
            time.sleep(self.slow[self.decodes])
        return list(self.dec.feed(chunk))

    def flush_decoder(self):
        return list(self.dec.flush())

    def decoder_buffered(self):
        return self.dec.buffered

    def reset_decoder(self):
        self.dec.reset()

    def link_stats(self):
        return {"frames_ok": self.dec.stats.frames_ok}

    def decoder_stats(self):
        return self.dec.stats.as_dict()


class _Sink(SinkBase):
    def __init__(self):
        self.parts = []

    def publish(self, frames, est, t):
        self.parts.append((est, [f.flags for f in frames], np.asarray(t, float)))


def _live(tmp_path, cfg_path, chunks, *, max_bytes=None, max_lag=2.0, stop_budget=0.15, **hooks):
    cfg = load_config(cfg_path)
    pipe = Pipeline(
        cfg.build_estimator(),
        hop=cfg.estimator.hop,
        max_gap=cfg.estimator.max_gap,
        index_bits=32,
        require_info=True,
        angle_lsb=cfg.instrument.angle_lsb,
    )
    d = tmp_path / "rec"
    d.mkdir()
    cap = SerialCapture(d / "c.artcap", max_bytes)
    sink = _Sink()
    rt = None
    src = _Source(chunks, lambda: rt.stop(), **hooks)
    rt = Runtime(
        src,
        pipe,
        [sink],
        cap,
        health_period=0.5,
        max_lag=max_lag,
        stop_budget=stop_budget,
        log=lambda m: None,
    )
    rt.run()
    live = {
        "sample_index": np.concatenate([p[0].index for p in sink.parts]),
        "flags": np.concatenate([np.asarray(p[1]) for p in sink.parts]),
        "time": np.concatenate([p[2] for p in sink.parts]),
    }
    for f in FLOATS:
        live[f] = np.concatenate([getattr(p[0], f) for p in sink.parts])
    return cap, live, pipe, src


def _same(r, live, what=""):
    for k, v in live.items():
        assert np.array_equal(r.columns[k], v), (what, k)  # bit for bit


@pytest.fixture(scope="module")
def rotated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rot")
    cfg = _config(tmp)
    # nothing skipped, however loaded the machine: not mid-run (max_lag), and not at the
    # stop the source's end asks for while the reader is ahead of the estimator
    # (stop_budget; a fresh-clone CI estimated 2701 of 5590 samples with the default)
    cap, live, pipe, _ = _live(
        tmp, cfg, _chunks(info_period=1e9), max_bytes=8000, max_lag=1e6, stop_budget=1e6
    )
    assert pipe.stats.samples_behind == 0
    return tmp, cfg, cap, live, pipe


def test_a_rotated_capture_replays_as_one_recording_bit_for_bit(rotated):
    tmp, cfg, cap, live, pipe = rotated
    assert len(cap.files) >= 4
    assert [p.name for p in cap.files[:3]] == ["c.artcap", "c.000001.artcap", "c.000002.artcap"]
    assert cap.records == sum(1 for p in cap.files for _ in read_capture(p))
    assert live["sample_index"].size > 4000
    for exact in (False, True):
        r = replay_file(cap.files[0], ReplayOptions(config=cfg, exact=exact))
        _same(r, live, exact)
        assert r.summary["records"] == cap.records
        assert r.summary["pieces"] == [p.name for p in cap.files]
        assert r.summary["defects"] == []
        for k, v in pipe.stats.as_dict().items():
            if exact and k == "blocks":
                continue
            assert r.summary["pipeline"][k] == v, (exact, k)
    # a folder holds one recording, named by its first piece
    assert expand_inputs([cap.files[0].parent]) == [cap.files[0]]


def test_concatenated_pieces_replay_as_the_recording(rotated):
    tmp, cfg, cap, live, _ = rotated
    cat = tmp / "cat.artcap"
    cat.write_bytes(b"".join(p.read_bytes() for p in cap.files))
    r = replay_file(cat, ReplayOptions(config=cfg))
    _same(r, live)
    assert r.summary["defects"] == []


def test_each_piece_replays_alone_from_its_carried_deviceinfo(rotated):
    tmp, cfg, cap, live, pipe = rotated
    # the sensor announced itself once, in the first piece; every later piece starts
    # with a CONTEXT record holding that DeviceInfo
    for p in cap.files[1:-1]:
        s = scan_capture(p.read_bytes(), p.name)
        assert [e[2] for e in s.events[:2]] == [6, 3]  # PIECE, CONTEXT
        r = replay_file(p, ReplayOptions(config=cfg))
        assert len(r) > 0
        # the estimates of a piece alone are the live ones from its second window on
        k = np.searchsorted(live["sample_index"], r.columns["sample_index"][0])
        n = len(r)
        assert np.array_equal(live["sample_index"][k : k + n], r.columns["sample_index"])


def test_a_missing_middle_piece_is_a_reported_gap(rotated, tmp_path):
    _, cfg, cap, live, pipe = rotated
    d = tmp_path / "holed"
    d.mkdir()
    for p in cap.files:
        if p != cap.files[2]:
            (d / p.name).write_bytes(p.read_bytes())
    r = replay_file(d / "c.artcap", ReplayOptions(config=cfg))
    assert any("c.000002.artcap is missing" in s for s in r.summary["defects"])
    assert r.summary["pipeline"]["restarts_link"] == 1  # the window restarts there
    assert 0 < len(r) < live["sample_index"].size
    rc = main(["replay", str(d), "--config", cfg])
    assert rc == 4


def test_skipped_reads_of_an_overloaded_run_are_skipped_by_the_replay(tmp_path):
    cfg = _config(tmp_path)
    # the estimator stalls twice for 0.3 s: the reads queued meanwhile are older than
    # --max-lag, captured but not estimated (samples_behind), and the window restarts
    cap, live, pipe, _ = _live(
        tmp_path, cfg, _chunks(), max_lag=0.05, slow={100: 0.3, 350: 0.3}, pace=0.001
    )
    assert pipe.stats.samples_behind > 0 and pipe.stats.restarts >= 3
    for exact in (False, True):
        r = replay_file(cap.files[0], ReplayOptions(config=cfg, exact=exact))
        _same(r, live, exact)
        for k in ("samples_in", "samples_used", "samples_behind", "restarts", "windows", "gaps"):
            assert r.summary["pipeline"][k] == pipe.stats.as_dict()[k], (exact, k)
        assert r.summary["records_skipped_live"] > 0


def test_a_silence_flush_is_replayed_where_the_live_run_did_it(tmp_path):
    cfg = _config(tmp_path)
    chunks = _chunks()
    # read 300 ends in the middle of a frame, then the line is silent for 0.4 s: the live
    # run drops the cut frame (SPEC §7); a replay must drop the same bytes
    a = chunks[300]
    chunks[300], chunks[301] = a[: len(a) // 2], chunks[301]
    cap, live, pipe, src = _live(tmp_path, cfg, chunks, stall={302: 0.4})
    assert src.dec.stats.truncated == 1
    for exact in (False, True):
        r = replay_file(cap.files[0], ReplayOptions(config=cfg, exact=exact))
        _same(r, live, exact)
        assert r.summary["decoder"]["truncated"] == 1, exact
        assert r.summary["pipeline"]["decode_errors"] == pipe.stats.decode_errors


# -- damage -------------------------------------------------------------------------------


def _v2_capture(path, chunks, t0=1.7e9):
    """A version-2 capture as accel-rt wrote it before version 3."""
    out = [CAPTURE_MAGIC + struct.pack("<HH", 2, 0)]
    for k, c in enumerate(chunks):
        out.append(struct.pack("<dI", t0 + k * 0.01, len(c)) + c)
    path.write_bytes(b"".join(out))
    return [sum(map(len, out[: k + 1])) for k in range(len(out))]  # record starts


@pytest.mark.parametrize("bit", [2, 21, 30])
def test_v2_capture_with_a_flipped_length_bit_keeps_the_rest(tmp_path, bit):
    cfg = _config(tmp_path)
    chunks = _chunks()
    clean = tmp_path / "clean.artcap"
    starts = _v2_capture(clean, chunks)
    good = replay_file(clean, ReplayOptions(config=cfg))
    data = bytearray(clean.read_bytes())
    at = starts[150] + 8  # the length field of record 150
    data[at + bit // 8] ^= 1 << (bit % 8)
    bad = tmp_path / "bad.artcap"
    bad.write_bytes(bytes(data))
    r = replay_file(bad, ReplayOptions(config=cfg))
    assert len(r) >= 0.9 * len(good)
    assert r.summary["defects"] and "damaged" in r.summary["defects"][0]
    # what follows the damage is the clean replay's, estimate for estimate
    tail = good.columns["sample_index"][-1000:]
    assert np.array_equal(r.columns["sample_index"][-1000:], tail)


def test_v3_capture_survives_flipped_bits_and_counts_what_it_skipped(tmp_path):
    cfg = _config(tmp_path)
    chunks = _chunks()
    cap = SerialCapture(tmp_path / "c.artcap")
    for k, c in enumerate(chunks):
        cap.put(1.7e9 + k * 0.01, c)
    cap.close()
    good = replay_file(cap.path, ReplayOptions(config=cfg))
    data = bytearray(cap.path.read_bytes())
    rng = np.random.default_rng(7)
    for pos in rng.integers(16, len(data), 5).tolist():
        data[pos] ^= 1 << int(rng.integers(8))
    bad = tmp_path / "bad.artcap"
    bad.write_bytes(bytes(data))
    s = scan_capture(bytes(data), "bad")
    assert len(s.offs) >= len(chunks) - 5 and s.damaged >= 1 and s.skipped_bytes > 0
    r = replay_file(bad, ReplayOptions(config=cfg))
    assert len(r) >= 0.8 * len(good)
    assert r.summary["skipped"]["damaged_bytes"] == s.skipped_bytes


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("stamp", [float("inf"), float("nan"), 1e300, -5.0])
def test_unusable_timestamps_are_counted_defects(tmp_path, version, stamp):
    cfg = _config(tmp_path)
    chunks = _chunks(n=3000)
    p = tmp_path / "c.artcap"
    if version == 2:
        starts = _v2_capture(p, chunks)
        data = bytearray(p.read_bytes())
        struct.pack_into("<d", data, starts[40], stamp)
        p.write_bytes(bytes(data))
    else:
        cap = SerialCapture(p)
        for k, c in enumerate(chunks):
            cap.put(stamp if k == 40 else 1.7e9 + k * 0.01, c)
        cap.close()
    r = replay_file(p, ReplayOptions(config=cfg))
    assert r.summary["skipped"]["bad_timestamp"] == 1
    assert np.isfinite(r.columns["time"]).all() and len(r) > 2000
    assert any("unusable timestamps" in d for d in r.summary["defects"])


def test_a_truncated_capture_is_used_as_far_as_readable_and_said(tmp_path, capsys):
    cfg = _config(tmp_path)
    chunks = _chunks(n=3000)
    cap = SerialCapture(tmp_path / "c.artcap")
    for k, c in enumerate(chunks):
        cap.put(1.7e9 + k * 0.01, c)
    cap.close()
    data = cap.path.read_bytes()
    cut = tmp_path / "cut.artcap"
    cut.write_bytes(data[: len(data) - 25])
    rc = main(["replay", str(cut), "--config", cfg])
    err = capsys.readouterr().err
    assert rc == 4
    assert "cut.artcap is truncated at byte" in err and "Traceback" not in err


# -- CAN ------------------------------------------------------------------------------------


def test_a_rotated_can_capture_replays_as_one_recording(tmp_path):
    cfg = from_dict({"estimator": {"window": 300, "max_gap": 20}})
    cfg_path = tmp_path / "cfg.toml"
    cfg_path.write_text(cfg.to_toml())
    counts, dt = synth.angles(12000, seed=5)
    units = synth.frames(counts, dt, 1, mask=0xFFFF, info_period=1e9)  # one DeviceInfo
    del units[5000:5003]
    one = tmp_path / "one.blf"
    synth.write_can_capture(one, units)
    layout = CanLayout()
    msgs = synth.can_messages(units, layout=layout)
    d = tmp_path / "rot"
    d.mkdir()
    ids = [layout.arbitration_id(s) for s in (INFO_IDENTITY, INFO_TIMING, INFO_SCALE)]
    cap = CanCapture(d / "c.blf", max_bytes=40000, info_ids=ids)
    for a in range(0, len(msgs), 500):
        cap.put(msgs[a].timestamp, msgs[a : a + 500])
    cap.close()
    assert cap.error is None and len(cap.files) >= 4
    assert cap.records == len(msgs)
    ref = replay_file(one, ReplayOptions(config=str(cfg_path)))
    for exact in (False, True):
        r = replay_file(d / "c.blf", ReplayOptions(config=str(cfg_path), exact=exact))
        for k in ("sample_index", "flags", "time", *FLOATS):
            assert np.array_equal(r.columns[k], ref.columns[k]), (exact, k)
        assert r.summary["pipeline"] == ref.summary["pipeline"] or exact
        assert r.summary["messages"] == len(msgs)
    assert expand_inputs([d]) == [d / "c.blf"]
    # every piece replays alone: it starts with the sensor's DeviceInfo messages
    for p in cap.files[1:]:
        r = replay_file(p, ReplayOptions(config=str(cfg_path)))
        assert len(r) > 0 and r.summary["pipeline"]["info_frames"] == 1


def test_python_cans_own_rotation_names_are_one_recording(tmp_path):
    import can

    cfg = from_dict({"estimator": {"window": 300, "max_gap": 20}})
    cfg_path = tmp_path / "cfg.toml"
    cfg_path.write_text(cfg.to_toml())
    counts, dt = synth.angles(6000, seed=2)
    units = synth.frames(counts, dt, 1, mask=0xFFFF)
    one = tmp_path / "one.asc"
    synth.write_can_capture(one, units)
    d = tmp_path / "pc"
    d.mkdir()
    log = can.SizedRotatingLogger(str(d / "bus.asc"), max_bytes=60000)
    for m in can.LogReader(str(one)):
        log.on_message_received(m)
    log.stop()
    names = sorted(p.name for p in d.iterdir())
    assert len(names) >= 4 and "bus.asc" in names
    [rec] = expand_inputs([d])
    r = replay_file(rec, ReplayOptions(config=str(cfg_path)))
    ref = replay_file(one, ReplayOptions(config=str(cfg_path)))
    assert np.array_equal(r.columns["sample_index"], ref.columns["sample_index"])
    assert np.array_equal(r.columns["acceleration"], ref.columns["acceleration"])
    assert len(r.summary["pieces"]) == len(names)
