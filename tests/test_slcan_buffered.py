"""BufferedSlcanBus against python-can's stock slcanBus on the same pty traffic.

Each bus gets its own raw pty; the test is the adapter on the master side. The same bytes
go to both buses and the same sends are made on both: the messages received, the bytes
written, the command lines must be the same (and equal to lines written independently
here), while the buffered bus reads a burst in far fewer ``read()`` calls and drains once
per batch.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tomllib
import warnings
from importlib import import_module
from importlib.metadata import entry_points
from pathlib import Path

import can
import pytest
from can.interfaces.slcan import slcanBus

from accel_rt.drivers import slcan as slcan_mod
from accel_rt.drivers.slcan import BufferedSlcanBus, open_can_bus, send_messages
from accel_rt.emulator.transports import CanFrame, raw_pty, slcan_line

BUSES = [slcanBus, BufferedSlcanBus]


class Adapter:
    """The master side of a raw pty (the slave stays open so nothing is lost before the
    bus opens it)."""

    def __init__(self):
        self.master, self.slave, self.path = raw_pty()

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.master, view)
            view = view[n:]

    def host_bytes(self, quiet: float = 0.05) -> bytes:
        """Everything the host wrote, until the line is quiet for ``quiet`` s."""
        out = b""
        while select.select([self.master], [], [], quiet)[0]:
            out += os.read(self.master, 65536)
        return out

    def close(self):
        os.close(self.master)
        os.close(self.slave)


@pytest.fixture
def adapters():
    made = []

    def make():
        a = Adapter()
        made.append(a)
        return a

    yield make
    for a in made:
        a.close()


def open_bus(cls, adapter, **kw):
    bus = cls(adapter.path, sleep_after_open=0, **kw)
    return bus


def fields(m: can.Message):
    return (
        m.arbitration_id,
        m.is_extended_id,
        m.is_remote_frame,
        m.is_fd,
        m.bitrate_switch,
        m.dlc,
        bytes(m.data),
    )


def drain(bus, timeout=0.3):
    out = []
    while (m := bus.recv(timeout)) is not None:
        out.append(m)
    return out


# traffic: every line kind python-can parses, written here (not by python-can), with the
# lines the stock bus skips (acks, error bells, status, unknown) between them
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def traffic():
    lines, want = [], []

    def frame(line, fid, ext=False, remote=False, fd=False, brs=False, data=b"", dlc=None):
        lines.append(line)
        want.append((fid, ext, remote, fd, brs, len(data) if dlc is None else dlc, data))

    for i in range(40):
        d = bytes((i * 7 + k) & 0xFF for k in range(i % 9))
        frame(slcan_line(CanFrame(0x100 + i, d, False, False)), 0x100 + i, data=d)
        frame(slcan_line(CanFrame(0x1ABC000 + i, d, False, True)), 0x1ABC000 + i, ext=True, data=d)
        n = FD_LENGTHS[i % 16]
        fdd = bytes((i + k) & 0xFF for k in range(n))
        frame(
            slcan_line(CanFrame(0x200 + i, fdd, True, False)),
            0x200 + i,
            fd=True,
            brs=True,
            data=fdd,
        )
        frame(
            slcan_line(CanFrame(0x1000 + i, fdd, True, True)),
            0x1000 + i,
            ext=True,
            fd=True,
            brs=True,
            data=fdd,
        )
        frame(f"d{0x300 + i:03X}{i % 16:X}{fdd.hex()}\r".encode(), 0x300 + i, fd=True, data=fdd)
        frame(
            f"D{0x2000 + i:08X}{i % 16:X}{fdd.hex().upper()}\r".encode(),
            0x2000 + i,
            ext=True,
            fd=True,
            data=fdd,
        )
        frame(f"r{0x400 + i:03X}{i % 9}\r".encode(), 0x400 + i, remote=True, dlc=i % 9)
        frame(f"R{0x3000 + i:08X}{i % 9}\r".encode(), 0x3000 + i, ext=True, remote=True, dlc=i % 9)
        frame(f"x{0x4000 + i:08X}{i % 9}{d.hex()}\r".encode(), 0x4000 + i, ext=True, data=d)
        lines += [b"z\r", b"Z\r", b"\r", b"\a", b"F00\r", b"hello\r", b"\x07"]
    return b"".join(lines), want


def test_same_messages_received_as_stock_and_as_written(adapters):
    data, want = traffic()
    got = {}
    for cls in BUSES:
        a = adapters()
        bus = open_bus(cls, a)
        a.host_bytes()
        # odd-sized pieces with pauses: lines split across reads
        threading.Thread(target=_dribble, args=(a, data), daemon=True).start()
        msgs = drain(bus)
        bus.shutdown()
        got[cls] = msgs
        assert [fields(m) for m in msgs] == want, cls.__name__
        stamps = [m.timestamp for m in msgs]
        assert stamps == sorted(stamps)
    assert [fields(m) for m in got[slcanBus]] == [fields(m) for m in got[BufferedSlcanBus]]


def _dribble(adapter, data):
    i, k = 0, 0
    while i < len(data):
        n = (37, 1, 500, 3, 4096)[k % 5]
        adapter.write(data[i : i + n])
        i, k = i + n, k + 1
        if k % 7 == 0:
            time.sleep(0.002)


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"bitrate": 500000},
        {"bitrate": 1000000, "listen_only": True},
        {"timing": can.BitTiming(f_clock=8_000_000, brp=1, tseg1=5, tseg2=2, sjw=1)},
        {
            "timing": can.BitTimingFd.from_sample_point(
                f_clock=80_000_000,
                nom_bitrate=500_000,
                nom_sample_point=80.0,
                data_bitrate=2_000_000,
                data_sample_point=80.0,
            )
        },
        {"btr": "0314"},
    ],
    ids=["plain", "bitrate", "listen-only", "btr-timing", "fd-timing", "btr"],
)
def test_open_and_close_command_lines_are_the_stock_ones(adapters, kw, request):
    kind = request.node.callspec.id
    seen = {}
    for cls in BUSES:
        a = adapters()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # btr
            bus = open_bus(cls, a, **kw)
        opened = a.host_bytes()
        bus.set_bitrate(250000)
        rate = a.host_bytes()
        bus.shutdown()
        seen[cls] = (opened, rate, a.host_bytes())
        assert not bus.serialPortOrig.is_open
    assert seen[slcanBus] == seen[BufferedSlcanBus]
    opened, rate, closed = seen[BufferedSlcanBus]
    o = b"L\r" if kw.get("listen_only") else b"O\r"
    assert opened == {
        "plain": o,
        "bitrate": b"C\rS6\r\r" + o + o,
        "listen-only": b"C\rS8\r\r" + o + o,
        "btr": b"C\rs0314\r" + o + o,
        "fd-timing": b"C\rS6\rY2\r" + o + o,
    }.get(kind, opened)
    assert opened.endswith(o)
    assert rate == b"C\rS5\r\r" + o
    assert closed == b"C\r"


def test_version_and_serial_number_queue_frames_like_stock(adapters):
    for cls in BUSES:
        a = adapters()
        bus = open_bus(cls, a)
        a.host_bytes()
        a.write(b"t1232AABB\rV1013\r")
        assert bus.get_version(1.0) == (10, 13)
        a.write(b"t3451CC\rz\rNAEMU\r")
        assert bus.get_serial_number(1.0) == "AEMU"
        assert a.host_bytes() == b"V\rN\r"
        msgs = drain(bus, 0.1)  # the frames read while waiting for the answers
        assert [fields(m) for m in msgs] == [
            (0x123, False, False, False, False, 2, b"\xaa\xbb"),
            (0x345, False, False, False, False, 1, b"\xcc"),
        ], cls.__name__
        assert bus.get_version(0.05) == (None, None)  # no answer: timeout
        bus.shutdown()


def test_non_ascii_line_raises_the_stock_error_then_the_buffered_bus_recovers(adapters):
    for cls in BUSES:
        a = adapters()
        bus = open_bus(cls, a)
        a.host_bytes()
        a.write(b"t1001AA\rt200\xff\xfe\rt3001BB\r")
        assert bus.recv(1.0).arbitration_id == 0x100
        with pytest.raises(can.CanOperationError, match="Could not read from serial device"):
            bus.recv(1.0)
        if cls is BufferedSlcanBus:  # the bad line is dropped, not kept
            assert bus.recv(1.0).arbitration_id == 0x300
        bus.shutdown()


def messages_to_send():
    out = []
    for i in range(12):
        d = bytes(range(i % 9))
        out.append(can.Message(arbitration_id=0x700 + i, data=d, is_extended_id=False))
        out.append(can.Message(arbitration_id=0x1F000000 + i, data=d, is_extended_id=True))
        out.append(
            can.Message(
                arbitration_id=0x10 + i, dlc=i % 9, is_remote_frame=True, is_extended_id=bool(i % 2)
            )
        )
        n = FD_LENGTHS[i + 4]
        out.append(
            can.Message(
                arbitration_id=0x20 + i,
                data=bytes(n),
                is_fd=True,
                bitrate_switch=bool(i % 2),
                is_extended_id=bool(i % 3),
            )
        )
    return out


def expected_lines(msgs) -> bytes:
    """The slcan lines of ``msgs``, written here from the Lawicel format."""
    out = []
    for m in msgs:
        ext = m.is_extended_id
        fid = f"{m.arbitration_id:08X}" if ext else f"{m.arbitration_id:03X}"
        if m.is_remote_frame:
            out.append(f"{'R' if ext else 'r'}{fid}{m.dlc}")
        elif m.is_fd:
            c = ("B" if ext else "b") if m.bitrate_switch else ("D" if ext else "d")
            out.append(f"{c}{fid}{FD_LENGTHS.index(m.dlc):X}{bytes(m.data).hex().upper()}")
        else:
            out.append(f"{'T' if ext else 't'}{fid}{m.dlc}{bytes(m.data).hex().upper()}")
    return "".join(s + "\r" for s in out).encode()


class Counting:
    """Counts calls of one method of the bus's serial port."""

    def __init__(self, port, name):
        self.calls = 0
        orig = getattr(port, name)

        def wrapped(*a, **k):
            self.calls += 1
            return orig(*a, **k)

        setattr(port, name, wrapped)


