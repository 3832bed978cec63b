"""``accel-rt calibrate ringdown|noise FILE --out cfg.toml``: ω, ξ and R measured from data.

``ringdown``: a record of a free swing decaying after a kick → ``[instrument]``
frequency_hz (ω/2π, the small-swing frequency) and xi, with their standard uncertainties,
the residual and the check of the frequency's amplitude dependence against ω(1 − A²/16).
``noise``: a static record (constant acceleration, no swing) → ``[noise]`` sigma_white,
sigma_ar1, rho (white + AR(1), eq. 5), optionally the measured autocovariance
(``--keep-autocovariance``), and the overlapping Allan deviation with its IEEE-952 reading.

The output is a TOML fragment with the calibrated keys (plus instrument.delta0 and
instrument.angle_lsb when the file states them), or with ``--config BASE`` the full
configuration BASE with those keys replaced; either loads with ``--config`` in ``run``,
``replay`` and ``demo``.

Inputs (by content and suffix): a CSV/TXT of samples (one column of angles in rad, or
``time,angle``; a header line is skipped), NPZ (``angle`` [+ ``t`` or ``delta0``]) or NPY,
a raw serial byte stream of accel-rt frames or an ``accel-rt run --capture`` file
(.artcap), and any CAN log python-can reads (.asc, .blf, .log, .trc, .csv, .mf4, .db;
our frames, CAN ids from the config's ``[protocol]``). ``--start``/``--stop`` cut the
record (seconds from its first sample), e.g. to drop a saturated kick.

Files are read by ``accel_rt.replay.records.read_samples`` (the input registry of
``accel_rt.replay.inputs``, the replay's inputs and decoders): a truncated or damaged log
or capture is used as far as it is readable, with one line on stderr ("FILE is truncated
after M messages (…)"). Exit status: 0 calibrated; 2 bad input or arguments, or a record the fit
refuses (one sentence); 4 calibrated from a truncated or damaged file.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from ..config import ConfigError, from_dict, load_config
from ..estimation import AR1Noise, fit_noise, fit_ringdown
from ._common import check_number, input_file

NAME = "calibrate"
HELP = "measure ω, ξ (ring-down record) or the noise model (static record) from a file"


def add_arguments(p):
    p.add_argument(
        "kind",
        choices=("ringdown", "noise"),
        help="ringdown: free swing after a kick; noise: static record",
    )
    p.add_argument(
        "file", metavar="FILE", help="record (CSV, NPZ/NPY, serial stream or capture, CAN log)"
    )
    p.add_argument(
        "--out",
        "-o",
        metavar="CFG",
        required=True,
        help="write the calibrated configuration (TOML) here",
    )
    p.add_argument(
        "--config",
        metavar="BASE",
        help="base instrument TOML: write the full "
        "configuration with the calibrated keys replaced (also supplies δ0, the "
        "angle LSB and the CAN ids)",
    )
    p.add_argument(
        "--delta0",
        type=float,
        metavar="S",
        help="sample interval, s (for files that do not state it)",
    )
    p.add_argument("--start", type=float, metavar="S", help="use samples from S seconds on")
    p.add_argument("--stop", type=float, metavar="S", help="use samples before S seconds")
    p.add_argument(
        "--plot",
        metavar="F.png",
        help="plot the fit (needs matplotlib: pip install 'accel-rt[plot]')",
    )
    p.add_argument(
        "--keep-autocovariance",
        nargs="?",
        type=int,
        const=0,
        metavar="LAGS",
        help="noise: write the measured autocovariance as noise.autocovariance "
        "(the fitted model corrected by the data over LAGS lags, default 20 "
        "correlation times; the model's tail beyond)",
    )
    p.add_argument(
        "--allow-lines",
        action="store_true",
        help="noise: leave spectral lines (vibration) out of the fit instead of "
        "refusing the record",
    )
    p.add_argument(
        "--detrend",
        choices=("constant", "linear"),
        default="constant",
        help="noise: remove the mean (default) or also a linear drift",
    )
    p.add_argument(
        "--progress",
        action=__import__("argparse").BooleanOptionalAction,
        default=None,
        help="progress line (default: on a TTY)",
    )


class _Progress:
    """A tqdm bar on stderr, only when enabled (``--progress``; on a TTY by default):
    ``progress(text)`` names the step (the fits' phases: text and elapsed time);
    ``done``/``total`` count what is read (a serial stream's bytes against its size, a
    CAN log's messages, whose number is unknown until read)."""

    def __init__(self, enabled: bool, label: str):
        self.enabled = enabled
        self.label = label
        self.bar = None
        self.counting = False

    def __call__(
        self,
        text: str,
        force: bool = False,
        *,
        done: int | None = None,
        total: int | None = None,
        unit: str = "B",
    ) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        counting = done is not None
        if self.bar is None or counting != self.counting:
            self.done()
            fmt = None if counting else "{desc} [{elapsed}]"
            self.bar = tqdm(
                total=total,
                desc=f"{self.label}: {text}",
                unit=unit,
                unit_scale=True,
                leave=False,
                dynamic_ncols=True,
                bar_format=fmt,
            )
            self.counting = counting
        else:
            self.bar.set_description_str(f"{self.label}: {text}", refresh=False)
        if counting:
            self.bar.update(done - self.bar.n)  # tqdm redraws at most every 0.1 s
        else:
            self.bar.refresh()

    def done(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


# --------------------------------------------------------------------------------------


def _select(s, delta0, start, stop):
    """The samples of the AngleRecord ``s`` within --start/--stop (index, angle)."""
    if delta0 is None:
        raise ValueError(
            f"{s.source}: the file does not state the sample interval; give "
            "--delta0 S (or --config with instrument.delta0)"
        )
    t = s.index * delta0
    keep = np.ones(t.size, dtype=bool)
    if start is not None:
        keep &= t >= start
    if stop is not None:
        keep &= t < stop
    if not np.any(keep):
        raise ValueError(
            f"--start/--stop leave no samples (the record spans 0 … {t[-1] + delta0:.6g} s)"
        )
    angle, index = s.angle[keep], s.index[keep]
    if s.saturated is not None and np.any(s.saturated[keep]):
        sat = s.saturated[keep]
        first = float(index[np.argmax(sat)] * delta0)
        last = float(index[len(sat) - 1 - np.argmax(sat[::-1])] * delta0)
        raise ValueError(
            f"the record saturates: {int(sat.sum())} samples are flagged SATURATED by the "
            f"sensor, between {first:.6g} s and {last:.6g} s; cut them off with --start / "
            "--stop"
        )
    return angle, index


def _fmt(v, e):
    return f"{v:.10g} ± {e:.2g}"


def check_options(args) -> None:
    """The numeric options in their ranges and the record a readable regular file."""
    from ..config import DELTA0_RANGE

    if args.delta0 is not None and not (math.isfinite(args.delta0) and args.delta0 > 0):
        raise ValueError(f"--delta0 {args.delta0}: must be a number of seconds > 0")
    check_number("--delta0", args.delta0, lo=DELTA0_RANGE[0], hi=DELTA0_RANGE[1], unit="s")
    check_number("--start", args.start, lo=0, hi=1e9, unit="s")
    check_number("--stop", args.stop, lo=0, lo_open=True, hi=1e9, unit="s")
    if args.start is not None and args.stop is not None and args.stop <= args.start:
        raise ValueError(f"--stop {args.stop} must be after --start {args.start}")
    check_number("--keep-autocovariance", args.keep_autocovariance, lo=0, hi=1_000_000, unit="lags")
    input_file(args.file, "file")


def run(args) -> int:
    check_options(args)
    base = load_config(args.config) if args.config else None
    cfg0 = base if base is not None else load_config(None)
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise ValueError(
                "--plot needs matplotlib, which is not installed: pip install 'accel-rt[plot]'"
            ) from None
    show = args.progress if args.progress is not None else sys.stderr.isatty()
    progress = _Progress(bool(show), f"accel-rt calibrate {args.kind}")
    from firmware_protocol import CanLayout

    from ..replay.records import read_samples

    layout = CanLayout(cfg0.protocol.can_base_id, cfg0.protocol.can_extended_id)
    s = read_samples(args.file, layout=layout, progress=progress)
    progress.done()
    for defect in s.defects:
        print(f"accel-rt calibrate: {defect}", file=sys.stderr)
    lsb = s.angle_lsb
    if s.saturated is not None:  # frames: counts → rad
        if lsb is None:
            lsb = cfg0.instrument.angle_lsb
            s.notes.append(
                f"no DeviceInfo in the record; angle LSB {lsb:g} rad from the configuration"
            )
        s.angle = s.angle * lsb
    delta0 = args.delta0 if args.delta0 is not None else s.delta0
    if delta0 is None and base is not None:
        delta0 = base.instrument.delta0
    angle, index = _select(s, delta0, args.start, args.stop)
    notes_printed = list(s.notes)
    for note in notes_printed:
        print(f"note: {note}", file=sys.stderr)
    instrument = {}
    if s.delta0 is not None or args.delta0 is not None:
        instrument["delta0"] = float(delta0)
    if s.angle_lsb is not None:
        instrument["angle_lsb"] = float(s.angle_lsb)
    lines = [
        f"# accel-rt calibrate {args.kind} {Path(args.file).name}: "
        f"{angle.size} samples, δ0 = {delta0:.6g} s"
    ]
    try:
        if args.kind == "ringdown":
            res = fit_ringdown(angle, delta0, t=index * delta0, progress=progress)
            xi = res.xi
            if xi < 0:
                if xi < -3 * res.xi_stderr:
                    raise ValueError(
                        f"the fitted damping is negative (ξ = {xi:.3g} ± {res.xi_stderr:.2g}): "
                        "the swing grows, so this is not a free ring-down"
                    )
                xi = 0.0
                s.notes.append(
                    f"ξ = {res.xi:.3g} ± {res.xi_stderr:.2g} is consistent with 0; writing xi = 0"
                )
            data = {"instrument": {"frequency_hz": res.frequency_hz, "xi": xi, **instrument}}
            summary = _ringdown_summary(res)
        else:
            res = fit_noise(
                angle,
                delta0,
                index=index,
                detrend=args.detrend,
                allow_lines=args.allow_lines,
                progress=progress,
            )
            s.notes.extend(res.notes)  # a term dropped or loosely separated: say so
            noise = {"sigma_white": res.sigma_white, "sigma_ar1": res.sigma_ar1, "rho": res.rho}
            if args.keep_autocovariance is not None:
                lags = args.keep_autocovariance or None
                noise["autocovariance"] = [float(v) for v in res.measured_autocovariance(lags)]
            data = {"noise": noise}
            if instrument:
                data["instrument"] = instrument
            summary = _noise_summary(res)
    finally:
        progress.done()
    for note in s.notes[len(notes_printed) :]:
        print(f"note: {note}", file=sys.stderr)
    lines += ["# " + ln for ln in summary]
    try:
        cfg = from_dict(data, args.out, base=base if base is not None else cfg0)
    except ConfigError as exc:
        raise ValueError(
            f"the calibrated values do not make a valid configuration: {exc}"
        ) from None
    if base is not None:
        body = cfg.to_toml()
    else:
        body = _fragment(data)
    out = Path(args.out)
    try:
        out.write_text("\n".join(lines) + "\n\n" + body, encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot write {out}: {exc.strerror}") from None
    load_config(out)  # what we wrote must load unchanged
    for ln in summary:
        print(ln)
    print(f"wrote {out}" + (f" (full configuration from {args.config})" if base else ""))
    if args.plot:
        from ..plots import calibration_plot  # matplotlib only when asked

        calibration_plot(args.kind, res, angle, index * delta0, args.plot)
        print(f"plot: {args.plot}")
    return 4 if s.defects else 0


def _fragment(data):
    """TOML for {section: {key: float or list of floats}} (repr keeps every digit)."""
    out = []
    for section, values in data.items():
        out.append(f"[{section}]")
        for k, v in values.items():
            if isinstance(v, list):
                text = "[" + ", ".join(repr(float(x)) for x in v) + "]"
            else:
                text = repr(float(v))
            out.append(f"{k} = {text}")
        out.append("")
    return "\n".join(out)


def _ringdown_summary(r):
    out = [
        f"f = ω/2π = {_fmt(r.frequency_hz, r.frequency_hz_stderr)} Hz  "
        f"(ω = {_fmt(r.omega, r.omega_stderr)} rad/s)",
        f"ξ = {_fmt(r.xi, r.xi_stderr)}",
        f"α_H = {_fmt(r.alpha_h, r.alpha_h_stderr)} rad, amplitude {r.amplitude:.4g} → "
        f"{r.final_amplitude:.4g} rad over {r.duration:.4g} s",
        f"residual RMS {r.residual_rms:.3g} rad ({r.n_samples} samples)",
        _residual_noise_line(r.residual_noise),
    ]
    c = r.frequency_check
    if c is None:
        out.append("frequency vs amplitude: too few periods for the sub-window check")
    else:
        out.append(
            f"frequency vs amplitude: ω_j = Ω(1 − c·A²) over {c.times.size} "
            f"sub-windows, c = {c.coefficient:.5g} ± {c.coefficient_stderr:.2g} "
            f"(1/16 = 0.0625; exact pendulum over these amplitudes {c.exact:.5g}; "
            f"{c.deviation_sigma:+.1f} σ)"
        )
    return out


def _residual_noise_line(noise):
    """How the ring-down uncertainties were obtained: the GLS noise model, or the HAC."""
    if noise is None:
        return "uncertainties: least squares, HAC sandwich (too short for a noise fit)"
    parts = []
    for c in noise.components():
        if isinstance(c, AR1Noise):
            parts.append(f"AR(1) σ_d = {c.sigma:.3g} rad, ρ = {c.rho:.4g}")
        else:
            parts.append(f"white σ_AS = {c.sigma:.3g} rad")
    return f"uncertainties: generalised least squares with the residuals' {' + '.join(parts)}"


def _noise_summary(r):
    out = [
        f"σ_AS = {_fmt(r.sigma_white, r.sigma_white_stderr)} rad",
        f"σ_d = {_fmt(r.sigma_ar1, r.sigma_ar1_stderr)} rad, ρ = {_fmt(r.rho, r.rho_stderr)}"
        f" (correlation time {r.correlation_time:.3g} s)",
        f"{r.n_samples} samples in {r.n_segments} gap-free piece(s), mean {r.mean:.6g} rad",
    ]
    a = r.allan
    if a is not None:
        b = "≤ " if a.bias_instability_bounded else ""
        out.append(
            f"Allan deviation: white noise N = {a.white_noise:.3g} rad·√s, bias "
            f"instability B {b}{a.bias_instability:.3g} rad (at τ = "
            f"{a.bias_instability_tau:.3g} s), random walk K = {a.random_walk:.3g} "
            "rad/√s"
        )
    return out
