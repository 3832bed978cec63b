"""CAN source on python-can's virtual bus: live ≡ batch, publishing on the bus, capture
(.blf/.asc/.log) complete, receive errors survived, DBC third-party source."""

import threading
import time

import can
import cantools
import numpy as np
import pytest

from accel_rt.config import from_dict
from accel_rt.drivers import CanCapture, CanPublisher, CanSource, DbcSource, protocol_filters
from accel_rt.stream import Pipeline
from accel_rt.stream.runtime import Runtime
from firmware_protocol import (
    CanDecoder,
    CanEncoder,
    CanLayout,
    DeviceInfo,
    Health,
    InfoFlags,
    Output,
    SampleBlock,
)

K = 200
CFG = from_dict({"estimator": {"window": K, "compensation": "paper"}}, "test")


def angles(n):
    t = np.arange(n) * 1e-3
    return np.rint((0.098 + 0.03 * np.sin(CFG.instrument.omega * t)) / 1e-9).astype(np.int64)


_chan = iter(range(10**6))


def channel():
    return f"accel-rt-test-{time.monotonic_ns()}-{next(_chan)}"


def run_rt(src, sinks=(), capture=None):
    est = CFG.build_estimator()
    pipe = Pipeline(est, index_bits=src.index_bits, require_info=src.kind != "dbc")
    rt = Runtime(
        src, pipe, sinks, capture, health_period=0.2, backoff=(0.02, 0.1), log=lambda m: None
    )
    th = threading.Thread(target=rt.run, daemon=True)
    th.start()
    # run() prepares the masked solver, then opens the source: a virtual bus keeps no
    # message for a bus not yet open, so the device must not send before that
    wait(lambda: rt.started is not None or not th.is_alive())
    return rt, th, est


def wait(cond, timeout=20.0):
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.02)


@pytest.mark.parametrize("fd,suffix", [(False, ".blf"), (True, ".asc"), (False, ".log")])
def test_can_live_equals_batch_publish_and_capture(tmp_path, fd, suffix):
    ch = channel()
    layout = CanLayout(0x200)
    dev = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    listener = can.Bus(interface="virtual", channel=ch)
    src = CanSource(lambda: can.Bus(interface="virtual", channel=ch), layout, fd)
    cap = CanCapture(tmp_path / f"in{suffix}")
    rt, th, est = run_rt(src, [CanPublisher(src)], cap)
    time.sleep(0.1)
    enc = CanEncoder(layout, fd)
    x = angles(800)
    sent = 0
    for m in enc.encode_messages(DeviceInfo(3, 1_000_000, flags=InfoFlags.BOOT)):
        dev.send(m)
        sent += 1
    dev.send(can.Message(arbitration_id=0x123, data=b"\x01" * 8, is_extended_id=False))
    for i in range(0, 800, 14):
        for m in enc.encode_messages(SampleBlock(i & 0xFFFF, tuple(int(c) for c in x[i : i + 14]))):
            dev.send(m)
            sent += 1
        time.sleep(0.0005)
    dec = CanDecoder(layout)
    outs, healths = [], []

    def drain():
        while (m := listener.recv(0)) is not None:
            for f in dec.feed(m):
                (outs if isinstance(f, Output) else healths).append(f)
        return len(outs) >= 800 - K + 1

    wait(drain)
    time.sleep(0.3)
    rt.stop()
    th.join(5)
    drain()
    assert len(outs) == 800 - K + 1
    want = np.rint(est.process(x * 1e-9).acceleration * 1e9)
    assert np.max(np.abs(np.array([o.acceleration_nms2 for o in outs]) - want)) <= 1
    assert outs[-1].sample_index == 799
    assert any(isinstance(h, Health) for h in healths)
    assert src.decoder.stats.foreign_ids == 0  # filtered before the decoder
    logged = [m for m in can.LogReader(str(tmp_path / f"in{suffix}"))]
    assert len(logged) == sent == cap.messages
    dev.shutdown()
    listener.shutdown()


