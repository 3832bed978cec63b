"""``accel-rt emulate --sensors N``: several emulated sensors on one link.

Real ptys read with pyserial, slcan on a pty read with python-can's stock slcan interface,
python-can virtual buses; decoded with firmware_protocol's decoders and checked against
each sensor's truth, against the single-sensor emulator of the commit before this feature
(run from git), and against independent computations (projections, frequencies)."""

import collections
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest
import serial

from accel_rt import cli
from accel_rt.config import ConfigError
from accel_rt.emulator import (
    CanBusTransport,
    Emulator,
    MemoryCan,
    MemorySerial,
    SerialPty,
    SlcanPty,
    Truth,
    acceleration_vector,
    default_axes,
    load_truth,
    scenario_from_dict,
    sensor_scenario,
)
from firmware_protocol import (
    CanDecoder,
    CanDeviceScanner,
    CanLayout,
    DeviceInfo,
    Request,
    SampleBlock,
    SerialDecoder,
    encode_can,
    encode_serial,
    to_can_message,
)

ROOT = Path(__file__).resolve().parent.parent
#: the single-sensor emulator this feature started from (branch h3, protocol 1.2)
BEFORE = "daeab8e"


def _scenario(duration=1.5, sensors=3, seed=5, **tables):
    """``sensors``: the count, or the whole [sensors] table (count 3 unless it says)."""
    table = dict(sensors) if isinstance(sensors, dict) else {"count": sensors}
    if "axes" not in table:
        table.setdefault("count", 3)
    return scenario_from_dict(
        {
            "scenario": {"duration": duration, "seed": seed},
            "config": {"estimator": {"window": 300}},
            "sensors": table,
            **tables,
        }
    )


def _start(em):
    box = {}
    th = threading.Thread(target=lambda: box.update(rep=em.run()), daemon=True)
    th.start()
    return th, box


def _read_pty(tr, th, seconds=8.0, request=None):
    port = serial.Serial(tr.path, baudrate=921600, timeout=0.05)
    if request is not None:
        time.sleep(0.3)
        port.write(encode_serial(request))
    dec = SerialDecoder()
    items = []
    t_end = time.monotonic() + seconds
    while th.is_alive() and time.monotonic() < t_end:
        items += list(dec.feed(port.read(4096)))
    time.sleep(0.1)
    items += list(dec.feed(port.read(65536)))
    th.join(5)
    port.close()
    tr.close()
    return items, dec


def _check_streams(items, truth, n_sensors, *, bits=32):
    """(a): each sensor's samples are its truth's counts, in order, with its own indices."""
    for k in range(n_sensors):
        t = truth.of_sensor(k)
        blocks = [i for i in items if isinstance(i, SampleBlock) and i.sensor == k]
        mask = (1 << bits) - 1
        got = [a & 0xFFFF_FFFF for b in blocks for a in b.angles]
        assert got == [c & 0xFFFF_FFFF for c in t.counts.tolist()], f"sensor {k}"
        expect = 0
        for b in blocks:  # contiguous, from 0: the sensor's own index counter
            assert b.first_index == expect & mask, f"sensor {k}"
            expect += b.count
        infos = [i for i in items if isinstance(i, DeviceInfo) and i.sensor == k]
        assert infos[0].flags & 1 and infos[0].device_serial == 1 + k  # its own BOOT info


def test_three_sensors_over_one_serial_pty_each_equal_to_its_truth():
    sc = _scenario(1.5)
    tr = SerialPty()
    em = Emulator(sc, tr, truth=Truth(sc))
    th, box = _start(em)
    items, dec = _read_pty(tr, th)
    assert dec.stats.bad_crc == 0 and dec.stats.bytes_skipped == 0
    truth = em.truth_data()
    assert truth.sensors == [0, 1, 2] and truth.t.size == 3 * 1500
    _check_streams(items, truth, 3)
    # interleaved in time order as one multiplexed link carries them: sample frames of the
    # same instant go out together, in sensor order
    blocks = [(i.first_index, i.sensor) for i in items if isinstance(i, SampleBlock)]
    assert blocks == sorted(blocks)
    assert box["rep"].achieved_rate == pytest.approx(1000.0, rel=0.05)  # loose: loaded machine
    assert [r["samples_sent"] for r in box["rep"].sensors] == [1500] * 3


