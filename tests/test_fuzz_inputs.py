"""Hypothesis fuzzes configuration files and command-line options: every outcome is a
valid configuration, an estimator, or one sentence (ValueError); never another exception.

Configurations go through ``accel_rt.config`` (TOML text → ``load_config`` →
``build_estimator`` with a small window, so that building stays quick); options of
``run``/``replay``/``calibrate`` that are refused before any I/O go through
``accel_rt.cli.main`` and must end with exit status 2 and one line, no traceback.
"""

from __future__ import annotations

import math
import tomllib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from accel_rt.cli import main
from accel_rt.config import DEFAULT, ConfigError, from_dict, load_config

KEYS = {
    "instrument": [
        "frequency_hz",
        "omega",
        "xi",
        "delta0",
        "k_alpha",
        "angle_lsb",
        "device_serial",
        "nope",
    ],
    "noise": ["sigma_white", "sigma_ar1", "rho", "autocovariance", "sigma"],
    "estimator": [
        "window",
        "basis",
        "compensation",
        "delta_omega",
        "nuisance_hz",
        "drift",
        "robust",
        "hop",
        "max_gap",
        "windw",
    ],
    "protocol": ["can_base_id", "can_extended_id", "can_fd"],
    "bogus": ["x"],
}

NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(
        [
            0.0,
            -0.0,
            1e-300,
            1e300,
            1e-15,
            4.294967295,
            0.999999,
            1.0,
            -1.0,
            math.pi,
            31.4159,
            2e-3,
            1e-9,
        ]
    ),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([0, 1, 3, 4, 8, 50, 2000, 10**6, 2**63 - 1]),
)
VALUES = st.one_of(
    NUMBERS,
    st.booleans(),
    st.sampled_from(["damped", "linear", "paper", "refined", "none", "", "x" * 200]),
    st.lists(NUMBERS, max_size=5),
    st.lists(st.text(max_size=3), max_size=2),
    st.dictionaries(st.sampled_from(["a", "b"]), NUMBERS, max_size=2),
)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        # TOML integers are 64-bit; beyond, write what a user might: a float literal
        return str(v) if -(2**63) <= v < 2**63 else f"{float(v)!r}"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise AssertionError(v)


@st.composite
def config_texts(draw):
    sections = draw(st.lists(st.sampled_from(sorted(KEYS)), max_size=3, unique=True))
    out = []
    for sec in sections:
        if draw(st.integers(0, 9)) == 0:  # a key where a table belongs
            out.insert(0, f"{sec} = {_toml_value(draw(VALUES))}")
            continue
        out.append(f"[{sec}]")
        for key in draw(st.lists(st.sampled_from(KEYS[sec]), max_size=3, unique=True)):
            out.append(f"{key} = {_toml_value(draw(VALUES))}")
    return "\n".join(out) + "\n"


def _small(cfg):
    """The fuzzed configuration with a window small enough to build quickly (the window's
    own range is fuzzed by load_config and the memory check)."""
    from dataclasses import replace

    K = cfg.estimator.window
    small = max(4, min(K, 64))
    return replace(cfg, estimator=replace(cfg.estimator, window=small))


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(text=config_texts())
def test_fuzz_config_files(text, tmp_path):
    p = tmp_path / "fuzz.toml"
    p.write_text(text, encoding="utf-8")
    try:
        cfg = load_config(p)
    except ConfigError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg and len(msg) < 400, msg
        return
    from accel_rt.config import check_memory

    try:
        check_memory(cfg)
        small = _small(cfg)
        est = small.build_estimator()
    except ValueError as exc:  # a sentence from the config or the estimator
        msg = str(exc)
        assert msg and "\n" not in msg, msg
        return
    assert est.window == small.estimator.window
    assert math.isfinite(est.sigma_alpha_h)
    # what loads writes back and loads again unchanged
    assert from_dict(tomllib.loads(cfg.to_toml()), "again").estimator == cfg.estimator


