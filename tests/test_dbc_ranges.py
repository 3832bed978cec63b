"""DBC inputs are range-checked (issue 12, point 6): an angle outside the signal's DBC range,
non-finite or beyond ``max_abs_angle`` is an invalid sample (masked, counted, never
estimated); a repeated or stale counter is a duplicate, not a wrap-around gap. Through
DbcSource and the Pipeline, live on python-can's virtual bus, and with ``accel-rt replay
--dbc`` of a log written here."""

from __future__ import annotations

import json
import math
import threading
import time

import can
import cantools
import numpy as np
import pytest

from accel_rt.cli import main
from accel_rt.config import from_dict
from accel_rt.drivers import DbcSource
from accel_rt.interfaces import SinkBase
from accel_rt.stream import Pipeline
from accel_rt.stream.runtime import Runtime
from firmware_protocol import Output, OutputFlags

K = 200
N = 700
BAD = 350  # the message whose angle is corrupted
CFG = from_dict({"estimator": {"window": K, "compensation": "paper"}}, "test")
CFG_TOML = '[estimator]\nwindow = 200\ncompensation = "paper"\n'

SCALED = (
    'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: TILT\n\n'
    "BO_ 801 TiltSensor: 8 TILT\n"
    ' SG_ Tilt : 0|32@1- (1E-007,0) [-180|180] "deg" Vector__XXX\n'
    ' SG_ Cnt : 32|8@1+ (1,0) [0|255] "" Vector__XXX\n'
)
FLOAT = (
    'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: TILT\n\n'
    "BO_ 801 TiltSensor: 8 TILT\n"
    ' SG_ Tilt : 0|32@1- (1,0) [0|0] "rad" Vector__XXX\n'
    ' SG_ Cnt : 32|8@1+ (1,0) [0|255] "" Vector__XXX\n\n'
    "SIG_VALTYPE_ 801 Tilt : 1;\n"
)


def _dbc(tmp_path, text):
    p = tmp_path / "tilt.dbc"
    p.write_text(text)
    return p, cantools.database.load_file(str(p)).get_message_by_name("TiltSensor")


def _angles(n=N):
    t = np.arange(n) * 1e-3
    return 0.098 + 0.03 * np.sin(CFG.instrument.omega * t)  # rad


def _messages(msg, deg: bool, bad=None, counters=None):
    """Messages of the clean signal; ``bad``: the physical value of message BAD;
    ``counters``: the counter values in sending order (default 0, 1, … mod 256)."""
    x = _angles()
    counters = list(range(N)) if counters is None else counters
    out = []
    for i in counters:
        v = float(np.rad2deg(x[i]) if deg else x[i])
        if bad is not None and i == BAD:
            v = bad
        data = msg.encode({"Tilt": v, "Cnt": i & 0xFF}, scaling=True, strict=False)
        out.append(
            can.Message(
                arbitration_id=801, is_extended_id=False, data=data, timestamp=1000.0 + i * 1e-3
            )
        )
    return out


def _estimate(dbc, messages, **kw):
    """DbcSource.decode → Pipeline, one message at a time; (estimates, pipeline, source)."""
    src = DbcSource(lambda: None, str(dbc), "TiltSensor", "Tilt", "Cnt", **kw)
    pipe = Pipeline(CFG.build_estimator(), index_bits=src.index_bits, require_info=False)
    idx, acc, miss, flags = [], [], [], []
    for m in messages:
        r = pipe.feed(src.decode([m]))
        if len(r):
            idx += r.index.tolist()
            acc += r.acceleration.tolist()
            miss += r.missing.tolist()
            flags += pipe.output_flags(r).tolist()
    return (np.array(idx), np.array(acc), np.array(miss), np.array(flags)), pipe, src


def _covers(index, sample):
    """Estimates whose window (K samples ending at index) holds ``sample``."""
    return (index >= sample) & (index < sample + K)


@pytest.mark.parametrize(
    "text,deg,bad",
    [
        (SCALED, True, 200.0),  # inside the 32-bit signal, outside the DBC's [-180|180]
        (SCALED, True, -181.5),
        (FLOAT, False, 1e12),  # a float signal, no DBC range: beyond max_abs_angle
        (FLOAT, False, 0.6),  # 34°: a physically impossible tilt for the element
        (FLOAT, False, math.nan),
        (FLOAT, False, math.inf),
    ],
    ids=["above-dbc-max", "below-dbc-min", "huge-float", "past-limit", "nan", "inf"],
)
def test_one_bad_angle_is_masked_not_estimated(tmp_path, text, deg, bad):
    dbc, msg = _dbc(tmp_path, text)
    (i0, a0, m0, f0), _, _ = _estimate(dbc, _messages(msg, deg))
    (i1, a1, m1, f1), pipe, src = _estimate(dbc, _messages(msg, deg, bad=bad))
    assert src.decoder_stats()["out_of_range"] == 1
    assert pipe.stats.samples_invalid == 1 and pipe.stats.restarts == 0
    assert np.array_equal(i0, i1) and len(i1) == N - K + 1
    near = _covers(i1, BAD)
    assert near.sum() == K
    # around the bad sample: masked (GAP_DEGRADED), and as good as the clean run
    assert np.all(m1[near] == 1) and np.all(f1[near] == int(OutputFlags.GAP_DEGRADED))
    assert np.max(np.abs(a1[near] - a0[near])) < 1e-6
    # elsewhere: the clean run (to rounding: the sliding sums), TRACKING
    assert np.max(np.abs(a1[~near] - a0[~near])) < 1e-9
    assert np.all(f1[~near] == int(OutputFlags.TRACKING)) and np.all(m1[~near] == 0)