def test_each_sensor_has_its_own_physics():
    sc = _scenario(4.0, sensors=4, swing={"amplitude_deg": 1.0})
    em = Emulator(sc, MemorySerial(), pacing="fast", wait_for_host=0)
    em.run()
    info = em.sensor_info()
    truth = em.truth_data()
    freqs = []
    for k, row in enumerate(info):
        t = truth.of_sensor(k)
        x = t.swing
        # frequency from the zero crossings of the true swing (independent of the physics)
        up = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
        tz = t.t[up] - x[up] * (t.t[up + 1] - t.t[up]) / (x[up + 1] - x[up])
        f = (len(tz) - 1) / (tz[-1] - tz[0])
        assert f == pytest.approx(row["frequency_hz"], rel=2e-3)
        freqs.append(f)
        # noise: the measured angle minus the true angle
        resid = t.angle - (t.alpha_h + t.swing)
        want = np.hypot(row["sigma_white"], row["sigma_ar1"])
        assert np.std(resid) == pytest.approx(want, rel=0.25)
    assert len({round(f, 3) for f in freqs}) == 4  # all different, a few % apart
    assert max(freqs) / min(freqs) < 1.07
    assert len({row["xi"] for row in info}) == 4
    assert [row["serial"] for row in info] == [1, 2, 3, 4]


def test_each_sensor_measures_the_vector_projected_on_its_axis():
    axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.6, 0.0, 0.8]]
    sc = _scenario(
        2.0,
        profile={
            "value": 9.8,
            "steps": [[0.5, 0.01]],
            "vector": [0.3, -0.2, 0.0],
            "vector_steps": [[1.0, 0.0, 0.05, 0.0]],
            "vector_ramps": [[1.2, 1.6, 0.02, 0.0, -0.01]],
        },
        sensors={"axes": axes, "direction": [0.0, 0.0, 1.0]},
    )  # 4 sensors: one per axis
    em = Emulator(sc, MemorySerial(), pacing="fast", wait_for_host=0)
    em.run()
    truth = em.truth_data()
    for k, axis in enumerate(axes):
        t = truth.of_sensor(k).t
        # A(t) = a(t)·z + V(t), written out independently of the emulator
        a = 9.8 + 0.01 * (t >= 0.5)
        ramp = np.clip((t - 1.2) / 0.4, 0.0, 1.0)
        vec = np.stack([0.3 + 0.02 * ramp, -0.2 + 0.05 * (t >= 1.0), a - 0.01 * ramp], axis=1)
        assert np.allclose(truth.of_sensor(k).acceleration, vec @ np.array(axis), atol=1e-12)
        assert np.allclose(acceleration_vector(sc, t), vec, atol=1e-12)


def test_the_default_axes_are_a_triad_and_an_isotropic_cone():
    for n in (3, 4, 5, 6):
        h = np.array(default_axes(n))
        assert np.allclose(h.T @ h, n / 3 * np.eye(3), atol=1e-12)
        assert np.allclose(np.linalg.norm(h, axis=1), 1.0)
    z = (0.0, 0.0, 1.0)
    assert default_axes(1, z) == (z,) and default_axes(2, z) == (z, z)
    # the default instrument stands 2° off level: the triad's sensors read different g parts
    em = Emulator(_scenario(0.2), MemorySerial(), pacing="fast", wait_for_host=0)
    a0 = [row["acceleration0"] for row in em.sensor_info()]
    assert len({round(a, 3) for a in a0}) == 3
    assert np.linalg.norm(np.array(a0)) == pytest.approx(9.80665, rel=1e-12)  # orthonormal


def _serial_frames(data: bytes, sensor: int) -> list[bytes]:
    """The frames of one sensor on a serial stream, as bytes (decoded and re-encoded: an
    intact frame re-encodes to its own bytes)."""
    return [
        encode_serial(f)
        for f in SerialDecoder().feed(data)
        if isinstance(f, SampleBlock | DeviceInfo) and f.sensor == sensor
    ]


SENSOR_FAULTS = {
    "bias_step": {"at": [0.8], "bias": -2e-3},
    "stuck": {"at": [0.6], "duration": 0.3},
    "noise_burst": {"at": [0.5], "sigma": 5e-5},
    "silence": {"at": [0.7], "duration": 0.2},
    "bit_flip": {"probability": 0.1, "bits": 2},
    "drop_frame": {"at": [0.9]},
    "reboot": {"at": [1.0]},
    "stall": {"at": [0.5], "duration": 0.2},
}


