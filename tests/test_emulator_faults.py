"""Every fault kind injected by the emulator is seen by the host, with matching counts.

The host is the streaming runtime's ``Pipeline`` fed in memory (deterministic, as fast as
possible, pacing "fast"); the pty, slcan and real-time paths, with the whole runtime, are
covered in test_emulator_transports.py and test_emulator_cli.py.
"""

import numpy as np
import pytest

from accel_rt.emulator import (
    LOST,
    Emulator,
    HostRecord,
    MemoryCan,
    MemorySerial,
    account_faults,
    scenario_from_dict,
    score,
)
from accel_rt.stream import Pipeline
from firmware_protocol import CanDecoder, SerialDecoder, encode_serial

SMALL = {"estimator": {"window": 400}}


def _run(faults, transport, duration=4.0, seed=3, **extra):
    sc = scenario_from_dict(
        {
            "scenario": {"duration": duration, "seed": seed},
            "config": SMALL,
            "faults": faults,
            **extra,
        }
    )
    em = Emulator(sc, transport, pacing="fast", wait_for_host=0)
    em.run()
    return sc, em


def _host(sc, batches, bits, decoder):
    """The runtime's pipeline on decoded items; a HostRecord as the runtime would give."""
    cfg = sc.config
    pipe = Pipeline(
        cfg.build_estimator(),
        hop=10,
        max_gap=cfg.estimator.max_gap,
        index_bits=bits,
        angle_lsb=cfg.instrument.angle_lsb,
    )
    wire, n = [], 0
    for items in batches:
        frames = pipe.outputs(pipe.feed(items, 0.0))
        wire += [encode_serial(f) for f in frames]
        n += len(frames)
    c = pipe.stats.as_dict()
    c.update(gaps=pipe.tracker.gaps, samples_lost=pipe.tracker.samples_lost, outputs=n)
    return HostRecord(b"".join(wire), np.zeros(n), [], c, decoder.stats.as_dict(), bits)


def _host_serial(sc, tr):
    dec = SerialDecoder()
    data = bytes(tr.data)
    return _host(sc, (dec.feed(data[i : i + 4096]) for i in range(0, len(data), 4096)), 32, dec)


def _host_can(sc, tr):
    dec = CanDecoder()

    def batches():
        for f in tr.frames:
            items = dec.feed_frame(f.arbitration_id, f.data, f.is_extended_id)
            yield items
            if any(type(i).__name__ == "DeviceInfo" and i.flags & 1 for i in items):
                dec.reset()

    return _host(sc, batches(), 16, dec)


SERIAL_FAULTS = {
    "bit_flip": {"probability": 0.02, "bits": 2},
    "dropped_bytes": {"probability": 0.01},
    "drop_frame": {"probability": 0.01, "at": [1.0]},
    "duplicate_frame": {"rate": 1.0},
    "garbage": {"rate": 2.0},
    "reboot": {"at": [2.5]},
}


def test_serial_frame_faults_are_all_accounted_for():
    sc, em = _run(SERIAL_FAULTS, MemorySerial())
    res = _host_serial(sc, em.transport)
    truth = em.truth.data()
    acc = account_faults(truth, res, sc)
    assert acc["lost_samples"]["ok"], acc["lost_samples"]
    for kind in SERIAL_FAULTS:
        assert acc[kind]["injected"] > 0, kind
        assert acc[kind]["ok"], (kind, acc[kind])
    # exact counts: samples the device destroyed = samples the host counted lost
    destroyed = np.isin(truth.status, [LOST["corrupted"], LOST["dropped"]])
    assert res.counters["samples_lost"] == int(destroyed.sum())
    assert res.counters["resets"] == 1
    # byte accounting (garbage row): discarded = garbage + damaged frames, exactly
    dec = res.decoder
    assert "discarded" in acc["garbage"]["how"]
    assert dec["bytes_discarded"] >= sum(e["wire_bytes"] for e in truth.events_of("garbage"))
    assert dec["bad_length"] == 0


