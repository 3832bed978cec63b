"""End to end with the emulator (accel_rt.emulator) on a real pty: every fault it can
inject is survived, counted and visible in the health frames; outputs track the truth."""

import threading
import time

import numpy as np
import pytest

from accel_rt.drivers import SerialPublisher, SerialSource
from accel_rt.emulator import Emulator, SerialPty, Truth
from accel_rt.emulator.scenario import FAULT_KINDS, scenario_from_dict
from accel_rt.interfaces import SinkBase
from accel_rt.stream import Pipeline
from accel_rt.stream.runtime import Runtime
from firmware_protocol import HealthState

FAULTS = {
    "bit_flip": {"probability": 0.01},
    "dropped_bytes": {"at": [1.2]},
    "drop_frame": {"at": [1.6]},
    "duplicate_frame": {"at": [2.0]},
    "garbage": {"at": [2.3, 2.4]},
    "reboot": {"at": [2.8]},
    "stall": {"at": [3.6], "duration": 0.4},
    "disconnect": {"at": [4.4], "duration": 0.4},
}


class Recorder(SinkBase):
    def __init__(self):
        self.healths, self.info, self.est = [], [], []

    def publish(self, frames, est, t):
        self.est.append(est)

    def health(self, frame, info):
        self.healths.append(frame)
        self.info.append(info)

    def close(self):
        pass


def cpu_pressure_us() -> int | None:
    """Microseconds some task waited for a CPU since boot (Linux PSI), None without it."""
    try:
        with open("/proc/pressure/cpu") as f:
            return int(f.readline().rsplit("total=", 1)[1])
    except (OSError, IndexError, ValueError):
        return None


def run_live(sc, transport, make_source, publisher, index_bits=32):
    """The emulator (real time, on ``transport``) against a Runtime reading
    ``make_source()`` and publishing back with ``publisher(source)``, until the scenario
    ends; the Recorder and the Runtime."""
    em = Emulator(sc, transport, pacing="realtime", truth=Truth(sc))
    stop = threading.Event()
    em_thread = threading.Thread(target=em.run, args=(stop,), daemon=True)
    em_thread.start()
    est = sc.config.build_estimator()
    src = make_source()
    rec = Recorder()
    pipe = Pipeline(est, max_gap=sc.config.estimator.max_gap, index_bits=index_bits)
    rt = Runtime(
        src,
        pipe,
        [publisher(src), rec],
        health_period=0.05,
        backoff=(0.02, 0.2),
        log=lambda m: None,
    )
    rt_thread = threading.Thread(target=rt.run, daemon=True)
    rt_thread.start()
    em_thread.join(20)
    time.sleep(0.3)
    rt.stop()
    rt_thread.join(5)
    stop.set()
    return rec, rt


def test_every_emulator_fault_is_survived_counted_and_reported(tmp_path):
    assert set(FAULTS) == set(FAULT_KINDS)
    sc = scenario_from_dict(
        {
            "scenario": {"duration": 6.0, "seed": 5},
            "config": {"estimator": {"window": 200, "compensation": "paper", "max_gap": 30}},
            "faults": FAULTS,
        }
    )
    link = tmp_path / "sensor"
    rec, rt = run_live(
        sc,
        SerialPty(link=str(link)),
        lambda: SerialSource(str(link), timeout=0.01),
        SerialPublisher,
    )
    last = rec.healths[-1]
    info = rec.info[-1]
    # bit flips, dropped bytes, garbage: CRC failures and resyncs
    assert last.crc_failures >= 1 and last.resyncs >= 2
    # dropped frame (and frames broken by faults): gaps with exact lost-sample counts
    assert last.gaps >= 1 and last.samples_lost >= 10
    assert last.duplicates >= 1  # the duplicated frame
    assert last.resets >= 1  # the reboot (DeviceInfo with BOOT)
    states = {h.state for h in rec.healths}
    assert HealthState.NO_DATA in states  # stall and disconnect are visible
    assert HealthState.TRACKING in states
    assert rt.reconnects >= 1 and info["restarts_link"] >= 1  # the disconnect
    assert info["restarts_info"] >= 2  # first info and the reboot
    # and the pipeline kept producing sensible outputs after all of it
    tail = rec.est[-1]
    assert len(tail) and np.all(np.abs(tail.acceleration - 9.80665) < 0.05)
    total = sum(len(e) for e in rec.est)
    assert total > 3000


def test_every_emulator_fault_over_slcan_on_pty(tmp_path):
    from accel_rt.drivers import CanPublisher, CanSource, slcan
    from accel_rt.emulator import SlcanPty
    from firmware_protocol import CanLayout

    # On CAN every sample is a message of its own: a 1 % per-frame bit-flip rate would put
    # a gap into nearly every 200-sample window, so TRACKING would be seen only by chance.
    # Scheduled flips inject the same fault kind deterministically.
    faults = dict(FAULTS, bit_flip={"at": [0.9, 1.05, 3.2]})
    sc = scenario_from_dict(
        {
            "scenario": {"duration": 6.0, "seed": 6, "transport": "slcan-pty"},
            "config": {"estimator": {"window": 200, "compensation": "paper", "max_gap": 30}},
            "faults": faults,
        }
    )
    link = tmp_path / "slcan"
    p = sc.config.protocol

    buses = []

    def bus():  # as `accel-rt run -i slcan` opens it: the buffered bus (python-can 4.6)
        buses.append(slcan.open_can_bus(interface="slcan", channel=str(link), sleep_after_open=0))
        return buses[-1]

    def source():
        return CanSource(bus, CanLayout(p.can_base_id, p.can_extended_id), timeout=0.01)

    psi0, t0 = cpu_pressure_us(), time.monotonic()
    rec, rt = run_live(sc, SlcanPty(link=str(link)), source, CanPublisher, index_bits=16)
    psi1, t1 = cpu_pressure_us(), time.monotonic()
    assert buses and all(type(b) is slcan.slcan_bus_class() for b in buses)
    last = rec.healths[-1]
    info = rec.info[-1]
    sent = 6.0 * 1000  # the scenario's samples, one message each
    # the host keeps up with the 1 kHz device (the stock bus, reading one byte per read(),
    # fell under 80 % on a loaded machine: issue 15); the rest is lost to the faults.
    # Unless other jobs starve this process of CPU: then the faults this test counts are
    # lost with the frames never read, and nothing here can be asserted.
    if last.frames_ok < 0.8 * sent and psi0 is not None:
        contended = (psi1 - psi0) * 1e-6 / (t1 - t0)
        if contended > 0.5:
            pytest.skip(
                f"the slcan host read {last.frames_ok} of {sent:.0f} frames while "
                f"tasks waited for a CPU {contended:.0%} of the time (Linux PSI): "
                "the machine is saturated by other jobs"
            )
    assert last.frames_ok >= 0.8 * sent
    assert last.crc_failures >= 1  # bit flips and dropped bytes: E2E CRC-8 failures
    assert last.gaps >= 1 and last.samples_lost >= 1
    assert last.duplicates >= 1
    assert last.resets >= 1
    states = {h.state for h in rec.healths}
    assert HealthState.NO_DATA in states and HealthState.TRACKING in states
    assert rt.reconnects >= 1 and info["restarts_link"] >= 1
    tail = rec.est[-1]
    assert len(tail) and np.all(np.abs(tail.acceleration - 9.80665) < 0.05)
