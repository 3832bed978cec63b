"""Stalls explained (issue 12, point 4): bytes that never decode (a wrong baud rate), a
silent port, a CAN bus with only foreign ids — one sentence on stderr within a few
seconds, in the status line, and exit status 1 when not one sample was decoded."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import can
import numpy as np

from accel_rt import cli
from accel_rt.drivers.sinks import format_status

ROOT = Path(__file__).resolve().parents[1]


def _run_serial(pty_name: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "accel_rt.cli", "run", "--serial", pty_name, "--no-status", *extra],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_bytes_that_never_decode_are_said_and_the_run_ends_with_status_1():
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    stop = threading.Event()

    def garbage():  # what a 921600 Bd frame looks like read at the wrong baud rate
        rng = np.random.default_rng(3)
        while not stop.is_set():
            os.write(master, rng.integers(0, 256, 512, dtype=np.uint8).tobytes())
            time.sleep(0.02)

    host = _run_serial(name, "--duration", "5")
    th = threading.Thread(target=garbage, daemon=True)
    try:
        th.start()
        _, err = host.communicate(timeout=60)
    finally:
        stop.set()
        th.join(2)
        os.close(master)
        os.close(slave)
    assert host.returncode == 1, err
    assert f"accel-rt run: bytes arrive on {name} but none decodes as accel-rt frames (" in err, err
    assert "wrong baud rate or protocol?" in err
    assert "accel-rt run: no data: not one sample decoded" in err
    assert "Traceback" not in err


def test_a_silent_port_is_said_and_the_run_ends_with_status_1():
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    host = _run_serial(name, "--duration", "4.5")
    try:
        _, err = host.communicate(timeout=60)
    finally:
        os.close(master)
        os.close(slave)
    assert host.returncode == 1, err
    assert f"accel-rt run: nothing received on {name} for 3 s" in err, err
    assert err.count("accel-rt run: nothing received on") == 1  # once (again after 30 s)
    assert "Traceback" not in err


def test_a_can_bus_with_only_foreign_ids_names_them(capsys):
    stop = threading.Event()

    def foreign():
        bus = can.Bus(interface="virtual", channel="stall-test", receive_own_messages=False)
        try:
            while not stop.is_set():
                for mid in (0x123, 0x7E8):
                    bus.send(can.Message(arbitration_id=mid, data=bytes(8), is_extended_id=False))
                time.sleep(0.01)
        finally:
            bus.shutdown()

    th = threading.Thread(target=foreign, daemon=True)
    th.start()
    try:
        rc = cli.main(
            ["run", "-i", "virtual", "-c", "stall-test", "--duration", "4.5", "--no-status"]
        )
    finally:
        stop.set()
        th.join(2)
    err = capsys.readouterr().err
    assert rc == 1, err
    assert (
        "accel-rt run: no frames with ids 0x100–0x101, 0x105–0x107 on CAN bus "
        "virtual:stall-test for 3 s (ids seen: 0x123, 0x7E8)"
    ) in err, err
    assert "Traceback" not in err


def test_the_status_line_shows_the_stall():
    line = format_status(0, {"stall": "nothing received on /dev/ttyUSB0 for 3 s"}, None)
    assert line.endswith("STALL: nothing received on /dev/ttyUSB0 for 3 s")
