"""accel_rt.plots: the replay and calibrate plots write PNGs in engineering units (no
offset notation, acceleration in µm/s² about its mean, amplitude in degrees), the Allan
deviation of the estimates is over independent (disjoint-window) ones, and importing the
module does not import matplotlib."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from accel_rt import plots, sim
from accel_rt.estimation import allan_deviation, fit_noise, fit_ringdown
from accel_rt.replay.engine import COLUMNS, ReplayResult
from firmware_protocol import OutputFlags

PNG = b"\x89PNG\r\n\x1a\n"


def _result(n=6000, window=200, hop=1, delta0=1e-3, seed=3, flags=None):
    """A ReplayResult whose estimates are K-sample moving averages of white noise (what a
    sliding window does to white sample noise), with a known mean and amplitude."""
    rng = np.random.default_rng(seed)
    white = rng.normal(0.0, 1e-4, n * hop + window)
    ma = np.convolve(white, np.ones(window) / window, mode="valid")[::hop][:n]
    idx = np.arange(n, dtype=np.int64) * hop + window - 1
    cols = {k: np.zeros(n) for k in COLUMNS}
    cols["sample_index"] = idx
    cols["time"] = 1.7e9 + idx * delta0
    cols["acceleration"] = 9.80665 + ma
    cols["sigma_acceleration"] = np.full(n, 1e-4 / np.sqrt(window))
    cols["amplitude"] = np.deg2rad(2.0) * np.exp(-np.arange(n) * hop * delta0 / 5.0)
    cols["flags"] = np.full(n, int(OutputFlags.TRACKING), np.int64) if flags is None else flags
    cols["missing"] = np.zeros(n, np.int64)
    return ReplayResult("synthetic.artcap", "serial", cols, {"hop": hop, "window": window}, delta0)


def _no_offset(fig):
    for ax in fig.axes:
        if not ax.axison:
            continue
        for axis in (ax.xaxis, ax.yaxis):
            assert axis.get_offset_text().get_text() == "", (ax.get_title(), axis)


def test_import_does_not_import_matplotlib():
    code = (
        "import sys, accel_rt.plots, accel_rt.replay.report, accel_rt.commands.calibrate;"
        "print('matplotlib' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_replay_plot_units_and_no_offset(tmp_path):
    pytest.importorskip("matplotlib")
    flags = np.full(6000, int(OutputFlags.TRACKING), np.int64)
    flags[1000:1200] = int(OutputFlags.GAP_DEGRADED)
    flags[3000:3050] |= int(OutputFlags.FAULT)
    res = _result(flags=flags)
    png = tmp_path / "r.png"
    fig = plots.replay_plot(res, png)
    assert png.read_bytes()[:8] == PNG
    _no_offset(fig)
    acc_ax, amp_ax, adev_ax = fig.axes[:3]
    # acceleration: deviation from the mean of the unflagged estimates, in µm/s²
    a = res.columns["acceleration"]
    clean = flags == int(OutputFlags.TRACKING)
    mean = a[clean].mean()
    line = [ln for ln in acc_ax.get_lines() if ln.get_label() == "acceleration − mean"][0]
    x, y = (np.ma.filled(v, np.nan) for v in line.get_data())
    ok = np.isfinite(y)
    t = res.columns["time"] - res.columns["time"][0]
    np.testing.assert_allclose(y[ok], (np.interp(x[ok], t, a) - mean) * 1e6, atol=1e-6)
    assert "µm/s²" in acc_ax.get_ylabel() and f"{mean:.9g}" in acc_ax.get_title()
    # amplitude in degrees
    (amp_line,) = [ln for ln in amp_ax.get_lines() if ln.get_label() == "swing amplitude"]
    x, y = (np.ma.filled(v, np.nan) for v in amp_line.get_data())
    ok = np.isfinite(y)
    np.testing.assert_allclose(
        y[ok], np.rad2deg(np.interp(x[ok], t, res.columns["amplitude"])), rtol=1e-12
    )
    assert "°" in amp_ax.get_ylabel() and y[ok].max() == pytest.approx(2.0, rel=1e-9)
    # flagged spans are shaded and named in the legend
    labels = [tx.get_text() for tx in acc_ax.get_legend().get_texts()]
    assert any(s.startswith("gap-degraded (1 span") for s in labels), labels
    assert any(s.startswith("fault (1 span") for s in labels), labels
    # the Allan deviation starts at the window: τ ≥ K·δ0
    (curve,) = adev_ax.containers  # the errorbar of the Allan deviation
    assert "independent" in curve.get_label()
    assert curve.lines[0].get_xdata()[0] >= 200 * 1e-3 - 1e-12


def test_independent_adev_is_over_disjoint_windows():
    res = _result(n=20000, window=200, hop=50)
    c = res.columns
    curve = plots.independent_adev(c["sample_index"], c["acceleration"], res.delta0, 200)
    assert curve.independent and curve.decimation == 4
    assert curve.tau[0] == pytest.approx(200 * 1e-3)
    # the same as the overlapping deviation of each decimated series, σ² pooled over the
    # four ways of decimating (terms-weighted)
    parts = [
        allan_deviation(
            c["acceleration"][o::4][:5000],
            curve.spacing,
            m=np.rint(curve.tau / curve.spacing).astype(int),
        )
        for o in range(4)
    ]
    pooled = np.sqrt(sum(p.adev**2 * p.n_terms for p in parts) / sum(p.n_terms for p in parts))
    np.testing.assert_allclose(curve.adev, pooled, rtol=1e-10)
    # white sample noise: independent estimates give σ(τ0) = the estimates' std, and
    # σ ∝ 1/√τ after; the overlapping deviation of the raw series is far below at τ0
    # and rises with τ (the correlation of overlapping windows)
    std = np.std(c["acceleration"])
    assert curve.adev[0] == pytest.approx(std, rel=0.08)
    slope = np.polyfit(np.log(curve.tau[:8]), np.log(curve.adev[:8]), 1)[0]
    assert slope == pytest.approx(-0.5, abs=0.12)
    # (estimates h samples apart share 1 − h/K of their window: σ·√(h/K) = σ/2 here)
    raw = allan_deviation(c["acceleration"], 50 * res.delta0)
    assert raw.adev[0] == pytest.approx(0.5 * std, rel=0.08)
    assert raw.adev[1] > raw.adev[0]
    # a NaN estimate (a clamped output) breaks the series: the longer side is used
    a = c["acceleration"].copy()
    a[15000] = np.nan
    cut = plots.independent_adev(c["sample_index"], a, res.delta0, 200)
    assert cut.count == 15000 and np.isfinite(cut.adev).all()


def test_adev_without_window_or_too_short_is_noted(tmp_path):
    pytest.importorskip("matplotlib")
    res = _result(n=2000, window=200)  # 10 independent estimates: too few
    fig = plots.replay_plot(res, tmp_path / "s.png")
    texts = [tx.get_text() for tx in fig.axes[2].texts]
    assert any("correlated" in s for s in texts), texts
    res.summary.pop("window")
    curve = plots.independent_adev(
        res.columns["sample_index"], res.columns["acceleration"], res.delta0, None
    )
    assert curve is not None and not curve.independent
    fig = plots.replay_plot(res, tmp_path / "u.png")
    assert "window length unknown" in fig.axes[2].get_title()
    _no_offset(fig)


def test_replay_plot_of_nothing_and_bad_path(tmp_path):
    pytest.importorskip("matplotlib")
    res = _result(n=0)
    assert plots.replay_plot(res, tmp_path / "e.png") is not None
    assert (tmp_path / "e.png").read_bytes()[:8] == PNG
    with pytest.raises(ValueError, match="cannot write"):
        plots.replay_plot(_result(n=100), tmp_path / "missing" / "x.png")


@pytest.fixture(scope="module")
def fits():
    w = 2 * np.pi * 5.0
    noise = dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=0.95)
    rd = sim.simulate(
        6000, 1e-3, w, amplitude=np.deg2rad(2), phase=0.3, xi=2e-3, lsb=1e-9, seed=5, **noise
    )
    st = sim.simulate(4000, 1e-3, w, acceleration=0.3, k_alpha=100.0, lsb=1e-9, seed=6, **noise)
    return rd, fit_ringdown(rd.angle, 1e-3, t=rd.t), fit_noise(st.angle, 1e-3)


def test_calibration_plots(tmp_path, fits):
    pytest.importorskip("matplotlib")
    rd, r, nz = fits
    fig = plots.calibration_plot("ringdown", r, rd.angle, rd.t, tmp_path / "rd.png")
    assert (tmp_path / "rd.png").read_bytes()[:8] == PNG
    _no_offset(fig)
    data = fig.axes[0].get_lines()[0]
    np.testing.assert_allclose(data.get_ydata(), np.rad2deg(rd.angle[::1]), rtol=1e-12)
    assert "°" in fig.axes[0].get_ylabel() and "µrad" in fig.axes[1].get_ylabel()
    np.testing.assert_allclose(fig.axes[1].get_lines()[0].get_ydata(), r.residuals * 1e6)
    fig = plots.calibration_plot("noise", nz, None, None, tmp_path / "nz.png")
    assert (tmp_path / "nz.png").read_bytes()[:8] == PNG
    _no_offset(fig)
    assert "µrad²" in fig.axes[1].get_ylabel()


# -- progress bars (tqdm): with totals when asked, nothing on a non-TTY by default -------


def test_replay_progress_bars(tmp_path, capsys):
    from tqdm import tqdm

    from accel_rt.replay import ReplayOptions, replay_file, replay_files, synth

    counts, dt = synth.angles(3000, seed=9)
    cap = tmp_path / "a.artcap"
    synth.write_serial_capture(cap, synth.frames(counts, dt, 10))
    (tmp_path / "cfg.toml").write_text("[estimator]\nwindow = 200\n")
    opt = ReplayOptions(config=str(tmp_path / "cfg.toml"))
    quiet = replay_file(cap, opt)
    assert capsys.readouterr().err == ""
    opt.progress = True
    res = replay_file(cap, opt)
    err = capsys.readouterr().err
    # the bar's total is the capture's bytes, known from its index before reading
    assert "a.artcap:" in err and f"/{tqdm.format_sizeof(res.summary['bytes'])} [" in err
    assert np.array_equal(res.columns["acceleration"], quiet.columns["acceleration"])
    opt.progress = False
    replay_files([cap, cap], opt, jobs=1)  # progress None: on a TTY only
    assert capsys.readouterr().err == ""
    out = replay_files([cap, cap], opt, jobs=1, progress=True)
    err = capsys.readouterr().err
    assert "replay:" in err and "| 0/2 [" in err
    assert [r[1] is not None for r in out] == [True, True]


def test_calibrate_progress_bar(tmp_path, capsys, fits):
    from accel_rt.cli import main

    rd = fits[0]
    p = tmp_path / "rd.npz"
    np.savez(p, angle=rd.angle, delta0=1e-3)
    assert main(["calibrate", "ringdown", str(p), "--out", str(tmp_path / "a.toml")]) == 0
    assert "ring-down:" not in capsys.readouterr().err  # not a TTY: no bar
    assert (
        main(["calibrate", "ringdown", str(p), "--out", str(tmp_path / "b.toml"), "--progress"])
        == 0
    )
    err = capsys.readouterr().err
    assert "accel-rt calibrate ringdown: ring-down: nonlinear least squares [" in err
    assert "\r" in err  # tqdm redraws in place
    assert (tmp_path / "a.toml").read_text() == (tmp_path / "b.toml").read_text()