@pytest.mark.parametrize("kind", sorted(SENSOR_FAULTS))
def test_a_fault_on_one_sensor_changes_only_that_sensors_frames_serial(kind):
    clean = _scenario(2.0)
    faulty = _scenario(2.0, faults={kind: {**SENSOR_FAULTS[kind], "sensor": 1}})
    runs = []
    for sc in (clean, faulty):
        tr = MemorySerial()
        em = Emulator(sc, tr, pacing="fast", wait_for_host=0)
        em.run()
        runs.append((bytes(tr.data), em.truth_data()))
    (d0, t0), (d1, t1) = runs
    for k in (0, 2):  # the other sensors: the same bytes, frame by frame, and the same truth
        assert _serial_frames(d1, k) == _serial_frames(d0, k)
        assert np.array_equal(t1.of_sensor(k).counts, t0.of_sensor(k).counts)
        assert np.array_equal(t1.of_sensor(k).status, t0.of_sensor(k).status)
    if kind == "stall":  # held, not lost: the same frames, later in the stream
        assert _serial_frames(d1, 1) == _serial_frames(d0, 1)
        order = [[f.sensor for f in SerialDecoder().feed(d)] for d in (d0, d1)]
        assert order[0] != order[1]
    else:
        assert _serial_frames(d1, 1) != _serial_frames(d0, 1)
    (ev,) = [e for e in t1.events if e["kind"] == kind][:1]
    assert ev["sensor"] == 1
    assert all(e["sensor"] == 1 for e in t1.events if e["kind"] == kind)
    s1, c1 = t1.of_sensor(1), t0.of_sensor(1)
    if kind == "bias_step":  # the angle steps by bias/K_α from the onset, for good
        on = s1.t >= 0.8
        d = (s1.angle - c1.angle)[on]
        assert np.allclose(d, -2e-3 / 100.0) and np.all(s1.angle[~on] == c1.angle[~on])
    elif kind == "stuck":
        on = (s1.t >= 0.6) & (s1.t < 0.9)
        assert np.unique(s1.counts[on]).size == 1 and np.all(s1.counts[~on] == c1.counts[~on])
    elif kind == "silence":
        blocks = [f for f in SerialDecoder().feed(d1) if isinstance(f, SampleBlock)]
        idx = [b.first_index for b in blocks if b.sensor == 1]
        lost = np.diff(idx).max() - 10  # 0.2 s of samples never sent: the index ran on
        assert 200 <= lost <= 210 and np.sum(s1.status == 9) == lost


@pytest.mark.parametrize("kind", ["bias_step", "bit_flip", "silence", "reboot"])
def test_a_fault_on_one_sensor_changes_only_that_sensors_messages_can(kind):
    clean = _scenario(1.5)
    faulty = _scenario(1.5, faults={kind: {**SENSOR_FAULTS[kind], "sensor": 2}})
    frames = []
    for sc in (clean, faulty):
        tr = MemoryCan(fd=True)
        em = Emulator(sc, tr, pacing="fast", wait_for_host=0)
        em.run()
        frames.append(tr.frames)

    def block(fs, base):
        return [f for f in fs if 0 <= f.arbitration_id - base < 16]

    for base in (0x100, 0x110):
        assert block(frames[1], base) == block(frames[0], base)
    assert block(frames[1], 0x120) != block(frames[0], 0x120)


def _old_emulator_digests(tmp_path, script: str) -> str:
    """Run ``script`` with the emulator of commit BEFORE (from git) and return its stdout."""
    git = shutil.which("git")
    if git is None:
        pytest.skip("git is not available")
    old = tmp_path / "before"
    old.mkdir()
    archive = subprocess.run(
        [git, "-C", str(ROOT), "archive", BEFORE, "accel_rt", "firmware_protocol"],
        capture_output=True,
    )
    if archive.returncode != 0:
        pytest.skip(f"commit {BEFORE} not in this repository")
    subprocess.run(["tar", "-x", "-C", str(old)], input=archive.stdout, check=True)
    out = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(old), "PATH": "/usr/bin:/bin"},
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


