"""Instrument configuration: TOML round trip, defaults, and errors that name key and reason."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from accel_rt.config import DEFAULT, ConfigError, SensorConfig, from_dict, load_config


def test_defaults_build_the_estimator_they_describe():
    est = DEFAULT.build_estimator(compensation="none")
    assert est.omega == pytest.approx(2 * math.pi * 5.0)
    assert est.window == 2000 and est.delta0 == 1e-3 and est.basis == "damped"


def test_toml_round_trip(tmp_path):
    cfg = from_dict(
        {
            "instrument": {"omega": 20.0, "xi": 0.002},
            "estimator": {"window": 1234, "nuisance_hz": [50, 100.0]},
            "protocol": {"can_base_id": 0x200, "can_fd": True},
        }
    )
    assert cfg.instrument.frequency_hz == pytest.approx(20.0 / (2 * math.pi))
    p = tmp_path / "cfg.toml"
    p.write_text(cfg.to_toml())
    again = load_config(p)
    assert again.instrument == cfg.instrument
    assert again.estimator == cfg.estimator
    assert again.protocol == cfg.protocol
    assert again.source == str(p)


@pytest.mark.parametrize(
    "doc,message",
    [
        ({"estimator": {"window": 3}}, "estimator.window = 3: need at least 4 samples"),
        ({"instrument": {"frequency_hz": 600.0}}, "ω·δ0 = 3.77 ≥ π"),
        ({"estimator": {"windw": 10}}, "estimator.windw: unknown key"),
        ({"estimatr": {}}, "estimatr: unknown section"),
        ({"noise": {"rho": 1.0}}, "noise.rho = 1.0: must lie strictly between"),
        ({"estimator": {"compensation": "magic"}}, "estimator.compensation = 'magic'"),
        ({"estimator": {"window": "2000"}}, "estimator.window = '2000': must be an integer"),
        ({"noise": {"sigma_white": 0.0, "sigma_ar1": 0.0}}, "zero variance"),
        ({"estimator": {"mismatch_p": 0.0}}, "estimator.mismatch_p = 0.0: a tail probability"),
        ({"estimator": {"mismatch_p": 0.7}}, "estimator.mismatch_p = 0.7: a tail probability"),
        ({"estimator": {"inflate_sigma": 1}}, "estimator.inflate_sigma = 1"),
        ({"instrument": {"frequency_hz": 5e-324}}, "frequency_hz = 5e-324: ω·δ0 underflows"),
    ],
)
def test_bad_values_name_the_key_the_value_and_the_reason(doc, message):
    with pytest.raises(ConfigError) as exc:
        from_dict(doc)
    assert message in str(exc.value)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[instrument\nxi = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_a_zero_sample_interval_is_refused_in_words(tmp_path):
    """δ0 = 0 (found by the config fuzzer: the checks divided by δ0 before refusing it):
    one sentence naming the key, no ZeroDivisionError."""
    from accel_rt.config import load_config

    path = tmp_path / "c.toml"
    path.write_text("[instrument]\ndelta0 = 0\n[estimator]\nnuisance_hz = [50.0]\n")
    with pytest.raises(ValueError, match=r"instrument\.delta0 = 0"):
        load_config(path)


def test_mismatch_keys_reach_the_estimator():
    from scipy.stats import chi2

    cfg = from_dict({"estimator": {"window": 400, "mismatch_p": 1e-3, "inflate_sigma": True}})
    est = cfg.build_estimator()
    assert est.mismatch_p == 1e-3 and est.inflate_sigma is True
    assert est.mismatch_threshold == pytest.approx(chi2.isf(1e-3, est.dof), rel=1e-12)


# --- [[sensor]] tables and [vector] (issue 16) -------------------------------------------

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"

TRIAD = """
[instrument]
frequency_hz = 5.0
xi = 1e-3
[estimator]
window = 1500
[protocol]
can_base_id = 0x200
[[sensor]]
name = "x"
axis = [2, 0, 0]
[sensor.instrument]
frequency_hz = 5.1
[[sensor]]
name = "y"
sensor = 7
axis = [0, 1, 0]
noise = {sigma_white = 3e-6}
[[sensor]]
name = "z"
can_base_id = 0x300
axis = [0, 0, 1]
[sensor.instrument]
omega = 30.0
[sensor.estimator]
window = 800
nuisance_hz = [50.0]
"""


def test_sensor_tables_inherit_the_top_level_key_by_key():
    cfg = from_dict(tomllib.loads(TRIAD), "triad.toml")
    x, y, z = cfg.sensors
    assert all(isinstance(s, SensorConfig) for s in cfg.sensors)
    assert [s.name for s in cfg.sensors] == ["x", "y", "z"]
    # the serial id defaults to the table's index; the CAN block to base + 0x10·id
    assert [s.sensor for s in cfg.sensors] == [0, 7, 2]
    assert [s.can_base_id for s in cfg.sensors] == [0x200, 0x270, 0x300]
    assert x.axis == (1.0, 0.0, 0.0)  # normalised
    assert x.instrument.frequency_hz == 5.1 and x.instrument.xi == 1e-3  # one key overridden
    assert x.noise == cfg.noise and x.estimator == cfg.estimator
    assert y.noise.sigma_white == 3e-6 and y.noise.sigma_ar1 == cfg.noise.sigma_ar1
    assert y.instrument == cfg.instrument
    assert z.instrument.omega == pytest.approx(30.0)
    assert z.estimator.window == 800 and z.estimator.nuisance_hz == (50.0,)
    assert z.estimator.basis == cfg.estimator.basis
    assert z.build_estimator(compensation="none").window == 800  # a full Config
    assert cfg.vector.enabled is False and cfg.vector_combiner() is None


def test_an_override_of_the_top_level_reaches_the_sensors_that_do_not_set_the_key():
    cfg = from_dict(tomllib.loads(TRIAD), "triad.toml")
    over = from_dict({"estimator": {"window": 600}, "protocol": {"can_base_id": 0x100}}, "cli", cfg)
    assert [s.estimator.window for s in over.sensors] == [600, 600, 800]
    assert [s.can_base_id for s in over.sensors] == [0x100, 0x170, 0x300]


def test_sensor_tables_round_trip_through_to_toml(tmp_path):
    vector = "[vector]\nenabled = true\nparity_p = 1e-3\ncan_base_id = 0x500\n"
    cfg = from_dict(tomllib.loads(TRIAD + vector), "t")
    assert cfg.vector.can_base_id == 0x500
    p = tmp_path / "again.toml"
    p.write_text(cfg.to_toml())
    again = load_config(p)
    assert again.sensor_tables == cfg.sensor_tables and again.vector == cfg.vector
    for a, b in zip(again.sensors, cfg.sensors, strict=True):
        assert (a.instrument, a.noise, a.estimator, a.protocol) == (
            b.instrument,
            b.noise,
            b.estimator,
            b.protocol,
        )
        assert (a.name, a.sensor, a.axis) == (b.name, b.sensor, b.axis)
    assert "[vector]" not in DEFAULT.to_toml() and "[[sensor]]" not in DEFAULT.to_toml()


def test_without_sensor_tables_each_discovered_sensor_takes_the_top_level_values():
    cfg = from_dict({"instrument": {"frequency_hz": 4.0}, "protocol": {"can_base_id": 0x400}})
    assert cfg.sensors == ()
    s3 = cfg.for_discovered_sensor(3)
    assert (s3.name, s3.sensor, s3.axis, s3.can_base_id) == ("s3", 3, None, 0x430)
    assert s3.instrument == cfg.instrument and s3.estimator == cfg.estimator
    assert cfg.for_discovered_sensor(0, can_base_id=0x500).can_base_id == 0x500
    with pytest.raises(ConfigError, match=r"discovered sensor 255: a sensor id must lie in"):
        cfg.for_discovered_sensor(255)
    with pytest.raises(ConfigError, match=r"discovered sensor 200: can_base_id \(by default"):
        cfg.for_discovered_sensor(200)  # 0x400 + 0xC80 is beyond the 11-bit ids


def _sensors(*tables, **top):
    return {**top, "sensor": [dict(t) for t in tables]}


X, Y, Z = (
    {"name": n, "axis": a} for n, a in (("x", [1, 0, 0]), ("y", [0, 1, 0]), ("z", [0, 0, 1]))
)


@pytest.mark.parametrize(
    "doc,message",
    [
        (_sensors({"axis": [1, 0, 0]}), "sensor[0]: name is missing"),
        (_sensors({"name": "a b"}), "sensor[0]: name = 'a b': must be a letter, then"),
        (_sensors({"name": "3x"}), "sensor[0]: name = '3x': must be a letter"),
        (_sensors(X, {"name": "x"}), "sensor[1] 'x': name = 'x': already the name of sensor[0]"),
        (
            _sensors(X, {"name": "y", "sensor": 0}),
            "sensor[1] 'y': sensor = 0: already the sensor id of sensor[0] 'x'",
        ),
        (
            _sensors({"name": "a", "sensor": 255}),
            "sensor[0] 'a': sensor = 255: a serial sensor id must lie in [0, 254]",
        ),
        (_sensors({"name": "a", "sensor": "1"}), "sensor[0] 'a': sensor = '1': must be an integer"),
        (
            _sensors({"name": "a", "sensor": 200}),
            "sensor[0] 'a': can_base_id (by default protocol.can_base_id + 0x10·sensor = "
            "0xD80): must leave room",
        ),
        (
            _sensors({"name": "a", "can_base_id": 0x7F8}),
            "sensor[0] 'a': can_base_id = 0x7F8: must leave room for 16 ids",
        ),
        (
            _sensors(X, {"name": "y", "can_base_id": 0x108}),
            "sensor[1] 'y': can_base_id = 0x108 overlaps sensor[0] 'x' (0x100)",
        ),
        (
            _sensors({"name": "a", "axis": [0, 0, 0]}),
            "sensor[0] 'a': axis = [0, 0, 0]: a zero-length axis has no direction",
        ),
        (
            _sensors({"name": "a", "axis": [1, 0]}),
            "sensor[0] 'a': axis = [1, 0]: must be 3 numbers [x, y, z]",
        ),
        (
            _sensors({"name": "a", "axis": [1, float("nan"), 0]}),
            "sensor[0] 'a': axis contains nan: every value must be a finite number",
        ),
        (
            _sensors({"name": "a", "axis": [1, "0", 0]}),
            "sensor[0] 'a': axis = [1, '0', 0]: must be a list of numbers",
        ),
        (
            _sensors({"name": "a", "sensr": 1}),
            "sensor[0] 'a': sensr: unknown key in <dict> (known: name, sensor",
        ),
        (
            _sensors({"name": "a", "protocol": {"can_fd": True}}),
            "the bus settings are the top-level [protocol]",
        ),
        (
            _sensors({"name": "a", "instrument": {"xi": 1.5}}),
            "sensor[0] 'a': instrument.xi = 1.5: damping must satisfy",
        ),
        (
            _sensors({"name": "a", "instrument": {"frequency_hz": 600.0}}),
            "sensor[0] 'a': instrument.frequency_hz = 600.0: ω·δ0 = 3.77 ≥ π",
        ),
        (
            _sensors({"name": "a", "estimator": {"windw": 9}}),
            "sensor[0] 'a': estimator.windw: unknown key",
        ),
        (_sensors({"name": "a", "noise": 3}), "sensor[0] 'a': noise = 3: must be a table"),
        ({"sensor": {"name": "a"}}, "sensor: a single [sensor] table; write [[sensor]]"),
        ({"sensor": 3}, "sensor = 3: must be an array of tables ([[sensor]])"),
        (
            {"vector": {"enabled": True}},
            "vector.enabled = true: the vector needs at least 3 [[sensor]] tables",
        ),
        (
            _sensors(X, Y, {"name": "z"}, vector={"enabled": True}),
            "vector.enabled = true: sensor[2] 'z' has no axis",
        ),
        (
            _sensors(X, Y, {"name": "xy", "axis": [1, 1, 0]}, vector={"enabled": True}),
            "vector.enabled = true: sensors 'x', 'y', 'xy': the 3 input axes are coplanar "
            "(condition number",
        ),
        (_sensors(X, Y, Z, vector={"parity_p": 0.0}), "vector.parity_p = 0.0: a tail probability"),
        (_sensors(X, Y, Z, vector={"enable": True}), "vector.enable: unknown key"),
        (
            _sensors(X, Y, {**Z, "sensor": 15}, vector={"enabled": True}),
            "vector.can_base_id = 0x1F0 overlaps sensor[2] 'z' (0x1F0): the Vector block",
        ),
        (
            _sensors(X, Y, {**Z, "sensor": 16}, vector={"enabled": True, "can_base_id": 0x400}),
            "vector.enabled = true: sensor[2] 'z' has sensor = 16: the Vector frame names its "
            "sensors 0 … 15",
        ),
        (_sensors(X, vector={"can_base_id": 0x7F9}), "vector.can_base_id = 2041: must leave room"),
    ],
)
def test_bad_sensor_tables_name_the_sensor_the_key_the_value_and_the_reason(doc, message):
    with pytest.raises(ConfigError) as exc:
        from_dict(doc)
    assert message in str(exc.value)
    assert "\n" not in str(exc.value)


def test_a_top_level_value_a_sensor_inherits_is_checked_for_that_sensor():
    """δ0 at the top, a high frequency in one sensor: that sensor is refused in words."""
    doc = _sensors({"name": "a", "instrument": {"frequency_hz": 40.0}}, instrument={"delta0": 0.02})
    with pytest.raises(ConfigError, match=r"sensor\[0\] 'a': instrument.frequency_hz = 40.0"):
        from_dict(doc)


def test_the_vector_combiner_takes_the_sensor_axes_in_file_order():
    cfg = from_dict(_sensors(Z, X, Y, {"name": "d", "axis": [1, 1, 1]}, vector={"enabled": True}))
    c = cfg.vector_combiner()
    assert c.n_sensors == 4 and c.parity_p == 1e-4
    np.testing.assert_allclose(c.axes[0], [0, 0, 1])
    np.testing.assert_allclose(c.axes[3], np.ones(3) / math.sqrt(3))


def test_the_example_instrument_configurations_load():
    triad = load_config(EXAMPLES / "triad.toml")
    assert [s.name for s in triad.sensors] == ["x", "y", "z"]
    assert [s.can_base_id for s in triad.sensors] == [0x100, 0x110, 0x140]
    assert triad.vector_combiner().n_sensors == 3
    four = load_config(EXAMPLES / "redundant4.toml")
    assert len(four.sensors) == 4 and four.sensors[3].noise.sigma_white == 2e-6
    c = four.vector_combiner()
    assert c.parity.shape == (1, 4)


def test_the_memory_budget_holds_for_the_sensors_together():
    from accel_rt.config import check_memory, estimator_memory_bytes

    cfg = from_dict(_sensors({"name": "a"}, {"name": "b", "estimator": {"window": 20000}}))
    each = [estimator_memory_bytes(s) for s in cfg.sensors]
    check_memory(cfg, budget_mb=sum(each) / 1e6 * 1.01)
    with pytest.raises(ConfigError) as exc:
        check_memory(cfg, budget_mb=sum(each) / 1e6 * 0.99)  # each alone would fit
    assert str(exc.value).startswith(
        "sensor[1] 'b': estimator.window = 20000 would need about"
    ) and "for the 2 sensors' estimators' weights" in str(exc.value)
    check_memory(cfg.sensors[1], budget_mb=each[1] / 1e6 * 1.01)  # one sensor: its own


def test_a_sensor_config_written_out_is_the_single_sensor_config_of_that_sensor(tmp_path):
    """What a single-sensor run of one sensor's samples takes: its resolved values."""
    z = from_dict(tomllib.loads(TRIAD), "triad.toml").sensors[2]
    p = tmp_path / "z.toml"
    p.write_text(z.to_toml())
    alone = load_config(p)
    assert type(alone) is not SensorConfig and alone.sensors == ()
    assert (alone.instrument, alone.noise, alone.estimator, alone.protocol) == (
        z.instrument,
        z.noise,
        z.estimator,
        z.protocol,
    )
    assert alone.protocol.can_layout() == z.protocol.can_layout()