def test_the_physical_limit_is_an_argument(tmp_path):
    dbc, msg = _dbc(tmp_path, FLOAT)
    _, pipe, src = _estimate(dbc, _messages(msg, False, bad=0.6), max_abs_angle=1.0)
    assert src.decoder_stats()["out_of_range"] == 0 and pipe.stats.samples_invalid == 0
    _, pipe, src = _estimate(dbc, _messages(msg, False, bad=1e12), max_abs_angle=None)
    assert src.decoder_stats()["out_of_range"] == 0  # no limit, no DBC range: taken
    with pytest.raises(ValueError, match="max_abs_angle"):
        DbcSource(lambda: None, str(dbc), "TiltSensor", "Tilt", max_abs_angle=0)


def test_a_range_end_itself_is_valid(tmp_path):
    dbc, msg = _dbc(tmp_path, SCALED)
    src = DbcSource(lambda: None, str(dbc), "TiltSensor", "Tilt", "Cnt", max_abs_angle=None)
    for i, v in enumerate((180.0, -180.0)):
        (s,) = src.decode(
            [
                can.Message(
                    arbitration_id=801, is_extended_id=False, data=msg.encode({"Tilt": v, "Cnt": i})
                )
            ]
        )
        assert s.valid is True and abs(s.values[0] - math.radians(v)) < 1e-9
    assert src.decoder_stats()["out_of_range"] == 0


@pytest.mark.parametrize("where", ["repeat", "stale", "repeat-at-wrap"])
def test_a_repeated_counter_is_a_duplicate_not_a_wrap(tmp_path, where):
    dbc, msg = _dbc(tmp_path, SCALED)
    seq = list(range(N))
    at = {"repeat": 300, "stale": 300, "repeat-at-wrap": 511}[where]
    extra = at - 1 if where == "stale" else at  # stale: an older message sent again late
    seq.insert(seq.index(at) + 1, extra)
    (i0, a0, _, _), _, _ = _estimate(dbc, _messages(msg, True))
    (i1, a1, m1, _), pipe, src = _estimate(dbc, _messages(msg, True, counters=seq))
    st = src.decoder_stats()
    assert st["duplicates"] == 1 and st["counter_restarts"] == 0
    assert pipe.stats.gaps == 0 and pipe.stats.samples_lost == 0
    assert pipe.stats.restarts == 0 and pipe.tracker.gaps == 0
    assert np.array_equal(i0, i1) and not m1.any()
    assert np.max(np.abs(a0 - a1)) < 1e-9


def test_a_counter_restart_is_not_taken_for_stale_messages(tmp_path):
    dbc, msg = _dbc(tmp_path, SCALED)
    seq = list(range(300)) + list(range(300))  # the sensor restarted at message 300
    _, pipe, src = _estimate(dbc, _messages(msg, True, counters=seq))
    st = src.decoder_stats()
    assert st["counter_restarts"] == 1 and st["duplicates"] == 1  # its first message
    assert pipe.stats.samples_in == 599  # numbering went on: not 300 messages dropped


class _Keep(SinkBase):
    """A runtime sink keeping the Output frames."""

    def __init__(self):
        self.outputs: list[Output] = []

    def publish(self, frames, est, t_host):
        self.outputs += [f for f in frames if isinstance(f, Output)]

    def health(self, frame, info):
        pass

    def close(self):
        pass


