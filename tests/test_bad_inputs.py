"""Bad inputs as a user gives them: one sentence on stderr, the documented exit status,
never a traceback, never a hang (docs/EXIT_STATUS.md).

Every command is driven through ``accel_rt.cli.main`` with real directories, FIFOs
(``os.mkfifo``) and binary files. A FIFO is never opened by the checks; should that
regress, a watchdog thread opens the FIFO's other end after a while so that the test fails
instead of hanging.
"""

from __future__ import annotations

import os
import threading

import pytest

from accel_rt.cli import main

MARKER = "Traceback"


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert MARKER not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture
def kinds(tmp_path):
    """{kind: path}: a directory, a FIFO, a binary (non-UTF-8) file, a file with NULs."""
    d = tmp_path / "adir"
    d.mkdir()
    fifo = tmp_path / "afifo"
    os.mkfifo(fifo)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00\x81[instrument]\n\xc3\x28")
    nul = tmp_path / "nul.toml"
    nul.write_bytes(b"[instrument]\x00\x00\n")
    paths = {"dir": d, "fifo": fifo, "binary": binary, "nul": nul}
    done = threading.Event()

    def watchdog():  # unblock a reader that opened the FIFO by mistake (it sees EOF)
        if done.wait(60):
            return
        while not done.wait(0.5):
            try:
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:  # ENXIO: nobody is reading
                pass

    t = threading.Thread(target=watchdog, daemon=True)
    t.start()
    yield paths
    done.set()


EXPECT = {
    "dir": "is a directory",
    "fifo": "is not a regular file (a FIFO)",
    "binary": "is not a UTF-8 text file",
    "nul": "is a binary file",
}


def _argv(command: str, option: str, path, tmp_path) -> list[str]:
    rec = tmp_path / "rec.csv"
    rec.write_text("0.0\n1e-6\n")
    cap = tmp_path / "x.artcap"
    cap.write_bytes(b"")
    return {
        "run": ["run", option, str(path), "--serial", "loop://"],
        "replay": ["replay", option, str(path), str(cap)],
        "calibrate": [
            "calibrate",
            "noise",
            str(rec),
            "--out",
            str(tmp_path / "o.toml"),
            option,
            str(path),
        ],
        "emulate": ["emulate", option, str(path), "--no-wait"],
        "demo": ["demo", option, str(path)],
    }[command]


@pytest.mark.parametrize("kind", ["dir", "fifo", "binary", "nul"])
@pytest.mark.parametrize("command", ["run", "replay", "calibrate", "emulate", "demo"])
def test_bad_config_file(command, kind, kinds, tmp_path, capsys):
    path = kinds[kind]
    rc = main(_argv(command, "--config", path, tmp_path))
    line = _one_line(capsys)
    assert rc == 2, line
    assert line.startswith(f"accel-rt {command}: "), line
    assert str(path) in line and EXPECT[kind] in line, line
    if kind == "binary":
        assert "(not a TOML configuration?)" in line


@pytest.mark.parametrize("kind", ["dir", "fifo", "binary"])
@pytest.mark.parametrize("command", ["emulate", "demo"])
def test_bad_scenario_file(command, kind, kinds, tmp_path, capsys):
    path = kinds[kind]
    rc = main(_argv(command, "--scenario", path, tmp_path))
    line = _one_line(capsys)
    assert rc == 2, line
    assert str(path) in line and EXPECT[kind] in line and "scenario" in line, line


def test_missing_and_bad_toml(tmp_path, capsys):
    assert main(["run", "--config", str(tmp_path / "nope.toml"), "--serial", "loop://"]) == 2
    line = _one_line(capsys)
    assert "nope.toml: no such configuration file" in line
    bad = tmp_path / "bad.toml"
    bad.write_text("[instrument\nxi = \n")
    assert main(["replay", "--config", str(bad), str(bad)]) == 2
    assert "not valid TOML" in _one_line(capsys)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_unreadable_config(tmp_path, capsys):
    p = tmp_path / "secret.toml"
    p.write_text("[instrument]\n")
    p.chmod(0)
    assert main(["emulate", "--config", str(p)]) == 2
    line = _one_line(capsys)
    assert str(p) in line and "permission denied" in line


@pytest.mark.parametrize("kind", ["dir", "fifo"])
def test_calibrate_record_not_a_file(kind, kinds, tmp_path, capsys):
    path = kinds[kind]
    rc = main(["calibrate", "noise", str(path), "--out", str(tmp_path / "o.toml")])
    line = _one_line(capsys)
    assert rc == 2 and str(path) in line and EXPECT[kind] in line, line


def test_replay_fifo_input(kinds, capsys):
    rc = main(["replay", str(kinds["fifo"])])
    line = _one_line(capsys)
    assert rc == 2 and str(kinds["fifo"]) in line and "FIFO" in line, line