DIGEST_SCRIPT = """
import hashlib
from accel_rt.emulator import Emulator, MemorySerial, MemoryCan, scenario_from_dict
FAULTS = {"bit_flip": {"probability": 0.02}, "drop_frame": {"at": [0.7]},
          "duplicate_frame": {"at": [1.1]}, "garbage": {"at": [0.5, 1.3]},
          "reboot": {"at": [1.6]}, "stall": {"at": [0.9], "duration": 0.1},
          "dropped_bytes": {"rate": 1.0}, "disconnect": {"at": [1.9], "duration": 0.1}}
for kind, fd in (("serial", False), ("can", False), ("can", True)):
    for faults in ({}, FAULTS):
        sc = scenario_from_dict({"scenario": {"duration": 2.5, "seed": 7},
                                 "faults": faults, "swing": {"kick_rate": 1.0}})
        if hasattr(sc, "with_sensors"):
            sc = sc.with_sensors(1)
        tr = MemorySerial() if kind == "serial" else MemoryCan(fd=fd)
        Emulator(sc, tr, pacing="fast", wait_for_host=0).run()
        h = hashlib.sha256()
        if kind == "serial":
            h.update(bytes(tr.data))
        else:
            for f in tr.frames:
                h.update(f.arbitration_id.to_bytes(4, "little")
                         + bytes([f.is_fd, f.is_extended_id]) + f.data)
        print(kind, fd, bool(faults), h.hexdigest())
"""


def test_one_sensor_is_byte_identical_to_the_emulator_before_this_feature(tmp_path):
    before = _old_emulator_digests(tmp_path, DIGEST_SCRIPT)
    now = subprocess.run(
        [sys.executable, "-c", DIGEST_SCRIPT],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
        timeout=120,
    )
    assert now.returncode == 0, now.stderr
    assert len(before.splitlines()) == 6 and now.stdout == before


def test_one_sensor_over_a_pty_is_the_plain_single_sensor_stream():
    """--sensors 1 through the real pty: sensor-0 frames only (plain types, byte 3 = 0)."""
    sc = _scenario(1.0, sensors=1)
    tr = SerialPty()
    em = Emulator(sc, tr, truth=Truth(sc))
    th, _ = _start(em)
    port = serial.Serial(tr.path, timeout=0.05)
    raw = bytearray()
    t_end = time.monotonic() + 6
    while th.is_alive() and time.monotonic() < t_end:
        raw += port.read(4096)
    raw += port.read(65536)
    th.join(5)
    port.close()
    tr.close()
    mem = MemorySerial()
    Emulator(sc, mem, pacing="fast", wait_for_host=0).run()
    assert bytes(raw) == bytes(mem.data)  # the same bytes, paced or not
    assert all(f.sensor == 0 for f in SerialDecoder().feed(bytes(raw)))


def test_a_request_to_sensor_k_is_answered_by_sensor_k_only():
    sc = _scenario(1.2)
    tr = SerialPty()
    em = Emulator(sc, tr)
    th, box = _start(em)
    items, _ = _read_pty(tr, th, request=Request(1, sensor=1))
    replies = [i for i in items if isinstance(i, DeviceInfo) and i.flags & 2]
    assert len(replies) == 1 and replies[0].sensor == 1 and replies[0].device_serial == 2
    assert 0 < replies[0].next_sample_index < 1200
    assert [r["requests"] for r in box["rep"].sensors] == [0, 1, 0]


def test_a_request_to_a_sensor_the_link_does_not_have_is_not_answered():
    sc = _scenario(1.0)
    tr = SerialPty()
    em = Emulator(sc, tr)
    th, box = _start(em)
    items, _ = _read_pty(tr, th, request=Request(1, sensor=7))
    assert not [i for i in items if isinstance(i, DeviceInfo) and i.flags & 2]
    assert box["rep"].requests_ignored == 1 and box["rep"].requests == 0


def test_can_each_sensor_on_its_own_base_id_found_by_the_scanner():
    sc = _scenario(1.0, sensors={"can_base_ids": [0x100, 0x140, 0x180]})
    with (
        can.Bus(interface="virtual", channel="emu-sensors", receive_own_messages=False) as dev,
        can.Bus(interface="virtual", channel="emu-sensors") as host,
    ):
        em = Emulator(sc, CanBusTransport(dev), pacing="fast", wait_for_host=0)
        em.run()
        msgs = []
        while (m := host.recv(0.01)) is not None:
            msgs.append(m)
    scan = CanDeviceScanner()
    found = {}
    for m in msgs:
        for lay, info in scan.feed(m):
            found.setdefault(lay.base_id, info)
    assert sorted(found) == [0x100, 0x140, 0x180]
    assert [(found[b].sensor, found[b].device_serial) for b in sorted(found)] == [
        (0, 1),
        (1, 2),
        (2, 3),
    ]
    # every sensor's samples on its block equal its truth
    truth = em.truth_data()
    items = []
    decs = [CanDecoder(CanLayout(b), sensor=k) for k, b in enumerate((0x100, 0x140, 0x180))]
    for m in msgs:
        for d in decs:
            items += [i for i in d.feed(m) if not isinstance(i, DeviceInfo)]
    assert all(d.stats.bad_crc == 0 and d.stats.counter_jumps == 0 for d in decs)
    for k in range(3):
        got = [a for i in items if isinstance(i, SampleBlock) and i.sensor == k for a in i.angles]
        assert got == truth.of_sensor(k).counts.tolist()