def test_live_on_a_virtual_bus(tmp_path):
    dbc, msg = _dbc(tmp_path, SCALED)
    ch = f"accel-rt-dbc-{time.monotonic_ns()}"
    src = DbcSource(
        lambda: can.Bus(interface="virtual", channel=ch), str(dbc), "TiltSensor", "Tilt", "Cnt"
    )
    pipe = Pipeline(CFG.build_estimator(), index_bits=src.index_bits, require_info=False)
    sink = _Keep()
    rt = Runtime(src, pipe, [sink], health_period=0.2, backoff=(0.02, 0.1), log=lambda m: None)
    th = threading.Thread(target=rt.run, daemon=True)
    th.start()
    seq = list(range(N))
    seq.insert(seq.index(450) + 1, 449)  # a stale message repeated
    seq.insert(seq.index(500) + 1, 500)  # and the latest one repeated
    dev = can.Bus(interface="virtual", channel=ch)
    try:
        # the runtime prepares its estimator, then opens its bus: send only after that
        t_open = time.monotonic() + 20
        while rt.started is None and th.is_alive() and time.monotonic() < t_open:
            time.sleep(0.02)
        for m in _messages(msg, True, bad=200.0, counters=seq):
            dev.send(m)
        t_end = time.monotonic() + 20
        while len(sink.outputs) < N - K + 1 and time.monotonic() < t_end:
            time.sleep(0.02)
    finally:
        rt.stop()
        th.join(5)
        dev.shutdown()
    (i0, a0, _, _), _, _ = _estimate(dbc, _messages(msg, True))
    outs = sink.outputs
    assert len(outs) == N - K + 1
    idx = np.array([o.sample_index for o in outs])
    acc = np.array([o.acceleration for o in outs], dtype=float)
    flags = np.array([o.flags for o in outs])
    assert np.array_equal(idx, i0)
    near = _covers(idx, BAD)
    assert np.all(flags[near] == int(OutputFlags.GAP_DEGRADED))
    assert np.all(flags[~near] == int(OutputFlags.TRACKING))
    assert np.max(np.abs(acc - a0)) < 1e-6
    st = src.decoder_stats()
    assert st["out_of_range"] == 1 and st["duplicates"] == 2
    assert pipe.stats.gaps == 0 and pipe.stats.restarts == 0


def test_replay_dbc_of_a_written_log(tmp_path, capsys):
    dbc, msg = _dbc(tmp_path, SCALED)
    cfg = tmp_path / "c.toml"
    cfg.write_text(CFG_TOML)
    seq = list(range(N))
    seq.insert(seq.index(300) + 1, 300)  # a repeated stale message
    logs = {}
    for name, bad, counters in (("clean", None, None), ("bad", 190.0, seq)):
        log = tmp_path / f"{name}.asc"
        with can.ASCWriter(str(log)) as w:
            for m in _messages(msg, True, bad=bad, counters=counters):
                w.on_message_received(m)
        logs[name] = log
    res = {}
    for name, log in logs.items():
        out, summary = tmp_path / f"{name}.csv", tmp_path / f"{name}.json"
        rc = main(
            [
                "replay",
                str(log),
                "--config",
                str(cfg),
                "--dbc",
                str(dbc),
                "--dbc-message",
                "TiltSensor",
                "--dbc-angle",
                "Tilt",
                "--dbc-counter",
                "Cnt",
                "--csv",
                str(out),
                "--summary-json",
                str(summary),
            ]
        )
        err = capsys.readouterr().err
        assert rc == 0, err
        assert "Traceback" not in err
        rows = np.genfromtxt(out, delimiter=",", names=True)
        res[name] = rows, json.loads(summary.read_text())
    (c, _), (b, s) = res["clean"], res["bad"]
    assert s["decoder"]["out_of_range"] == 1 and s["decoder"]["duplicates"] == 1
    assert len(b) == len(c) == N - K + 1
    near = _covers(b["sample_index"], BAD)
    assert np.all(b["flags"][near] == int(OutputFlags.GAP_DEGRADED))
    assert np.all(b["flags"][~near] == int(OutputFlags.TRACKING))
    assert np.max(np.abs(b["acceleration"] - c["acceleration"])) < 1e-6


def test_dbc_max_angle_option(tmp_path, capsys):
    dbc, msg = _dbc(tmp_path, SCALED)
    cfg = tmp_path / "c.toml"
    cfg.write_text(CFG_TOML)
    log = tmp_path / "clean.asc"
    with can.ASCWriter(str(log)) as w:
        for m in _messages(msg, True):
            w.on_message_received(m)
    base = [
        "replay",
        str(log),
        "--config",
        str(cfg),
        "--dbc",
        str(dbc),
        "--dbc-message",
        "TiltSensor",
        "--dbc-angle",
        "Tilt",
        "--dbc-counter",
        "Cnt",
    ]
    for bad in ("0", "-1", "nan"):
        assert main([*base, "--dbc-max-angle", bad]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--dbc-max-angle" in err and "Traceback" not in err
    # a limit below every angle: each sample is invalid, masked and counted — none estimated
    summary = tmp_path / "s.json"
    rc = main([*base, "--dbc-max-angle", "1e-12", "--summary-json", str(summary)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if rc == 0:
        s = json.loads(summary.read_text())
        assert s["decoder"]["out_of_range"] == N and s["estimates"] == 0
    else:
        assert rc == 1
