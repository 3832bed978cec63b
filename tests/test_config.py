"""Instrument configuration: TOML round trip, defaults, and errors that name key and reason."""

import math

import pytest

from accel_rt.config import DEFAULT, ConfigError, from_dict, load_config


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