def test_same_bytes_written_and_one_drain_per_batch(adapters):
    msgs = messages_to_send()
    want = expected_lines(msgs)
    written = {}
    for cls, how in (
        (slcanBus, "send"),
        (BufferedSlcanBus, "send"),
        (BufferedSlcanBus, "send_batch"),
        (slcanBus, "send_messages"),
    ):
        a = adapters()
        bus = open_bus(cls, a)
        a.host_bytes()
        drains = Counting(bus.serialPortOrig, "flush")
        writes = Counting(bus.serialPortOrig, "write")
        if how == "send":
            for m in msgs:
                bus.send(m, timeout=0.1)
        elif how == "send_batch":
            bus.send_batch(msgs, timeout=0.1)
        else:
            send_messages(bus, msgs, timeout=0.1)  # no send_batch: one send each
        written[cls, how] = a.host_bytes()
        assert written[cls, how] == want, (cls.__name__, how)
        assert bus.serialPortOrig.write_timeout == 0.1  # as stock send sets it
        batched = how == "send_batch"
        assert drains.calls == (1 if batched else len(msgs))
        assert writes.calls == (1 if batched else len(msgs))
        bus.shutdown()


def test_batch_with_an_unformattable_message_sends_those_before_it(adapters):
    a = adapters()
    bus = open_bus(BufferedSlcanBus, a)
    a.host_bytes()
    good = [can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False)]
    bad = can.Message(arbitration_id=0x124, data=b"\x02", is_extended_id=False)
    bad.arbitration_id = "0x124"  # a str: no slcan line for it
    with pytest.raises(ValueError):
        bus.send_batch(good + [bad] + good)
    assert a.host_bytes() == b"t123101\r"
    bus.send_batch([])  # nothing: nothing written
    assert a.host_bytes() == b""
    bus.shutdown()


