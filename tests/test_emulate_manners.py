"""`accel-rt emulate` manners (issue 12, point 5): it honours --duration and SIGINT/SIGTERM
while it waits for a host and while it runs, and its CAN default is a bus another process
can open (python-can's udp_multicast)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from firmware_protocol import CanDecoder, CanLayout, SampleBlock

EMULATE = [sys.executable, "-m", "accel_rt.cli", "emulate"]


def _start(*args):
    p = subprocess.Popen(
        [*EMULATE, *args],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = p.stdout.readline()  # the port is ready: the wait for the host has begun
    assert line, p.stderr.read()
    return p, line


def _stop_within(p, sig, limit):
    t0 = time.monotonic()
    p.send_signal(sig)
    try:
        p.wait(timeout=limit + 5)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        pytest.fail(f"{sig!r} did not stop emulate")
    took = time.monotonic() - t0
    out, err = p.communicate()
    return p.returncode, took, err


@pytest.mark.parametrize(
    "sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "SIGINT"]
)
@pytest.mark.parametrize("transport", ["serial-pty", "slcan-pty"])
def test_a_signal_ends_the_wait_for_a_host_within_1_s(sig, code, transport):
    p, line = _start("--transport", transport)  # default duration: the wait is long
    time.sleep(0.3)
    rc, took, err = _stop_within(p, sig, 1.0)
    assert took < 1.0, took
    assert rc == code, err
    assert "Traceback" not in err
    assert f"stopped by {sig.name} while waiting for the host" in err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_ends_a_running_device_within_1_s_with_status_0(sig):
    p, line = _start("--no-wait", "--duration", "0")  # running, unbounded
    time.sleep(0.5)
    rc, took, err = _stop_within(p, sig, 1.0)
    assert took < 1.0, took
    assert rc == 0, err
    assert "Traceback" not in err and "emulate: " in err and "samples" in err


def test_duration_bounds_the_wait_for_a_host():
    t0 = time.monotonic()
    p, line = _start("--duration", "1")
    t_ready = time.monotonic()
    _, err = p.communicate(timeout=20)
    path = line.split("open ")[1].split(" ")[0]
    assert p.returncode == 1, err
    assert time.monotonic() - t_ready < 2.0, (t_ready - t0, err)
    assert f"emulate: no host opened {path} within 1 s" in err
    assert "Traceback" not in err


def test_host_timeout_option():
    p, line = _start("--duration", "30", "--host-timeout", "0.5")
    t_ready = time.monotonic()
    _, err = p.communicate(timeout=20)
    assert p.returncode == 1 and "within 0.5 s" in err
    assert time.monotonic() - t_ready < 1.5


def test_can_default_bus_reaches_another_process():
    import can

    try:  # the host side of the default: the bus `accel-rt run -i udp_multicast` opens
        host = can.Bus(interface="udp_multicast", channel="239.74.163.2", fd=False)
    except Exception as exc:  # noqa: BLE001 - no multicast here: emulate must say so
        p = subprocess.run(
            [*EMULATE, "--transport", "can", "--duration", "0.5"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 0, p.stderr
        assert "in-process only" in p.stderr and "accel-rt run -i" in p.stderr, exc
        return
    try:
        p, line = _start("--transport", "can", "--duration", "2")
        assert "udp_multicast channel 239.74.163.2" in line
        assert "attach with: accel-rt run -i udp_multicast -c 239.74.163.2" in line
        dec = CanDecoder(CanLayout())
        samples = 0
        t_end = time.monotonic() + 15
        while time.monotonic() < t_end and samples < 500:
            m = host.recv(0.5)
            if m is None:
                if p.poll() is not None:
                    break
                continue
            samples += sum(
                f.count
                for f in dec.feed_frame(m.arbitration_id, bytes(m.data), m.is_extended_id)
                if isinstance(f, SampleBlock)
            )
        _, err = p.communicate(timeout=20)
    finally:
        host.shutdown()
    assert samples >= 500, err
    assert p.returncode == 0 and "in-process only" not in err


def test_virtual_bus_says_it_is_in_process_only():
    p = subprocess.run(
        [*EMULATE, "--transport", "can", "--interface", "virtual", "--duration", "0.3", "--fast"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr
    assert "virtual bus is in-process only" in p.stderr
    assert "accel-rt run -i udp_multicast -c 239.74.163.2" in p.stderr