_ANY = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([0, 1, 3, 15, 16, 254, 255, 0x100, 0x7F0, 0x7F1, 2000]),
    st.booleans(),
    st.sampled_from(["x", "y", "a b", "", "s0", "é", "x" * 40, "damped"]),
    st.lists(st.one_of(st.floats(), st.integers(-5, 5), st.booleans()), max_size=4),
    st.dictionaries(st.sampled_from(["xi", "window", "sigma_white", "nope"]), st.floats()),
)
_SMALL = st.one_of(st.floats(-2, 2), st.integers(-2, 2))


def _mostly(valid):
    """``valid``, or anything in the examples drawn with junk (one draw per example)."""
    return st.shared(st.booleans(), key="junk").flatmap(lambda junk: _ANY if junk else valid)


#: a [[sensor]] table: mostly plausible values, sometimes anything
_TABLE = st.fixed_dictionaries(
    {"name": _mostly(st.sampled_from(["x", "y", "z", "w", "s0", "s1", "s2", "s3", "s4", "q"]))},
    optional={
        "sensor": _mostly(st.integers(0, 20)),
        "can_base_id": _mostly(st.sampled_from([0x100, 0x108, 0x140, 0x200, 0x1F0, 0x7F0])),
        "axis": _mostly(st.lists(_SMALL, min_size=3, max_size=3)),
        "instrument": _mostly(
            st.dictionaries(
                st.sampled_from(["xi", "frequency_hz", "omega", "device_serial"]),
                st.one_of(st.floats(0, 60), st.integers(0, 100)),
                max_size=2,
            )
        ),
        "noise": st.dictionaries(
            st.sampled_from(["sigma_white", "sigma_ar1", "autocovariance"]),
            st.one_of(st.floats(0, 1e-5), st.lists(st.floats(0, 1e-12), max_size=3)),
            max_size=2,
        ),
        "estimator": st.dictionaries(
            st.sampled_from(["window", "hop", "basis"]),
            st.one_of(st.integers(1, 80), st.sampled_from(["damped", "linear", "x"])),
            max_size=2,
        ),
    },
)