def test_burst_in_far_fewer_reads(adapters):
    n = 3000
    data = b"".join(
        slcan_line(CanFrame(0x100 + i % 0x600, bytes((i & 0xFF, 1, 2)), False, False))
        for i in range(n)
    )
    reads = {}
    for cls in BUSES:
        a = adapters()
        bus = open_bus(cls, a)
        a.host_bytes()
        count = Counting(bus.serialPortOrig, "read")
        os.set_blocking(a.master, False)
        got, i = [], 0
        while True:  # fill the pty as far as it takes, drain without waiting, again
            try:
                i += os.write(a.master, data[i:]) if i < len(data) else 0
            except BlockingIOError:
                pass
            while (m := bus.recv(0.0)) is not None:
                got.append(m)
            if i >= len(data):
                got += drain(bus, 0.1)
                break
        os.set_blocking(a.master, True)
        assert [m.data[0] for m in got] == [k & 0xFF for k in range(n)]
        reads[cls] = count.calls
        bus.shutdown()
    assert reads[slcanBus] >= len(data)  # one per byte
    assert reads[BufferedSlcanBus] < n / 10  # what is waiting, at once (4 KiB a pty read)


def test_timeouts(adapters):
    a = adapters()
    bus = open_bus(BufferedSlcanBus, a)
    a.host_bytes()
    reads = Counting(bus.serialPortOrig, "read")
    assert bus.recv(0.0) is None and reads.calls == 0  # nothing waiting: no blocking read
    t0 = time.monotonic()
    assert bus.recv(0.05) is None
    assert 0.05 <= time.monotonic() - t0 < 0.5
    # a line split across the timeout is completed by the next call
    a.write(b"t12")
    assert bus.recv(0.02) is None
    a.write(b"32AABB\r")
    assert fields(bus.recv(0.5)) == (0x123, False, False, False, False, 2, b"\xaa\xbb")
    # None waits until a line arrives
    threading.Timer(0.05, a.write, (b"t4561CC\r",)).start()
    assert bus.recv(None).arbitration_id == 0x456
    bus.shutdown()


