"""The emulator on real transports: a pty read with pyserial, slcan on a pty read with
python-can's stock slcan interface, a python-can virtual bus; real-time pacing; the
disconnect fault behind a stable link path. A few seconds each, loose timing bounds."""

import threading
import time

import can
import pytest
import serial

from accel_rt.emulator import (
    CanBusTransport,
    Emulator,
    SerialPty,
    SlcanPty,
    Truth,
    scenario_from_dict,
)
from accel_rt.emulator.transports import parse_slcan_frame, slcan_line
from firmware_protocol import (
    CanDecoder,
    CanFrame,
    DeviceInfo,
    Request,
    SampleBlock,
    SerialDecoder,
    encode_can,
    encode_serial,
    to_can_message,
)


def _scenario(duration, **tables):
    return scenario_from_dict(
        {"scenario": {"duration": duration}, "config": {"estimator": {"window": 300}}, **tables}
    )


def _start(em):
    box = {}
    th = threading.Thread(target=lambda: box.update(rep=em.run()), daemon=True)
    th.start()
    return th, box


def test_serial_pty_delivers_the_stream_to_pyserial_in_real_time():
    sc = _scenario(1.5)
    tr = SerialPty()
    em = Emulator(sc, tr, truth=Truth(sc))
    th, box = _start(em)
    port = serial.Serial(tr.path, baudrate=921600, timeout=0.05)  # unmodified pyserial
    dec = SerialDecoder()
    items = []
    t_end = time.monotonic() + 6.0
    while th.is_alive() and time.monotonic() < t_end:
        items += list(dec.feed(port.read(4096)))
    time.sleep(0.1)
    items += list(dec.feed(port.read(65536)))
    th.join(5)
    port.close()
    tr.close()
    blocks = [i for i in items if isinstance(i, SampleBlock)]
    assert isinstance(items[0], DeviceInfo) and items[0].flags & 1  # BOOT first
    n = sum(b.count for b in blocks)
    assert n == 1500 and dec.stats.bad_crc == 0 and dec.stats.bytes_skipped == 0
    angles = [a for b in blocks for a in b.angles]
    assert angles == em.truth.data().counts.tolist()
    rep = box["rep"]
    assert rep.achieved_rate == pytest.approx(1000.0, rel=0.02)  # loose: a loaded machine
    assert rep.jitter()["p50"] < 0.01


def test_serial_pty_answers_a_request_with_device_info():
    sc = _scenario(1.0)
    tr = SerialPty()
    em = Emulator(sc, tr)
    th, _ = _start(em)
    port = serial.Serial(tr.path, timeout=0.05)
    time.sleep(0.3)
    port.write(encode_serial(Request(1)))
    dec = SerialDecoder()
    infos = []
    t_end = time.monotonic() + 3
    while th.is_alive() and time.monotonic() < t_end:
        infos += [i for i in dec.feed(port.read(4096)) if isinstance(i, DeviceInfo)]
    th.join(5)
    port.close()
    tr.close()
    replies = [i for i in infos if i.flags & 2]
    assert replies and replies[0].next_sample_index > 0 and replies[0].device_serial == 1