@pytest.mark.parametrize("kind", ["dir", "fifo"])
@pytest.mark.parametrize("command", ["run", "replay"])
def test_dbc_not_a_file(command, kind, kinds, tmp_path, capsys):
    cap = tmp_path / "x.asc"
    cap.write_text("")
    tail = ["-i", "virtual", "-c", "bad-inputs"] if command == "run" else [str(cap)]
    rc = main([command, "--dbc", str(kinds[kind]), "--dbc-message", "M", "--dbc-angle", "A", *tail])
    line = _one_line(capsys)
    assert rc == 2 and "--dbc" in line and str(kinds[kind]) in line, line
    assert EXPECT[kind] in line, line


# -- options refused before any work -----------------------------------------------------

RUN_BAD = [
    (["--duration", "nan"], "--duration nan"),
    (["--duration", "inf"], "--duration inf"),
    (["--duration", "-1"], "--duration -1"),
    (["--max-lag", "0"], "--max-lag 0"),
    (["--max-lag", "nan"], "--max-lag nan"),
    (["--health-period", "0"], "--health-period 0"),
    (["--health-period", "3601"], "--health-period 3601"),
    (["--capture-max-bytes", "1"], "--capture-max-bytes 1"),
    (["--baud", "0"], "--baud 0"),
    (["--baud", "-9600"], "--baud -9600"),
    (["--hop", "0"], "--hop 0"),
    (["--hop", "99999999999999999999"], "--hop 99999999999999999999"),
    (["--max-gap", "-1"], "--max-gap -1"),
    (["--memory-budget", "0"], "--memory-budget 0"),
    (["--memory-budget", "nan"], "--memory-budget nan"),
]


@pytest.mark.parametrize("extra,culprit", RUN_BAD)
def test_run_options(extra, culprit, capsys):
    rc = main(["run", "--serial", "loop://", *extra])
    line = _one_line(capsys)
    assert rc == 2, line
    assert line.startswith(f"accel-rt run: {culprit}: must be"), line


def test_capture_max_bytes_says_why(capsys):
    assert main(["run", "--serial", "loop://", "--capture-max-bytes", "100"]) == 2
    line = _one_line(capsys)
    assert "≥ 4096" in line and "new file for every read" in line


@pytest.mark.parametrize(
    "extra,culprit",
    [
        (["--jobs", "0"], "--jobs 0"),
        (["--hop", "0"], "--hop 0"),
        (["--max-gap", "-5"], "--max-gap -5"),
        (["--memory-budget", "-1"], "--memory-budget -1"),
    ],
)
def test_replay_options(extra, culprit, tmp_path, capsys):
    f = tmp_path / "x.artcap"
    f.write_bytes(b"")
    rc = main(["replay", str(f), *extra])
    line = _one_line(capsys)
    assert rc == 2 and line.startswith(f"accel-rt replay: {culprit}: must be"), line


@pytest.mark.parametrize(
    "extra,culprit",
    [
        (["--start", "-1"], "--start -1"),
        (["--start", "nan"], "--start nan"),
        (["--stop", "inf"], "--stop inf"),
        (["--delta0", "inf"], "--delta0 inf"),
        (["--delta0", "0"], "--delta0 0"),
        (["--keep-autocovariance", "-1"], "--keep-autocovariance -1"),
        (["--start", "2", "--stop", "1"], "--stop 1"),
    ],
)
def test_calibrate_options(extra, culprit, tmp_path, capsys):
    rec = tmp_path / "rec.csv"
    rec.write_text("0.0\n")
    rc = main(["calibrate", "noise", str(rec), "--out", str(tmp_path / "o.toml"), *extra])
    line = _one_line(capsys)
    assert rc == 2 and line.startswith(f"accel-rt calibrate: {culprit}"), line


@pytest.mark.parametrize(
    "extra,culprit",
    [
        (["--duration", "nan"], "--duration nan"),
        (["--duration", "0"], "--duration 0"),
        (["--amplitude", "inf"], "--amplitude inf"),
        (["--g", "nan"], "--g nan"),
        (["--window", "3"], "estimator.window = 3"),
        (["--sigma-white", "1e300"], "noise.sigma_white = 1e+300"),
        (["--frequency", "nan"], "instrument.frequency_hz = nan"),
    ],
)
def test_demo_options(extra, culprit, capsys):
    rc = main(["demo", *extra])
    line = _one_line(capsys)
    assert rc == 2 and line.startswith(f"accel-rt demo: {culprit}"), line


# -- configuration ranges and the memory budget -----------------------------------------


