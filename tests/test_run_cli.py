"""`accel-rt run` end to end over a pty: CLI, sinks, capture, SIGTERM, clean errors."""

import csv
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from accel_rt.cli import main
from accel_rt.drivers import read_capture
from accel_rt.emulator import raw_pty
from firmware_protocol import (
    DeviceInfo,
    Health,
    InfoFlags,
    Output,
    Request,
    SampleBlock,
    SerialDecoder,
    encode_serial,
)

K = 200
TOML = f"""
[estimator]
window = {K}
compensation = "paper"
max_gap = 20
"""


def stream(n):
    t = np.arange(n) * 1e-3
    x = np.rint((0.098 + 0.03 * np.sin(2 * np.pi * 5 * t)) / 1e-9).astype(np.int64)
    chunks = [encode_serial(DeviceInfo(1, 1_000_000, flags=InfoFlags.BOOT))]
    chunks += [
        encode_serial(SampleBlock(i, tuple(int(c) for c in x[i : i + 10]))) for i in range(0, n, 10)
    ]
    return chunks


def collect(master, stop):
    dec, frames = SerialDecoder(), []

    def loop():
        while not stop.is_set():
            if select.select([master], [], [], 0.05)[0]:
                try:
                    frames.extend(dec.feed(os.read(master, 65536)))
                except OSError:
                    return

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    return frames, th


def wait_request(frames, timeout=30):
    end = time.monotonic() + timeout
    while not any(isinstance(f, Request) for f in frames) and time.monotonic() < end:
        time.sleep(0.01)


def test_run_cli_sinks_capture_and_health(tmp_path):
    cfg = tmp_path / "inst.toml"
    cfg.write_text(TOML)
    master, slave, name = raw_pty()
    chunks = stream(1000)
    del chunks[51]  # a lost frame: 10-sample gap, masked
    chunks.insert(70, chunks[68])  # a duplicate
    stop = threading.Event()
    frames, th = collect(master, stop)

    def device():
        wait_request(frames)  # bytes written before the host opens the port are flushed
        for c in chunks:  # 2 × real time: 10 samples per 5 ms
            os.write(master, c)
            time.sleep(0.005)

    threading.Thread(target=device, daemon=True).start()
    rc = main(
        [
            "run",
            "--serial",
            name,
            "--config",
            str(cfg),
            "--duration",
            "2",
            "--publish",
            "serial",
            "--csv",
            str(tmp_path / "o.csv"),
            "--jsonl",
            str(tmp_path / "o.jsonl"),
            "--capture",
            str(tmp_path / "c.artcap"),
            "--health-period",
            "0.1",
            "--summary-json",
            str(tmp_path / "s.json"),
        ]
    )
    stop.set()
    th.join(1)
    assert rc == 0
    outs = [f for f in frames if isinstance(f, Output)]
    assert len(outs) == 1000 - K + 1
    rows = list(csv.DictReader(open(tmp_path / "o.csv")))
    assert len(rows) == len(outs)
    assert sum(int(r["missing"]) > 0 for r in rows) == K + 10 - 1
    recs = [json.loads(line) for line in open(tmp_path / "o.jsonl")]
    health = [r for r in recs if r["type"] == "health"]
    assert health[-1]["gaps"] == 1 and health[-1]["duplicates"] == 1
    hs = [f for f in frames if isinstance(f, Health)]
    assert (hs[-1].gaps, hs[-1].samples_lost, hs[-1].duplicates) == (1, 10, 1)
    states = [h.state for h in hs]
    assert states[-1] == 4 and 2 in states  # TRACKING while fed, NO_DATA once silent
    assert b"".join(d for _, d in read_capture(tmp_path / "c.artcap")) == b"".join(chunks)
    summary = json.load(open(tmp_path / "s.json"))
    assert summary["outputs"] == len(outs) and summary["gaps_masked"] == 1
    os.close(master)
    os.close(slave)


def test_run_sigterm_clean_shutdown_with_summary(tmp_path):
    master, slave, name = raw_pty()
    cfg = tmp_path / "inst.toml"
    cfg.write_text(TOML)
    stop = threading.Event()
    frames, th = collect(master, stop)
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "accel_rt.cli",
            "run",
            "--serial",
            name,
            "--config",
            str(cfg),
            "--publish",
            "serial",
            "--capture",
            str(tmp_path / "c.artcap"),
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_request(frames)
        for c in stream(600):
            os.write(master, c)
        end = time.monotonic() + 30
        while sum(isinstance(f, Output) for f in frames) < 401 and time.monotonic() < end:
            time.sleep(0.05)
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
        stop.set()
        th.join(1)
    assert p.returncode == 0, err
    assert "Traceback" not in err
    assert "accel-rt run summary:" in err and "outputs=401" in err
    assert b"".join(d for _, d in read_capture(tmp_path / "c.artcap")) == b"".join(stream(600))
    os.close(master)
    os.close(slave)