@settings(max_examples=300, deadline=None)
@given(
    tables=st.lists(_TABLE, max_size=5),
    vector=st.fixed_dictionaries(
        {},
        optional={
            "enabled": _mostly(st.booleans()),
            "parity_p": _mostly(st.floats(0, 0.6)),
            "can_base_id": _mostly(st.sampled_from([0x1F0, 0x400])),
        },
    ),
)
def test_fuzz_sensor_tables_give_a_config_or_one_sentence(tables, vector):
    doc = {"sensor": tables, "vector": vector, "estimator": {"window": 64}}
    try:
        cfg = from_dict(doc, "fuzz")
    except ConfigError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg and len(msg) < 400, msg
        return
    sensors = cfg.sensors
    assert len({s.name for s in sensors}) == len({s.sensor for s in sensors}) == len(sensors)
    bases = sorted(s.can_base_id for s in sensors)
    assert all(b - a >= 0x10 for a, b in zip(bases, bases[1:], strict=False))
    assert all(s.axis is None or math.isclose(math.hypot(*s.axis), 1.0) for s in sensors)
    again = from_dict(tomllib.loads(cfg.to_toml()), "fuzz")
    assert again.sensor_tables == cfg.sensor_tables and again.vector == cfg.vector
    if cfg.vector.enabled:
        assert cfg.vector_combiner().n_sensors == len(sensors)