def test_slcan_pty_three_sensors_and_a_request_on_one_block():
    sc = _scenario(1.0, device={"samples_per_frame": 14})
    tr = SlcanPty(fd=True)
    em = Emulator(sc, tr, truth=Truth(sc))
    th, _ = _start(em)
    bus = can.Bus(interface="slcan", channel=tr.path, sleep_after_open=0)
    time.sleep(0.3)
    for m in (to_can_message(f) for f in encode_can(Request(1), 0, CanLayout(0x110))):
        bus.send(m)
    decs = [CanDecoder(CanLayout(0x100 + 0x10 * k), sensor=k) for k in range(3)]
    scan = CanDeviceScanner()
    items, found = [], {}
    t_end = time.monotonic() + 8
    while time.monotonic() < t_end:
        msg = bus.recv(0.05)
        if msg is None and not th.is_alive():
            break
        if msg is None:
            continue
        for lay, info in scan.feed(msg):
            found.setdefault(lay.base_id, info.sensor)
        for d in decs:
            items += d.feed(msg)
    bus.shutdown()
    th.join(5)
    tr.close()
    assert found == {0x100: 0, 0x110: 1, 0x120: 2}
    replies = [i for i in items if isinstance(i, DeviceInfo) and i.flags & 2]
    assert [(r.sensor, r.device_serial) for r in replies] == [(1, 2)]
    _check_streams(items, em.truth_data(), 3, bits=16)


def test_overlapping_or_misfitting_can_base_ids_are_refused():
    sc = _scenario(1.0, sensors={"can_base_ids": [0x100, 0x108, 0x200]})
    with pytest.raises(ConfigError, match="sensor 1 .*0x108.* shares ids with sensor 0"):
        Emulator(sc, MemoryCan(), pacing="fast", wait_for_host=0)
    sc = _scenario(1.0, sensors={"count": 2, "can_base_ids": [0x100, 0x7F8]})
    with pytest.raises(ConfigError, match="does not fit the id space"):
        Emulator(sc, MemoryCan(), pacing="fast", wait_for_host=0)


@pytest.mark.parametrize(
    ("tables", "message"),
    [
        ({"faults": {"garbage": {"at": [1.0], "sensor": 1}}}, "faults.garbage.sensor = 1"),
        ({"faults": {"stuck": {"at": [1.0], "sensor": 3}}}, "there are 3 sensors"),
        ({"faults": {"bias_step": [{"at": [1.0]}, {"at": [2.0], "sensor": 1}]}}, "two bias_step"),
        ({"sensors": {"count": 3, "axes": [[1, 0, 0], [0, 1, 0]]}}, "gives 2 axes"),
        ({"sensors": {"axes": [[1, 1, 0], [0, 1, 0], [0, 0, 1]]}}, "must be a unit vector"),
        ({"faults": {"noise_burst": {"at": [1.0], "sigma": -1}}}, "noise_burst.sigma = -1"),
    ],
)
def test_bad_sensor_keys_name_the_key_and_the_reason(tables, message):
    with pytest.raises(ConfigError, match=message):
        _scenario(1.0, **tables)


def test_two_faults_of_a_kind_on_two_sensors():
    sc = _scenario(
        1.0, faults={"bias_step": [{"at": [0.3], "sensor": 0}, {"at": [0.6], "sensor": 2}]}
    )
    assert [f.sensor for f in sensor_scenario(sc, 0).faults] == [0]
    assert sensor_scenario(sc, 1).faults == ()
    assert [f.sensor for f in sensor_scenario(sc, 2).faults] == [2]


def test_a_link_fault_hits_every_sensor_at_once():
    sc = _scenario(2.0, faults={"disconnect": {"at": [0.8], "duration": 0.3}})
    tr = MemorySerial()
    em = Emulator(sc, tr, pacing="fast", wait_for_host=0)
    em.run()
    truth = em.truth_data()
    lost = [np.flatnonzero(truth.of_sensor(k).status == 4) for k in range(3)]
    assert lost[0].size > 250 and all(np.array_equal(lost[0], x) for x in lost[1:])