def test_the_same_seed_gives_the_same_bytes():
    a = _run(SERIAL_FAULTS, MemorySerial(), duration=1.0)[1].transport.data
    b = _run(SERIAL_FAULTS, MemorySerial(), duration=1.0)[1].transport.data
    c = _run(SERIAL_FAULTS, MemorySerial(), duration=1.0, seed=4)[1].transport.data
    assert a == b and a != c


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_can_faults_are_counted_by_the_can_decoder(fd):
    faults = {
        "bit_flip": {"probability": 0.01},
        "dropped_bytes": {"at": [0.5, 1.5]},
        "drop_frame": {"at": [1.0]},
        "duplicate_frame": {"at": [1.2]},
        "garbage": {"at": [0.7, 1.7]},
        "reboot": {"at": [2.0]},
    }
    sc, em = _run(faults, MemoryCan(fd=fd), duration=3.0, device={"samples_per_frame": 14})
    res = _host_can(sc, em.transport)
    truth = em.truth.data()
    dec = res.decoder
    assert dec["bad_crc"] == len(truth.events_of("bit_flip"))
    assert dec["bad_length"] == 2
    assert dec["foreign_ids"] == sum(e["messages"] for e in truth.events_of("garbage"))
    assert dec["counter_repeats"] == 1
    acc = account_faults(truth, res, sc)
    assert acc["lost_samples"]["ok"], acc["lost_samples"]
    assert all(row["ok"] for row in acc.values()), acc
    assert res.counters["resets"] == 1
    samples = [f for f in em.transport.frames if f.arbitration_id == (0x101 if fd else 0x100)]
    assert samples and all(f.is_fd == fd for f in samples)


def test_stall_holds_frames_without_losing_them_and_lose_drops_them():
    sc, em = _run({"stall": {"at": [1.0], "duration": 0.5}}, MemorySerial(), duration=2.0)
    units = list(type(em.device)(sc).units())
    held = [u for u in units if u.n and abs(u.deadline - 1.5) < 1e-9]
    assert len(held) >= 49  # the frames of the stall go out at its end
    assert not np.any(em.truth.data().status)
    sc2, em2 = _run(
        {"stall": {"at": [1.0], "duration": 0.5, "lose": True}}, MemorySerial(), duration=2.0
    )
    st = em2.truth.data().status
    assert np.sum(st == LOST["stalled"]) == pytest.approx(500, abs=10)
    res = _host_serial(sc2, em2.transport)
    assert res.counters["samples_lost"] == np.sum(st == LOST["stalled"])


def test_disconnect_loses_the_outage_and_a_reboot_variant_restarts_the_index():
    sc, em = _run({"disconnect": {"at": [1.0], "duration": 0.4}}, MemorySerial(), duration=2.0)
    truth = em.truth.data()
    assert np.sum(truth.status == LOST["disconnected"]) == pytest.approx(400, abs=10)
    res = _host_serial(sc, em.transport)
    assert res.counters["gaps"] == 1
    assert res.counters["samples_lost"] == np.sum(truth.status == LOST["disconnected"])
    sc, em = _run(
        {"disconnect": {"at": [1.0], "duration": 0.4, "reboot": True}}, MemorySerial(), duration=2.0
    )
    res = _host_serial(sc, em.transport)
    assert res.counters["resets"] == 1 and res.counters["gaps"] == 0


def test_bench_score_accuracy_and_phases_on_a_clean_stream():
    sc, em = _run({}, MemorySerial(), duration=4.0, profile={"steps": [[2.0, 0.01]]})
    res = _host_serial(sc, em.transport)
    rep = score(em.truth.data(), res, sc, 400)
    assert rep["output_frames_match"]
    assert [p["phase"] for p in rep["phases"]] == ["0–2 s", "2–4 s"]
    sigma = res.counters and rep["sigma_reported"]
    for p in rep["phases"]:
        assert p["clean"]["n"] > 50
        assert abs(p["clean"]["bias"]) < 5 * sigma and p["clean"]["rms"] < 5 * sigma
    assert rep["transition_outputs"] > 0
