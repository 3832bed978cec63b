#!/usr/bin/env python3
"""The PNGs of docs/img/: each plot accel-rt draws, made through its command line.

    python tools/make_plot_screenshots.py [--out docs/img] [--keep DIR]

* ``replay_plot.png`` — ``accel-rt replay REC --plot``: 120 s of the emulator's physics
  (default instrument: 1 kHz, 5 Hz, 2°, window K = 2000) as a serial capture, with a
  30-sample gap at 40 s (masked: 2000 gap-degraded estimates) and a SENSOR_FAULT stretch
  of 2 s at 80 s, both shaded on the plot.
* ``calibrate_ringdown.png`` — ``accel-rt calibrate ringdown REC --plot``: 20 s ring-down
  of accel_rt.sim (f = 5 Hz, 2°, ξ = 5e-3, σ_AS = 1 µrad + AR(1) σ_d = 0.5 µrad, ρ = 0.95).
* ``calibrate_noise.png`` — ``accel-rt calibrate noise REC --plot``: a 60 s static record
  with the same noise.

The PNGs are re-encoded with a 256-colour palette (Pillow, which matplotlib needs anyway)
so that each stays under 150 kB; their sizes are printed.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from accel_rt import sim  # noqa: E402
from accel_rt.cli import main as cli  # noqa: E402
from accel_rt.replay import synth  # noqa: E402
from firmware_protocol import SampleBlock, SampleStatus  # noqa: E402

D0 = 1e-3
F = 5.0
NOISE = dict(sigma_white=1e-6, sigma_ar1=5e-7, rho=0.95)
LIMIT = 150_000  # bytes per PNG


def replay_recording(path: Path) -> None:
    n = 120_000
    counts, dt = synth.angles(n, seed=3)
    status = np.full(n, int(SampleStatus.VALID), np.int64)
    status[80_000:82_000] |= int(SampleStatus.SENSOR_FAULT)
    units = synth.frames(counts, dt, 10, status=status)
    lost = range(40_000, 40_030)  # three frames of 10 samples never arrive: a masked gap
    units = [
        u for u in units if not any(type(f) is SampleBlock and f.first_index in lost for f in u[1])
    ]
    synth.write_serial_capture(path, units)


def calibration_records(d: Path) -> tuple[Path, Path]:
    w = 2 * np.pi * F
    rd = sim.simulate(
        20_000,
        D0,
        w,
        amplitude=np.deg2rad(2.0),
        phase=0.4,
        xi=5e-3,
        acceleration=0.3,
        k_alpha=100.0,
        lsb=1e-9,
        seed=11,
        **NOISE,
    )
    st = sim.simulate(60_000, D0, w, acceleration=0.3, k_alpha=100.0, lsb=1e-9, seed=12, **NOISE)
    p_rd, p_st = d / "ringdown.npz", d / "static.npz"
    np.savez(p_rd, angle=rd.angle, delta0=D0)
    np.savez(p_st, angle=st.angle, delta0=D0)
    return p_rd, p_st


def shrink(png: Path) -> int:
    """Re-encode with a 256-colour palette (plots have few colours); the size in bytes."""
    from PIL import Image

    with Image.open(png) as im:
        q = im.convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT)
    q.save(png, optimize=True)
    return png.stat().st_size


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--out",
        default=str(Path(__file__).resolve().parent.parent / "docs" / "img"),
        help="directory of the PNGs",
    )
    ap.add_argument(
        "--keep", metavar="DIR", help="keep the recordings here (default: a temporary directory)"
    )
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(a.keep or tmp)
        d.mkdir(parents=True, exist_ok=True)
        rec = d / "replay_demo.artcap"
        replay_recording(rec)
        made = [out / "replay_plot.png"]
        rc = cli(["replay", str(rec), "--plot", str(made[0]), "--no-progress"])
        if rc != 0:
            print(f"replay failed ({rc})", file=sys.stderr)
            return rc
        p_rd, p_st = calibration_records(d)
        for kind, p in (("ringdown", p_rd), ("noise", p_st)):
            png = out / f"calibrate_{kind}.png"
            rc = cli(
                [
                    "calibrate",
                    kind,
                    str(p),
                    "--out",
                    str(d / f"{kind}.toml"),
                    "--plot",
                    str(png),
                    "--no-progress",
                ]
            )
            if rc != 0:
                print(f"calibrate {kind} failed ({rc})", file=sys.stderr)
                return rc
            made.append(png)
    status = 0
    for png in made:
        size = shrink(png)
        ok = size <= LIMIT
        status |= not ok
        print(f"{png}: {size / 1e3:.0f} kB{'' if ok else f' (over {LIMIT // 1000} kB)'}")
    return status


if __name__ == "__main__":
    sys.exit(main())
