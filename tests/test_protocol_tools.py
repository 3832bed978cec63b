"""The protocol tools run: bounded fuzz, benchmark smoke run, generated-file check,
and the serial decode throughput target (>= 2 M samples/s, densest frame)."""

import importlib.util
import time
from pathlib import Path

from firmware_protocol import SerialDecoder
from firmware_protocol.testing import densest_sample_stream

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def load_tool(name):
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fuzz_target_runs_bounded_and_clean(capsys):
    t0 = time.monotonic()
    assert load_tool("fuzz_protocol").main(["--seconds", "1.5", "--seed", "3"]) == 0
    assert time.monotonic() - t0 < 10
    assert "ok:" in capsys.readouterr().out


def test_bench_quick_prints_every_case(capsys):
    assert load_tool("bench_protocol").main(["--quick"]) == 0
    out = capsys.readouterr().out
    assert out.count("| serial decode") == 4 and out.count("| CAN") == 6
    assert "crcmod C extension: True" in out


def test_generated_files_are_current():
    assert load_tool("gen_protocol_vectors").main(["--check"]) == 0


def test_serial_decode_throughput_target():
    data, n_samples = densest_sample_stream(800)  # 204 800 samples
    best = 0.0
    for _ in range(3):
        decoder = SerialDecoder()
        t0 = time.perf_counter()
        for k in range(0, len(data), 65536):
            for _ in decoder.feed(data[k : k + 65536]):
                pass
        best = max(best, n_samples / (time.perf_counter() - t0))
        assert decoder.stats.samples_ok == n_samples
    assert best >= 2e6, f"{best / 1e6:.2f} M samples/s"


def test_version_bench_quick_prints_its_table(capsys):
    """tools/bench_protocol_versions.py: 1.2 against the 1.1 package from git (skip without
    the history)."""
    import subprocess

    import pytest

    try:
        rc = load_tool("bench_protocol_versions").main(["--quick", "--repeat", "1"])
    except subprocess.CalledProcessError:
        pytest.skip("no git history with the 1.1 commit")
    out = capsys.readouterr().out
    assert rc == 0 and "(1.1) against this tree (1.2)" in out
    assert out.count("| parse_payload") == 2 and out.count("| SampleBlock") == 1
