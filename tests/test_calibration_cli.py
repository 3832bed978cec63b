"""``accel-rt calibrate ringdown|noise FILE --out cfg.toml`` on every input format.

Records come from accel_rt.sim (ring-down: 6 s at δ0 = 1 ms, 2°, ξ = 2e-3; static: 4 s),
written as CSV, NPZ, a raw serial stream, an ``accel-rt run --capture`` file and CAN logs
(python-can writers), with DeviceInfo stating δ0 and the angle LSB in the framed ones.
"""

import struct

import can
import numpy as np
import pytest

from accel_rt import sim
from accel_rt.cli import main
from accel_rt.config import load_config
from accel_rt.drivers.capture import CAPTURE_MAGIC
from firmware_protocol import (
    CanEncoder,
    DeviceInfo,
    InfoFlags,
    SampleBlock,
    SampleStatus,
    encode_serial,
)

D0 = 1e-3
F = 5.0
XI = 2e-3
NOISE = dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=0.95)


@pytest.fixture(scope="module")
def ringdown():
    return sim.simulate(
        6000,
        D0,
        2 * np.pi * F,
        amplitude=np.deg2rad(2),
        phase=0.3,
        xi=XI,
        acceleration=0.3,
        k_alpha=100.0,
        lsb=1e-9,
        seed=31,
        **NOISE,
    )


@pytest.fixture(scope="module")
def static():
    return sim.simulate(
        4000, D0, 2 * np.pi * F, acceleration=0.3, k_alpha=100.0, lsb=1e-9, seed=32, **NOISE
    )


def _frames(angle, saturated=None):
    counts = np.rint(angle / 1e-9).astype(np.int64)
    yield DeviceInfo(
        device_serial=7,
        sample_interval_ns=1_000_000,
        angle_lsb_frad=1_000_000,
        flags=InfoFlags.BOOT,
    )
    for i in range(0, counts.size, 100):
        status = SampleStatus.VALID
        if saturated is not None and saturated[i : i + 100].any():
            status |= SampleStatus.SATURATED
        yield SampleBlock(i, tuple(int(c) for c in counts[i : i + 100]), status)


def write_serial(path, angle, capture=False, saturated=None):
    data = b"".join(encode_serial(f) for f in _frames(angle, saturated))
    if capture:
        body = CAPTURE_MAGIC + struct.pack("<HH", 1, 0)
        for k in range(0, len(data), 5000):
            chunk = data[k : k + 5000]
            body += struct.pack("<dI", 1.0 + k, len(chunk)) + chunk
        data = body
    path.write_bytes(data)


def write_can(path, angle):
    enc = CanEncoder()
    with can.Logger(str(path)) as log:
        t = 1000.0
        for frame in _frames(angle):
            for m in enc.encode_messages(frame):
                m.timestamp = t
                t += 1e-4
                log.on_message_received(m)


def calibrate(*args):
    return main(["calibrate", *map(str, args)])


def check_ringdown(out, capsys=None):
    cfg = load_config(out)
    assert abs(cfg.instrument.frequency_hz / F - 1) < 1e-5
    assert abs(cfg.instrument.xi / XI - 1) < 0.02
    return cfg


@pytest.mark.parametrize("fmt", ["csv2", "csv1", "npz", "serial", "artcap", "asc"])
def test_ringdown_every_input(tmp_path, ringdown, fmt):
    out = tmp_path / "cal.toml"
    extra = []
    if fmt == "csv2":
        p = tmp_path / "r.csv"
        np.savetxt(
            p,
            np.column_stack([ringdown.t, ringdown.angle]),
            delimiter=",",
            header="time,angle",
            comments="",
            fmt="%.12g",
        )
    elif fmt == "csv1":
        p = tmp_path / "r.txt"
        np.savetxt(p, ringdown.angle, fmt="%.12g")
        extra = ["--delta0", D0]
    elif fmt == "npz":
        p = tmp_path / "r.npz"
        np.savez(p, angle=ringdown.angle, delta0=D0)
    elif fmt in ("serial", "artcap"):
        p = tmp_path / ("r.bin" if fmt == "serial" else "r.artcap")
        write_serial(p, ringdown.angle, capture=fmt == "artcap")
    else:
        p = tmp_path / f"r.{fmt}"
        write_can(p, ringdown.angle)
    assert calibrate("ringdown", p, "--out", out, *extra) == 0
    cfg = check_ringdown(out)
    assert cfg.instrument.delta0 == pytest.approx(D0, rel=1e-9)
    if fmt in ("serial", "artcap", "asc"):
        assert cfg.instrument.angle_lsb == pytest.approx(1e-9)