def test_slcan_answers_python_can_open_and_close_sequence():
    tr = SlcanPty()
    done = threading.Event()

    def serve():
        while not done.is_set():
            tr.service(0.005)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    bus = can.Bus(interface="slcan", channel=tr.path, bitrate=500000, sleep_after_open=0)
    time.sleep(0.1)
    assert tr.commands == ["C", "S6", "", "O", "O"] and tr.is_open
    bus.shutdown()
    time.sleep(0.1)
    assert tr.commands[-1] == "C" and not tr.is_open
    # the replies, as a raw serial port sees them: \r for each command, \a for an unknown one
    raw = serial.Serial(tr.path, timeout=0.2)
    raw.write(b"C\rS8\r\rO\rO\rX\rV\r")
    reply = raw.read(64)
    raw.close()
    done.set()
    th.join(2)
    tr.close()
    assert reply == b"\r\r\r\r\r\aV1013\r"


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_slcan_pty_delivers_frames_to_the_stock_python_can_slcan_bus(fd):
    sc = _scenario(1.0, device={"samples_per_frame": 14})
    tr = SlcanPty(fd=fd)
    em = Emulator(sc, tr, truth=Truth(sc))
    th, _ = _start(em)
    bus = can.Bus(interface="slcan", channel=tr.path, sleep_after_open=0)
    for m in (to_can_message(f) for f in encode_can(Request(1))):
        bus.send(m)
    dec = CanDecoder()
    items = []
    t_end = time.monotonic() + 8
    while time.monotonic() < t_end:
        msg = bus.recv(0.05)
        if msg is None and not th.is_alive():
            break
        if msg is not None:
            assert msg.is_fd == (fd and msg.arbitration_id == 0x101)
            items += dec.feed(msg)
    bus.shutdown()
    th.join(5)
    tr.close()
    blocks = [i for i in items if isinstance(i, SampleBlock)]
    assert sum(b.count for b in blocks) == 1000
    assert dec.stats.bad_crc == 0 and dec.stats.counter_jumps == 0
    assert any(isinstance(i, DeviceInfo) and i.flags & 2 for i in items)  # the Request's reply
    want = [c & 0xFFFF_FFFF for c in em.truth.data().counts.tolist()]
    assert [a & 0xFFFF_FFFF for b in blocks for a in b.angles] == want


def test_slcan_line_format_round_trips():
    for f in (
        CanFrame(0x100, bytes(range(8))),
        CanFrame(0x1ABCDEF, b"\x01\x02", False, True),
        CanFrame(0x101, bytes(range(64)), True),
        CanFrame(0x55, b"", False),
    ):
        line = slcan_line(f).decode()
        assert line.endswith("\r") and parse_slcan_frame(line[:-1]) == f
    assert slcan_line(CanFrame(0x101, bytes(64), True)).startswith(b"b101F")
    assert parse_slcan_frame("t1008001122") is None  # too short for its DLC


def test_python_can_virtual_bus_transport():
    sc = _scenario(0.5)
    with (
        can.Bus(interface="virtual", channel="emu-test", receive_own_messages=False) as dev_bus,
        can.Bus(interface="virtual", channel="emu-test") as host_bus,
    ):
        em = Emulator(sc, CanBusTransport(dev_bus), pacing="fast", wait_for_host=0)
        em.run()
        dec = CanDecoder()
        n = 0
        while (msg := host_bus.recv(0.01)) is not None:
            n += sum(i.count for i in dec.feed(msg) if isinstance(i, SampleBlock))
    assert n == 500 and dec.stats.bad_crc == 0


def test_disconnect_closes_the_pty_and_the_runtime_reopens_the_link(tmp_path):
    from accel_rt.drivers import SerialSource
    from accel_rt.emulator import RecordingSink, account_faults
    from accel_rt.stream import Pipeline
    from accel_rt.stream.runtime import Runtime

    sc = _scenario(3.0, faults={"disconnect": {"at": [1.0], "duration": 0.5}})
    link = tmp_path / "sensor"
    tr = SerialPty(link=link)
    em = Emulator(sc, tr, truth=Truth(sc))
    th, _ = _start(em)
    cfg = sc.config
    sink = RecordingSink()
    rt = Runtime(
        SerialSource(str(link)),
        Pipeline(
            cfg.build_estimator(),
            hop=10,
            max_gap=cfg.estimator.max_gap,
            angle_lsb=cfg.instrument.angle_lsb,
        ),
        [sink],
        health_period=0.1,
        log=lambda m: None,
    )
    threading.Thread(target=lambda: (th.join(10), time.sleep(0.3), rt.stop()), daemon=True).start()
    summary = rt.run()
    assert str(link.resolve()) == tr.device_path  # the kernel may or may not reuse the number
    tr.close()
    assert summary["link_failures"] >= 1 and summary["reconnects"] >= 1
    assert summary["resets"] == 0
    acc = account_faults(em.truth.data(), sink.record(summary, 32), sc)
    assert acc["lost_samples"]["ok"], acc["lost_samples"]
    assert acc["disconnect"]["ok"]
