"""``accel-rt demo`` and ``accel-rt emulate`` end to end (bounded, a few seconds each)."""

import subprocess
import sys
import time

import serial

from accel_rt import cli
from accel_rt.emulator import load_truth
from firmware_protocol import SampleBlock, SerialDecoder


def test_demo_runs_to_completion_through_a_pty(capsys):
    assert cli.main(["demo", "--duration", "2.5", "--window", "500"]) == 0
    out = capsys.readouterr().out
    assert "emulated instrument on /dev/pts/" in out
    assert "samples/s" in out and "CRC errors" in out
    assert "bias" in out and "RMS" in out and "max" in out
    assert "host counters:" in out and "decoder:" in out
    assert "every injected fault accounted for: yes" in out


def test_demo_over_slcan_fast(capsys):
    assert (
        cli.main(
            [
                "demo",
                "--duration",
                "1.5",
                "--window",
                "400",
                "--transport",
                "slcan-pty",
                "--fast",
                "--clean",
            ]
        )
        == 0
    )
    assert "accounted for: yes" in capsys.readouterr().out


def test_demo_rejects_a_duration_shorter_than_a_window(capsys):
    assert cli.main(["demo", "--duration", "1"]) == 2
    assert "shorter than 1.5 windows" in capsys.readouterr().err


def test_emulate_command_serves_pyserial_and_writes_the_truth(tmp_path):
    truth = tmp_path / "truth.npz"
    link = tmp_path / "dev"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "accel_rt.cli",
            "emulate",
            "--duration",
            "1",
            "--truth",
            str(truth),
            "--link",
            str(link),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = p.stdout.readline()
    assert line.startswith("serial-pty: open ") and str(link) in line
    port = serial.Serial(str(link), timeout=0.05)
    dec = SerialDecoder()
    n = 0
    t_end = time.monotonic() + 10
    while time.monotonic() < t_end:
        try:
            data = port.read(4096)
        except serial.SerialException:  # the emulator closed the pty: the run is over
            break
        n += sum(i.count for i in dec.feed(data) if isinstance(i, SampleBlock))
    port.close()
    _, err = p.communicate(timeout=10)
    assert p.returncode == 0, err
    assert n == 1000 and "emulate:" in err
    t = load_truth(truth)
    assert t.t.size == 1000 and t.meta["pacing"]["achieved_rate"] > 900


def test_emulate_reports_a_bad_scenario_in_one_sentence(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[faults.stall]\nprobability = 0.5\n")
    assert cli.main(["emulate", "--scenario", str(bad), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "faults.stall.probability = 0.5" in err and "Traceback" not in err


def test_hil_bench_drives_accel_rt_run_and_accounts_every_fault(tmp_path):
    """The bench: emulator and ``accel-rt run`` as separate processes (a few seconds)."""
    import importlib.util
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    spec = importlib.util.spec_from_file_location("hil_bench", root / "tools" / "hil_bench.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "bench.json"
    rc = bench.main(
        [
            str(root / "tools" / "scenarios" / "dropped_frames.toml"),
            "--duration",
            "4",
            "--json",
            str(out),
        ]
    )
    (rep,) = json.loads(out.read_text())
    assert rc == 0 and rep["faults_accounted"], rep["faults"]
    assert rep["host_command"].startswith("accel-rt run --serial ")
    assert "--publish serial:" in rep["host_command"]
    assert rep["outputs"] > 50 and rep["output_frames_match"]
    assert rep["faults"]["drop_frame"]["injected"] > 0
    assert rep["latency"]["p50"] < 0.5  # loose: a shared machine