@pytest.mark.parametrize("suffix", ["blf", "log", "csv"])
def test_noise_from_can_logs(tmp_path, static, suffix):
    p = tmp_path / f"s.{suffix}"
    write_can(p, static.angle)
    out = tmp_path / "noise.toml"
    assert calibrate("noise", p, "--out", out) == 0
    cfg = load_config(out)
    # 4 s only: a smoke test of the format (recovery figures are in test_calibration)
    assert cfg.noise.sigma_white == pytest.approx(1e-6, rel=0.1)
    assert cfg.noise.rho == pytest.approx(0.95, abs=0.05)


def test_full_config_and_chain(tmp_path, ringdown, static, capsys):
    base = tmp_path / "base.toml"
    base.write_text("[estimator]\nwindow = 1500\n[protocol]\ncan_base_id = 0x100\n")
    rd, st = tmp_path / "rd.npz", tmp_path / "st.bin"
    np.savez(rd, angle=ringdown.angle, t=ringdown.t)
    write_serial(st, static.angle)
    c1, c2 = tmp_path / "c1.toml", tmp_path / "c2.toml"
    assert calibrate("ringdown", rd, "--out", c1, "--config", base) == 0
    assert calibrate("noise", st, "--out", c2, "--config", c1, "--keep-autocovariance", "100") == 0
    text = capsys.readouterr().out
    assert "σ_AS" in text and "ξ =" in text and "c = " in text
    cfg = load_config(c2)
    assert cfg.estimator.window == 1500  # the base survives
    check_ringdown(c2)
    # the data correct the fitted model over 100 lags; the model's tail continues
    assert len(cfg.noise.autocovariance) >= 100
    assert abs(cfg.noise.autocovariance[-1]) < 1.1e-12 * cfg.noise.autocovariance[0]
    cfg.build_estimator()  # the estimator accepts it


def test_errors_are_one_sentence(tmp_path, ringdown, static, capsys):
    out = tmp_path / "o.toml"
    p = tmp_path / "one.txt"
    np.savetxt(p, ringdown.angle)
    assert calibrate("ringdown", p, "--out", out) == 2
    assert "--delta0" in capsys.readouterr().err
    assert calibrate("ringdown", tmp_path / "missing.csv", "--out", out) == 2
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 10)
    assert calibrate("noise", junk, "--out", out) == 2
    assert "no accel-rt frames" in capsys.readouterr().err
    st = tmp_path / "static.npz"
    np.savez(st, angle=static.angle, delta0=D0)
    assert calibrate("ringdown", st, "--out", out) == 2
    assert "no swing" in capsys.readouterr().err
    rd = tmp_path / "rd.npz"
    np.savez(rd, angle=ringdown.angle, delta0=D0)
    assert calibrate("noise", rd, "--out", out) == 2
    assert "not a static record" in capsys.readouterr().err
    # the sensor's SATURATED flag: refused, and --start cuts the kick off
    sat = np.zeros(ringdown.angle.size, dtype=bool)
    sat[:250] = True
    ser = tmp_path / "sat.bin"
    write_serial(ser, ringdown.angle, saturated=sat)
    assert calibrate("ringdown", ser, "--out", out) == 2
    assert "saturates" in capsys.readouterr().err
    assert calibrate("ringdown", ser, "--out", out, "--start", "0.3") == 0
    check_ringdown(out)
    assert not out.with_suffix(".png").exists()


def test_plots(tmp_path, ringdown, static):
    pytest.importorskip("matplotlib")
    rd, st = tmp_path / "rd.npz", tmp_path / "st.npz"
    np.savez(rd, angle=ringdown.angle, delta0=D0)
    np.savez(st, angle=static.angle, delta0=D0)
    for kind, p in (("ringdown", rd), ("noise", st)):
        png = tmp_path / f"{kind}.png"
        assert calibrate(kind, p, "--out", tmp_path / f"{kind}.toml", "--plot", png) == 0
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _can_messages(angle):
    enc = CanEncoder()
    msgs, t = [], 1000.0
    for frame in _frames(angle):
        for m in enc.encode_messages(frame):
            m.timestamp = t
            t += 1e-4
            msgs.append(m)
    return msgs