def test_flush_drops_the_lines_already_read(adapters):
    for cls in BUSES:
        a = adapters()
        bus = open_bus(cls, a)
        a.host_bytes()
        a.write(b"t1001AA\rt2001BB\rt3001CC\r")
        time.sleep(0.02)
        assert bus.recv(0.5).arbitration_id == 0x100
        bus.flush()
        assert bus.recv(0.05) is None, cls.__name__
        bus.shutdown()


def test_entry_point_and_open_can_bus_resolution(adapters, monkeypatch):
    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    value = pyproject["project"]["entry-points"]["can.interface"]["slcan_buffered"]
    module, _, attr = value.partition(":")
    assert getattr(import_module(module), attr) is BufferedSlcanBus
    assert issubclass(BufferedSlcanBus, slcanBus)
    installed = [e for e in entry_points(group="can.interface") if e.name == "slcan_buffered"]
    for e in installed:  # when this checkout is installed, the metadata says the same
        assert e.value == value
    a = adapters()
    with open_can_bus(interface="slcan", channel=a.path, sleep_after_open=0) as bus:
        assert type(bus) is (slcanBus if slcan_mod.STOCK_SLCAN_READS_BUFFERED else BufferedSlcanBus)
    monkeypatch.setattr(slcan_mod, "STOCK_SLCAN_READS_BUFFERED", True)
    with open_can_bus(interface="slcan", channel=a.path, sleep_after_open=0) as bus:
        assert type(bus) is slcanBus  # a python-can with the fix: the stock bus
    with open_can_bus(interface="slcan_buffered", channel=a.path, sleep_after_open=0) as bus:
        assert type(bus) is BufferedSlcanBus  # asked for by name: always
    with open_can_bus(interface="virtual", channel="accel-rt-slcan-test") as bus:
        assert type(bus).__name__ == "VirtualBus"


def test_version_check():
    rel = slcan_mod._release
    assert rel("4.6.1") == (4, 6, 1) and rel("4.7.0rc1") == (4, 7, 0)
    assert rel("4.6.2.dev3+g1234") == (4, 6, 2) and rel("5.0") == (5, 0, 0)
    assert slcan_mod.FIRST_FIXED_RELEASE == (4, 7, 0)
    assert slcan_mod.STOCK_SLCAN_READS_BUFFERED == (rel(can.__version__) >= (4, 7, 0))


def test_can_source_sends_an_output_frame_with_one_drain(adapters):
    from accel_rt.drivers import CanSource
    from firmware_protocol import CanEncoder, Output

    out = Output(
        sequence=3,
        sample_index=7,
        acceleration_nms2=9_806_650_000,
        sigma=0.01,
        amplitude=0.03,
        flags=0,
    )
    msgs = CanEncoder().encode_messages(out)
    assert len(msgs) == 3
    for cls in BUSES:
        a = adapters()
        src = CanSource(lambda cls=cls, a=a: open_bus(cls, a))
        src.open()
        a.host_bytes()
        drains = Counting(src.bus.serialPortOrig, "flush")
        src.send_frame(out)
        assert a.host_bytes() == expected_lines(msgs)
        assert drains.calls == (1 if cls is BufferedSlcanBus else 3)
        src.close()


def test_batch_on_a_full_port_sleeps_then_times_out_like_stock(adapters):
    """The far side stopped reading: pyserial's write retries at once, in a loop, until its
    timeout (a core burnt); the batch sleeps instead and ends with the same error."""
    for cls in BUSES:
        a = adapters()
        bus = open_bus(cls, a)
        a.host_bytes()
        fill_until_refused(bus.serialPortOrig.fd)  # nobody reads the master now
        msgs = [can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False)] * 3
        c0, t0 = time.process_time(), time.monotonic()
        with pytest.raises(can.CanOperationError, match="Could not write to serial device"):
            send_messages(bus, msgs, timeout=0.2)
        cpu, wall = time.process_time() - c0, time.monotonic() - t0
        assert 0.2 <= wall < 1.0, cls.__name__
        if cls is BufferedSlcanBus:
            assert cpu < 0.25 * wall  # slept (the stock bus spins: cpu ≈ wall)
        a.host_bytes()  # drain, so shutdown's close line goes out
        bus.shutdown()


def fill_until_refused(fd, settle=0.1):
    """Write to ``fd`` until it refuses bytes for ``settle`` s (the pty moves its buffers
    along for a moment after the first refusal)."""
    refused_at = None
    while True:
        try:
            os.write(fd, b"x" * 256)
            refused_at = None
        except BlockingIOError:
            now = time.monotonic()
            refused_at = refused_at or now
            if now - refused_at > settle:
                return
            time.sleep(0.005)