def test_can_filters_cover_sensor_ids_only():
    f = protocol_filters(CanLayout(0x100))
    assert sorted(x["can_id"] for x in f) == [0x100, 0x101, 0x105, 0x106, 0x107]
    assert protocol_filters(CanLayout(0x1000, True))[0]["can_mask"] == 0x1FFFFFFF


def test_can_capture_refuses_db(tmp_path):
    with pytest.raises(ValueError, match="drops frames"):
        CanCapture(tmp_path / "x.db")


class FlakyBus:
    """A virtual bus whose receive fails a few times (a driver error)."""

    def __init__(self, ch, fail):
        self.bus = can.Bus(interface="virtual", channel=ch)
        self.fail = fail

    def set_filters(self, f):
        self.bus.set_filters(f)

    def recv(self, timeout=None):
        if self.fail[0] > 0:
            self.fail[0] -= 1
            raise can.CanOperationError("bus-off")
        return self.bus.recv(timeout)

    def send(self, m, timeout=None):
        self.bus.send(m, timeout)

    def shutdown(self):
        self.bus.shutdown()


def test_can_receive_errors_never_kill_the_loop():
    ch = channel()
    fail = [3]
    src = CanSource(lambda: FlakyBus(ch, fail))
    rt, th, est = run_rt(src)
    wait(lambda: rt.reconnects >= 3, 5)
    dev = can.Bus(interface="virtual", channel=ch)
    enc = CanEncoder()
    for m in enc.encode_messages(DeviceInfo(3, 1_000_000, flags=InfoFlags.BOOT)):
        dev.send(m)
    x = angles(300)
    for i in range(300):
        for m in enc.encode_messages(SampleBlock(i, (int(x[i]),))):
            dev.send(m)
    wait(lambda: rt.outputs >= 300 - K + 1, 10)
    rt.stop()
    th.join(5)
    assert rt.link_failures == 3 and rt.reconnects == 3
    assert rt.outputs == 300 - K + 1
    dev.shutdown()


def test_dbc_source_third_party_degrees(tmp_path):
    dbc = tmp_path / "tilt.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: TILT\n\n'
        "BO_ 801 TiltSensor: 8 TILT\n"
        ' SG_ Tilt : 0|32@1- (1E-007,0) [-180|180] "deg" Vector__XXX\n'
        ' SG_ Cnt : 32|8@1+ (1,0) [0|255] "" Vector__XXX\n'
    )
    db = cantools.database.load_file(str(dbc))
    ch = channel()
    src = DbcSource(
        lambda: can.Bus(interface="virtual", channel=ch), str(dbc), "TiltSensor", "Tilt", "Cnt"
    )
    rt, th, est = run_rt(src)
    time.sleep(0.1)
    dev = can.Bus(interface="virtual", channel=ch)
    msg = db.get_message_by_name("TiltSensor")
    x = angles(400) * 1e-9  # rad
    deg = np.rad2deg(x)
    for i in range(400):
        if i == 250:
            continue  # one lost frame: a gap of one sample, masked
        dev.send(
            can.Message(
                arbitration_id=0x321,
                is_extended_id=False,
                data=msg.encode({"Tilt": float(deg[i]), "Cnt": i & 0xFF}),
            )
        )
    wait(lambda: rt.outputs >= 400 - K + 1, 10)
    rt.stop()
    th.join(5)
    assert rt.outputs == 400 - K + 1
    assert rt.pipeline.tracker.gaps == 1 and rt.pipeline.stats.gaps_masked == 1
    last = rt.last_estimates
    assert abs(last.amplitude[-1] - 0.03) < 1e-4  # degrees were converted to radians
    assert abs(last.alpha_h[-1] - 0.098) < 1e-4
    with pytest.raises(ValueError, match="not an angle unit"):
        DbcSource(lambda: None, str(dbc), "TiltSensor", "Tilt", unit="mm")
    dev.shutdown()