@settings(max_examples=60, deadline=None)
@given(
    over=st.dictionaries(
        st.sampled_from(["instrument", "noise", "estimator"]),
        st.dictionaries(
            st.sampled_from(
                [
                    "xi",
                    "sigma_white",
                    "delta_omega",
                    "hop",
                    "window",
                    "frequency_hz",
                    "rho",
                    "k_alpha",
                ]
            ),
            NUMBERS,
            max_size=2,
        ),
        max_size=2,
    )
)
def test_fuzz_config_dicts(over):
    """from_dict (demo's command-line overrides take this path) with numbers anywhere."""
    try:
        cfg = from_dict(over, "command line", base=DEFAULT)
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    try:
        _small(cfg).build_estimator()
    except ValueError as exc:
        assert "\n" not in str(exc)


BAD_FLOAT = st.sampled_from(["nan", "inf", "-inf", "1e309", "1e400", "-1e400"])
NEGATIVE = st.floats(allow_nan=False, allow_infinity=False, max_value=-1e-300).map(repr)
NON_POSITIVE = st.one_of(NEGATIVE, st.sampled_from(["0", "-0", "0.0"]))
HUGE = st.floats(min_value=1e13, allow_infinity=False).map(repr)
NON_POSITIVE_INT = st.integers(max_value=0).map(str)
NEGATIVE_INT = st.integers(max_value=-1).map(str)
HUGE_INT = st.integers(min_value=2**62 + 1, max_value=10**30).map(str)

#: per option: values refused before any I/O (a range end or a non-finite number)
REFUSED = {
    "--duration": st.one_of(BAD_FLOAT, NON_POSITIVE, HUGE),
    "--max-lag": st.one_of(BAD_FLOAT, NON_POSITIVE, HUGE),
    "--health-period": st.one_of(BAD_FLOAT, NON_POSITIVE, HUGE),
    "--memory-budget": st.one_of(BAD_FLOAT, NON_POSITIVE, HUGE),
    "--capture-max-bytes": st.one_of(st.integers(max_value=4095).map(str), HUGE_INT),
    "--baud": st.one_of(NON_POSITIVE_INT, HUGE_INT),
    "--hop": st.one_of(NON_POSITIVE_INT, HUGE_INT),
    "--max-gap": st.one_of(NEGATIVE_INT, HUGE_INT),
    "--jobs": st.one_of(NON_POSITIVE_INT, HUGE_INT),
    "--delta0": st.one_of(BAD_FLOAT, NON_POSITIVE, HUGE),
    "--start": st.one_of(BAD_FLOAT, NEGATIVE, HUGE),
    "--stop": st.one_of(BAD_FLOAT, NON_POSITIVE, HUGE),
    "--keep-autocovariance": st.one_of(NEGATIVE_INT, HUGE_INT),
}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzzcli")
    rec = d / "rec.csv"
    rec.write_text("0.0\n1e-6\n")
    cap = d / "x.artcap"
    cap.write_bytes(b"")
    return d, rec, cap


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_fuzz_cli_options(data, files, capsys):
    d, rec, cap = files
    command = data.draw(st.sampled_from(["run", "replay", "calibrate"]))
    if command == "run":
        opt = data.draw(
            st.sampled_from(
                [
                    "--duration",
                    "--max-lag",
                    "--health-period",
                    "--capture-max-bytes",
                    "--baud",
                    "--hop",
                    "--max-gap",
                    "--memory-budget",
                ]
            )
        )
        base = ["run", "--serial", "loop://"]
    elif command == "replay":
        opt = data.draw(st.sampled_from(["--jobs", "--hop", "--max-gap", "--memory-budget"]))
        base = ["replay", str(cap)]
    else:
        opt = data.draw(st.sampled_from(["--delta0", "--start", "--stop", "--keep-autocovariance"]))
        base = ["calibrate", "noise", str(rec), "--out", str(d / "o.toml")]
    value = data.draw(REFUSED[opt])
    rc = main([*base, f"{opt}={value}"])
    err = capsys.readouterr().err
    assert "Traceback" not in err and "internal error" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1, (rc, err)
    assert opt in lines[0], lines[0]
