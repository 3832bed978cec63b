"""Emulator physics, scenarios and truth: the block integrator against accel_rt.sim."""

from pathlib import Path

import numpy as np
import pytest

from accel_rt import sim
from accel_rt.config import ConfigError
from accel_rt.emulator import (
    Device,
    Physics,
    Truth,
    load_scenario,
    load_truth,
    scenario_from_dict,
)

QUIET = {"noise": {"sigma_white": 0.0, "sigma_ar1": 0.0}}
SCENARIOS = sorted((Path(__file__).parent.parent / "tools" / "scenarios").glob("*.toml"))


def _scen(**tables):
    data = {k: dict(v) for k, v in QUIET.items()}
    data.update(tables)
    return scenario_from_dict(data)


def test_free_swing_in_blocks_matches_the_reference_pendulum():
    sc = _scen(scenario={"duration": 5})
    ph = Physics(sc)
    blocks = [ph.block(n) for n in (1, 7, 300, 1000, 692)]
    t = np.concatenate([b.t for b in blocks])
    x = np.concatenate([b.swing for b in blocks])
    i = sc.config.instrument
    ref = sim.swing(t, np.deg2rad(2.0), 0.3, i.omega, i.xi)
    assert np.max(np.abs(x - ref)) < 1e-10
    assert np.all(np.diff(t) > 0) and t[0] == 0.0


def test_a_step_moves_the_equilibrium_and_starts_a_swing_of_its_size():
    sc = _scen(
        scenario={"duration": 5},
        swing={"amplitude_deg": 0.0},
        profile={"value": 0.0, "steps": [[1.0, 0.5]]},
    )
    b = Physics(sc).block(3000)
    k = sc.config.instrument.k_alpha
    assert np.all(b.swing[:1000] == 0.0)
    theta = b.alpha_h + b.swing
    assert abs(theta[1000] - theta[999]) < 1e-3 * 0.5 / k  # the angle is continuous
    assert np.max(np.abs(b.swing[1000:])) == pytest.approx(0.5 / k, rel=1e-3)
    assert np.all(b.acceleration[1000:] == 0.5)


def test_kicks_add_swing_and_are_recorded():
    sc = _scen(
        scenario={"duration": 4},
        swing={"amplitude_deg": 0.0, "kicks": [[1.0, 1.5]], "kick_rate": 1.0, "kick_max_deg": 0.5},
    )
    ph = Physics(sc)
    b = ph.block(4000)
    assert np.all(b.swing[:1000] == 0.0) or ph.kicks[0][0] < 1.0
    assert any(abs(t - 1.0) < 1e-12 for t, _ in ph.kicks)
    assert np.max(np.abs(b.swing)) > np.deg2rad(1.0)


def test_noise_is_seeded_and_ar1_continues_across_blocks():
    base = {
        "noise": {"sigma_white": 0.0, "sigma_ar1": 1e-6, "rho": 0.99},
        "swing": {"amplitude_deg": 0.0},
        "scenario": {"duration": 100},
    }
    a = Physics(scenario_from_dict(base)).block(20000).angle
    ph = Physics(scenario_from_dict(base))
    b = np.concatenate([ph.block(n).angle for n in (5000, 3, 14997)])
    n_a = a - a.mean()
    assert np.std(n_a) == pytest.approx(1e-6, rel=0.2)
    # lag-1 correlation across the block joints is the AR(1) ρ
    d = b - b.mean()
    r1 = np.sum(d[1:] * d[:-1]) / np.sum(d * d)
    assert r1 == pytest.approx(0.99, abs=0.01)
    assert np.array_equal(Physics(scenario_from_dict(base)).block(100).angle, a[:100])


def test_clock_ppm_and_device_frames():
    sc = _scen(scenario={"duration": 1.0}, device={"clock_ppm": 100.0, "samples_per_frame": 7})
    dev = Device(sc)
    units = list(dev.units())
    blocks = [f for u in units for f in u.frames if hasattr(f, "angles")]
    infos = [f for u in units for f in u.frames if hasattr(f, "next_sample_index")]
    assert infos[0].flags == 1 and infos[0].next_sample_index == 0
    assert dev.dt == pytest.approx(1e-3 / 1.0001)
    n = sum(b.count for b in blocks)
    assert n == int(1.0 / dev.dt)
    assert all(b.count == 7 for b in blocks[:-1])
    assert [b.first_index for b in blocks] == list(range(0, n, 7))
    assert blocks[1].device_time_us == 7000  # device clock: index · δ0


def test_saturation_ends_a_frame_and_sets_the_status():
    sc = _scen(
        scenario={"duration": 0.5},
        swing={"amplitude_deg": 0.0},
        profile={"value": 0.0, "steps": [[0.2, 300.0]]},
        config={"instrument": {"k_alpha": 100.0}},
    )
    blocks = [f for u in Device(sc).units() for f in u.frames if hasattr(f, "angles")]
    sat = [b for b in blocks if b.status & 0x02]
    assert sat and all(max(abs(a) for a in b.angles) == 2**31 - 1 for b in sat)
    assert all(len({bool(b.status & 2)}) == 1 for b in blocks)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_shipped_scenarios_load(path):
    sc = load_scenario(path)
    assert sc.duration > 0 and sc.scoring_phases()


@pytest.mark.parametrize(
    "data, message",
    [
        ({"faults": {"bit_flop": {"rate": 1}}}, "faults.bit_flop: unknown key"),
        ({"faults": {"stall": {"probability": 0.1}}}, "faults.stall.probability = 0.1"),
        ({"faults": {"reboot": {}}}, "faults.reboot: give probability, rate or at"),
        ({"device": {"samples_per_frame": 300}}, "device.samples_per_frame = 300: must be ≤ 256"),
        ({"profile": {"ramps": [[2.0, 1.0, 0.1]]}}, "profile.ramps = [2.0, 1.0, 0.1]"),
        ({"config": {"instrument": {"delta0": 1.5e-10}}}, "instrument.delta0"),
        ({"scenario": {"duration": 0}}, "scenario.duration = 0: must be > 0"),
        ({"swing": {"kicks": [[1.0]]}}, "swing.kicks"),
    ],
)
def test_scenario_validation_names_key_value_and_reason(data, message):
    with pytest.raises(ConfigError, match=None) as exc:
        scenario_from_dict(data)
    assert message in str(exc.value)


def test_recorded_profile_from_csv(tmp_path):
    (tmp_path / "a.csv").write_text("t,a\n0,9.8\n1,9.9\n2,9.8\n")
    (tmp_path / "s.toml").write_text(
        '[profile]\nvalue = 0.0\ncsv = "a.csv"\n[noise]\nsigma_white = 0.0\nsigma_ar1 = 0.0\n'
    )
    b = Physics(load_scenario(tmp_path / "s.toml")).block(2001)
    assert b.acceleration[1000] == pytest.approx(9.9)
    assert b.acceleration[500] == pytest.approx(9.85)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_truth_round_trip(tmp_path, suffix):
    sc = _scen(scenario={"duration": 0.3}, faults={"bit_flip": {"at": [0.1]}})
    truth = Truth(sc)
    list(Device(sc, truth=truth, tail_guard=0.0).units())
    path = truth.save(tmp_path / f"truth{suffix}")
    back = load_truth(path)
    for col in ("t", "acceleration", "swing", "counts", "status", "index"):
        assert np.allclose(back.arrays[col], truth.data().arrays[col])
    assert [e["kind"] for e in back.events] == ["bit_flip"]
    assert back.events[0]["slot"] == 100 and back.meta["scenario"] == sc.name