def test_python_can_csv_log_gives_the_blf_and_asc_result(tmp_path, ringdown):
    """The same messages written by python-can's CSVWriter, BLFWriter and ASCWriter (and
    the CSV gzipped): the same calibration, to the last digit."""
    import gzip

    msgs = _can_messages(ringdown.angle)
    bodies = {}
    for name in ("r.csv", "r.blf", "r.asc", "r.csv.gz"):
        p = tmp_path / name
        if name.endswith(".gz"):
            p.write_bytes(gzip.compress((tmp_path / "r.csv").read_bytes()))
        else:
            writer = {"r.csv": can.CSVWriter, "r.blf": can.BLFWriter, "r.asc": can.ASCWriter}[name](
                str(p)
            )
            for m in msgs:
                writer.on_message_received(m)
            writer.stop()
        out = tmp_path / f"{name}.toml"
        assert calibrate("ringdown", p, "--out", out) == 0, name
        bodies[name] = out.read_text().splitlines()[1:]  # line 0 names the file
    assert bodies["r.csv"] == bodies["r.blf"] == bodies["r.asc"] == bodies["r.csv.gz"]
    cfg = check_ringdown(tmp_path / "r.csv.toml")
    assert cfg.instrument.angle_lsb == pytest.approx(1e-9)


def test_a_rotated_capture_calibrates_as_one_record(tmp_path, static):
    """A rotated capture (the registry's rotation set, as replay reads it): the pieces
    together give the record of one file."""
    from accel_rt.drivers import SerialCapture

    data = b"".join(encode_serial(f) for f in _frames(static.angle))
    one, rot = tmp_path / "one.artcap", tmp_path / "rot" / "c.artcap"
    rot.parent.mkdir()
    for path, max_bytes in ((one, None), (rot, 8192)):
        cap = SerialCapture(path, max_bytes)
        for k in range(0, len(data), 1000):
            cap.put(1.0 + k * 1e-6, data[k : k + 1000])
        cap.close()
    assert len(list(rot.parent.iterdir())) >= 3
    o1, o2 = tmp_path / "a.toml", tmp_path / "b.toml"
    assert calibrate("noise", one, "--out", o1) == 0
    assert calibrate("noise", rot, "--out", o2) == 0
    assert o1.read_text().splitlines()[1:] == o2.read_text().splitlines()[1:]


def test_noise_terms_the_record_cannot_hold_are_said(tmp_path, capsys):
    """A white-noise record: the AR(1) term is dropped, one note says why, exit 0; a
    record whose white and AR(1) variances trade off: written, with a note saying how
    loosely and how long a record would pin them (docs/EXIT_STATUS.md)."""
    white = sim.simulate(30_000, D0, 2 * np.pi * F, sigma_white=1e-6, lsb=1e-9, seed=41)
    p = tmp_path / "white.npz"
    np.savez(p, angle=white.angle, delta0=D0)
    out = tmp_path / "w.toml"
    assert calibrate("noise", p, "--out", out) == 0
    err = capsys.readouterr().err
    assert "note: the record shows no AR(1) disturbance beside the white noise" in err
    assert "σ_d = 0 is used" in err and err.count("\n") == 1
    cfg = load_config(out)
    assert cfg.noise.sigma_ar1 == 0 and cfg.noise.sigma_white == pytest.approx(1e-6, rel=0.03)
    loose = sim.simulate(
        50_000, D0, 2 * np.pi * F, sigma_white=1e-6, sigma_ar1=1e-6, rho=-0.3, lsb=1e-9, seed=4
    )
    p = tmp_path / "loose.npz"
    np.savez(p, angle=loose.angle, delta0=D0)
    assert calibrate("noise", p, "--out", out) == 0
    err = capsys.readouterr().err
    assert (
        "note: the record separates the white noise from the AR(1) disturbance only loosely" in err
        and "would give both σ to 3 %" in err
    )
    cfg = load_config(out)
    assert cfg.noise.rho == pytest.approx(-0.3, abs=0.1)