def test_emulate_command_three_sensors_truth_and_summaries(tmp_path):
    truth = tmp_path / "truth.csv"
    link = tmp_path / "dev"
    p = subprocess.Popen(
        [sys.executable, "-m", "accel_rt.cli", "emulate", "--sensors", "3", "--duration", "1",
         "--truth", str(truth), "--link", str(link), "--host-timeout", "20"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    line = p.stdout.readline()
    assert line.startswith("serial-pty: open ") and str(link) in line
    port = serial.Serial(str(link), timeout=0.05)
    dec = SerialDecoder()
    items = []
    t_end = time.monotonic() + 15
    while time.monotonic() < t_end:
        try:
            data = port.read(4096)
        except serial.SerialException:  # the emulator closed the pty: the run is over
            break
        items += list(dec.feed(data))
    port.close()
    _, err = p.communicate(timeout=10)
    assert p.returncode == 0, err
    t = load_truth(truth)
    assert t.sensors == [0, 1, 2] and t.t.size == 3000
    _check_streams(items, t, 3)
    assert [r["sensor"] for r in t.meta["sensors"]] == [0, 1, 2]
    for k in range(3):
        assert f"emulate: sensor {k}: serial {k + 1}, f " in err
        assert f"emulate: sensor {k}: 1000 samples in 100 transmissions" in err
    assert np.allclose(load_truth(truth).of_sensor(2).acceleration, t.of_sensor(2).acceleration)
    npz = t.save(tmp_path / "again.npz")
    assert np.array_equal(load_truth(npz).sensor, t.sensor)


def test_emulate_command_rejects_bad_sensor_options(capsys):
    assert cli.main(["emulate", "--sensors", "0", "--duration", "1"]) == 2
    assert "--sensors 0: must be 1" in capsys.readouterr().err
    args = ["emulate", "--sensors", "2", "--can-base-ids", "0x100", "--duration", "1"]
    assert cli.main(args) == 2
    assert "1 ids for 2 sensors" in capsys.readouterr().err


def test_the_truth_of_one_sensor_reads_as_before(tmp_path):
    sc = _scenario(0.5, sensors=1)
    em = Emulator(sc, MemorySerial(), pacing="fast", wait_for_host=0)
    em.run()
    for name in ("t.csv", "t.npz"):
        back = load_truth(em.truth.data().save(tmp_path / name))
        assert back.sensors == [0] and np.array_equal(back.counts, em.truth.data().counts)
    assert collections.Counter(e["kind"] for e in back.events) == collections.Counter()


def _pipeline_of(sc, items, sensor):
    """The runtime's pipeline serving ``sensor`` on its decoded items; a HostRecord of it."""
    from accel_rt.emulator import HostRecord
    from accel_rt.stream import Pipeline

    cfg = sc.config
    pipe = Pipeline(
        cfg.build_estimator(),
        hop=10,
        max_gap=cfg.estimator.max_gap,
        index_bits=32,
        angle_lsb=cfg.instrument.angle_lsb,
        sensor=sensor,
    )
    frames = pipe.outputs(pipe.feed(items, 0.0))
    c = pipe.stats.as_dict()
    c.update(gaps=pipe.tracker.gaps, samples_lost=pipe.tracker.samples_lost, outputs=len(frames))
    wire = b"".join(encode_serial(f) for f in frames)
    return HostRecord(wire, np.zeros(len(frames)), [], c, {"bytes_discarded": 0}, 32)


def test_a_silenced_sensor_is_a_gap_for_its_pipeline_only():
    from accel_rt.emulator import account_faults

    sc = _scenario(2.5, faults={"silence": {"at": [1.2], "duration": 0.3, "sensor": 1}})
    tr = MemorySerial()
    em = Emulator(sc, tr, pacing="fast", wait_for_host=0)
    em.run()
    items = list(SerialDecoder().feed(bytes(tr.data)))
    truth = em.truth_data()
    for k in range(3):
        mine = [i for i in items if getattr(i, "sensor", 0) == k]
        rec = _pipeline_of(em.scenarios[k], mine, k)
        acc = account_faults(truth.of_sensor(k), rec, em.scenarios[k])
        assert acc["lost_samples"]["ok"], (k, acc["lost_samples"])
        lost = rec.counters["samples_lost"]
        assert lost == (int(np.sum(truth.of_sensor(1).status == 9)) if k == 1 else 0)
        if k == 1:
            assert acc["silence"]["ok"] and 300 <= lost <= 310