def test_run_errors_are_one_sentence(tmp_path, capsys):
    assert main(["run", "--serial", str(tmp_path / "no-such-port"), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot open serial port" in err
    assert main(["run"]) == 2
    assert "no source" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[estimator]\nwindow = 3\n")
    assert main(["run", "--serial", "loop://", "--config", str(bad)]) == 2
    assert "estimator.window = 3" in capsys.readouterr().err
    assert main(["run", "--serial", "loop://", "--hop", "0"]) == 2
    assert main(["run", "--serial", "loop://", "--publish", "bogus", "--duration", "1"]) == 2
    assert "--publish 'bogus'" in capsys.readouterr().err
    assert main(["run", "-i", "virtual", "-c", "x", "--capture", str(tmp_path / "a.db")]) == 2
    assert ".db capture is not supported" in capsys.readouterr().err


def test_run_cli_on_a_can_bus_publishes_on_it(tmp_path):
    import can

    from accel_rt.config import load_config
    from firmware_protocol import CanDecoder, CanEncoder, CanLayout

    cfg_path = tmp_path / "inst.toml"
    cfg_path.write_text(TOML)
    cfg = load_config(cfg_path)
    layout = CanLayout(cfg.protocol.can_base_id, cfg.protocol.can_extended_id)
    ch = f"accel-rt-run-cli-{time.monotonic_ns()}"
    dev = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    listener = can.Bus(interface="virtual", channel=ch)
    t = np.arange(600) * 1e-3
    x = np.rint(
        (0.098 + 0.03 * np.sin(cfg.instrument.omega * t)) / cfg.instrument.angle_lsb
    ).astype(np.int64)

    def device():
        time.sleep(0.5)  # the host's bus is open by then (a virtual bus keeps no backlog)
        enc = CanEncoder(layout)
        for m in enc.encode_messages(DeviceInfo(3, 1_000_000, flags=InfoFlags.BOOT)):
            dev.send(m)
        for i in range(len(x)):
            for m in enc.encode_messages(SampleBlock(i & 0xFFFF, (int(x[i]),))):
                dev.send(m)
            if i % 10 == 9:
                time.sleep(0.002)

    th = threading.Thread(target=device, daemon=True)
    th.start()
    rc = main(
        [
            "run",
            "-i",
            "virtual",
            "-c",
            ch,
            "--config",
            str(cfg_path),
            "--duration",
            "2.5",
            "--publish",
            "can",
            "--health-period",
            "0.1",
            "--no-status",
        ]
    )
    th.join(5)
    dec = CanDecoder(layout)
    frames = []
    while (m := listener.recv(0)) is not None:
        frames += dec.feed(m)
    dev.shutdown()
    listener.shutdown()
    assert rc == 0
    outs = [f for f in frames if isinstance(f, Output)]
    assert len(outs) == len(x) - K + 1
    assert outs[-1].sample_index == (len(x) - 1) & 0xFFFF
    want = np.rint(cfg.build_estimator().process(x * cfg.instrument.angle_lsb).acceleration * 1e9)
    assert np.max(np.abs(np.array([o.acceleration_nms2 for o in outs]) - want)) <= 1
    assert any(isinstance(f, Health) for f in frames)


def test_run_cli_serial_source_publishes_on_a_separate_can_bus(tmp_path):
    import can

    from firmware_protocol import CanDecoder, CanLayout

    cfg = tmp_path / "inst.toml"
    cfg.write_text(TOML)
    master, slave, name = raw_pty()
    ch = f"accel-rt-run-cli-{time.monotonic_ns()}"
    listener = can.Bus(interface="virtual", channel=ch)
    chunks = stream(600)
    stop = threading.Event()
    frames, th = collect(master, stop)

    def device():
        wait_request(frames)
        for c in chunks:
            os.write(master, c)
            time.sleep(0.005)

    threading.Thread(target=device, daemon=True).start()
    rc = main(
        [
            "run",
            "--serial",
            name,
            "-i",
            "virtual",
            "-c",
            ch,
            "--config",
            str(cfg),
            "--duration",
            "2",
            "--publish",
            "can",
            "--health-period",
            "0.1",
            "--no-status",
        ]
    )
    stop.set()
    th.join(1)
    dec = CanDecoder(CanLayout())
    got = []
    while (m := listener.recv(0)) is not None:
        got += dec.feed(m)
    listener.shutdown()
    os.close(master)
    os.close(slave)
    assert rc == 0
    outs = [f for f in got if isinstance(f, Output)]
    assert len(outs) == 600 - K + 1 and outs[-1].sample_index == 599
    assert any(isinstance(f, Health) for f in got)