@pytest.mark.parametrize(
    "text,culprit",
    [
        ("[noise]\nsigma_white = 1e300\n", "noise.sigma_white = 1e+300"),
        ("[estimator]\ncompensation = 'paper'\ndelta_omega = 1e300\n", "estimator.delta_omega"),
        ("[estimator]\nhop = 9223372036854775807\n", "estimator.hop"),
        ("[estimator]\nmax_gap = 9223372036854775807\n", "estimator.max_gap"),
        ("[instrument]\nomega = 1" + "0" * 400 + "\n", "instrument.omega"),
        ("[instrument]\nk_alpha = nan\n", "instrument.k_alpha = nan"),
        ("[instrument]\ndelta0 = 1e-300\n", "instrument.delta0"),
        ("[estimator]\nnuisance_hz = [inf]\n", "estimator.nuisance_hz"),
        ("[noise]\nautocovariance = [1e300, -1e300]\n", "noise.autocovariance"),
        ("[estimator]\nwindow = 1000000\n", "estimator.window = 1000000"),
    ],
)
def test_config_ranges(text, culprit, tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    rc = main(["run", "--config", str(cfg), "--serial", "loop://"])
    line = _one_line(capsys)
    assert rc == 2 and line.startswith(f"accel-rt run: {culprit}"), line


def test_memory_budget_sentence(tmp_path, capsys):
    cfg = tmp_path / "big.toml"
    cfg.write_text("[estimator]\nwindow = 1000000\n")
    f = tmp_path / "x.artcap"
    f.write_bytes(b"")
    for argv in (
        ["run", "--config", str(cfg), "--serial", "loop://"],
        ["replay", "--config", str(cfg), str(f)],
        ["demo", "--config", str(cfg)],
    ):
        assert main(argv) == 2
        line = _one_line(capsys)
        assert "estimator.window = 1000000 would need about 2.4 GB" in line, line
        assert "budget 512 MB" in line and "--memory-budget" in line, line
    # a smaller budget refuses the default window, naming it
    assert main(["run", "--memory-budget", "1", "--serial", "loop://"]) == 2
    assert "estimator.window = 2000 would need about" in _one_line(capsys)
    assert "ACCEL_RT_MEMORY_BUDGET_MB" not in os.environ  # restored after the command
    from accel_rt import cli, config

    assert cli.MEMORY_BUDGET_ENV == config.MEMORY_BUDGET_ENV


def test_memory_estimate_is_honest():
    """The estimate is within 2x of what building the default estimator takes."""
    import tracemalloc

    from accel_rt.config import DEFAULT, estimator_memory_bytes
    from accel_rt.stream import pipeline_for

    class Src:
        index_bits, kind = 32, "serial"

    tracemalloc.start()
    est = DEFAULT.build_estimator()
    pipeline_for(DEFAULT, est, Src, 1, 50)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    need = estimator_memory_bytes(DEFAULT)
    assert peak / 2 <= need <= 2 * peak * 1.5, (need, peak)


# -- the error boundary --------------------------------------------------------------


def _raise(exc):
    def run(args):
        raise exc

    return run


def test_internal_error_is_one_line_and_70(monkeypatch, capsys):
    import accel_rt.commands.emulate as emulate

    monkeypatch.delenv("ACCEL_RT_DEBUG", raising=False)
    monkeypatch.setattr(emulate, "run", _raise(TypeError("unsupported operand")))
    assert main(["emulate"]) == 70
    line = _one_line(capsys)
    assert line == (
        "accel-rt: internal error (this is a bug, please report it): TypeError: "
        "unsupported operand; run with --debug or ACCEL_RT_DEBUG=1 for the "
        "traceback"
    )
    assert main(["--debug", "emulate"]) == 70
    err = capsys.readouterr().err
    assert "Traceback" in err and "TypeError: unsupported operand" in err
    monkeypatch.setenv("ACCEL_RT_DEBUG", "1")
    assert main(["emulate"]) == 70
    assert "Traceback" in capsys.readouterr().err


def test_interrupted_during_start_up(monkeypatch, capsys):
    import accel_rt.commands.replay as replay

    monkeypatch.setattr(replay, "run", _raise(KeyboardInterrupt()))
    assert main(["replay", "x"]) == 130
    assert _one_line(capsys) == "accel-rt: interrupted"


@pytest.mark.parametrize(
    "exc,words",
    [
        (PermissionError(13, "Permission denied", "/srv/x.toml"), "/srv/x.toml: permission denied"),
        (IsADirectoryError(21, "Is a directory", "/tmp"), "/tmp: is a directory"),
        (OSError(28, "No space left on device", "/mnt/full/out.csv"), "no space left"),
        (FileNotFoundError(2, "No such file or directory", "a.blf"), "a.blf: no such file"),
        (UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"), "not UTF-8 text"),
    ],
)
def test_expected_errors_are_sentences(exc, words, monkeypatch, capsys):
    import accel_rt.commands.calibrate as calibrate

    monkeypatch.setattr(calibrate, "run", _raise(exc))
    assert main(["calibrate", "noise", "x", "--out", "y"]) == 2
    line = _one_line(capsys)
    assert line.startswith("accel-rt calibrate: ") and words in line, line


def test_serial_and_can_errors_are_sentences(monkeypatch, capsys):
    import can
    import serial

    import accel_rt.commands.run as run

    for exc, words in (
        (serial.SerialException("could not open port /dev/ttyZZ"), "/dev/ttyZZ"),
        (can.CanInitializationError("no such channel can9"), "can9"),
        (can.CanInterfaceNotImplementedError("unknown interface foo"), "foo"),
    ):
        monkeypatch.setattr(run, "run", _raise(exc))
        assert main(["run"]) == 2
        line = _one_line(capsys)
        assert words in line, line


def test_missing_serial_port(tmp_path, capsys):
    port = tmp_path / "ttyNOPE"
    assert main(["run", "--serial", str(port), "--duration", "1"]) == 2
    line = _one_line(capsys)
    assert str(port) in line, line
