"""A screenshot of the live dashboard: docs/img/dashboard.png.

    python tools/make_dashboard_screenshot.py [--out docs/img/dashboard.png] [--at 18]
                                              [--span 30]

Runs ``accel-rt demo --scenario tools/scenarios/dashboard.toml --dashboard
127.0.0.1:PORT`` (the demo's line faults: bit flips, a duplicated frame, garbage; a
0.001° kick at 9 s, flagged MODEL_MISMATCH; no step, so the ±σ band stays readable) as a
subprocess, opens the page in a headless Chromium (Debian's ``chromium`` and
``chromium-driver``, through selenium), waits ``--at`` seconds of the run, with flagged
spans and an Allan curve, and saves the page. Prints the path and what the page showed.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def chromium(width: int = 1280, height: int = 1500):
    """A headless Chromium through selenium, on the system's chromium and chromedriver
    (never a downloaded one), with the browser console log kept."""
    from selenium import webdriver

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        opts.add_argument(a)
    opts.add_argument(f"--window-size={width},{height}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    service = webdriver.ChromeService(
        executable_path=shutil.which("chromedriver") or "/usr/bin/chromedriver"
    )
    return webdriver.Chrome(options=opts, service=service)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "dashboard.png"))
    ap.add_argument("--at", type=float, default=18.0, help="seconds of the run to wait for")
    ap.add_argument("--span", default="30", help="the page's time span, s (30 60 120 300)")
    ap.add_argument("--duration", type=float, default=40.0, help="the demo's duration")
    ap.add_argument(
        "--scenario",
        default=str(ROOT / "tools" / "scenarios" / "dashboard.toml"),
        help="the demo's scenario (default: the demo's line faults and a small kick at 9 s)",
    )
    a = ap.parse_args()
    port = free_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "accel_rt",
            "demo",
            "--duration",
            str(a.duration),
            "--scenario",
            a.scenario,
            "--dashboard",
            f"127.0.0.1:{port}",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        if "dashboard on" not in line:
            print(f"the demo did not start its dashboard: {line.strip()}", file=sys.stderr)
            return 1
        drv = chromium()
        try:
            drv.get(f"http://127.0.0.1:{port}/")
            # the run starts once the estimator is built: wait for estimates, then --at s
            end = time.monotonic() + 180
            while time.monotonic() < end:
                if drv.find_element("id", "acceleration").text not in ("", "—"):
                    break
                time.sleep(0.5)
            drv.execute_script(  # the span selector: a short run fills a shorter span
                "const s = document.getElementById('span'); s.value = arguments[0]; "
                "s.dispatchEvent(new Event('change'));",
                a.span,
            )
            time.sleep(max(0.0, a.at - 3.0))  # the first estimate comes ~3 s into the run
            # the whole page: the window's inner height is its outer one less the frame
            h = drv.execute_script("return document.documentElement.scrollHeight")
            frame = drv.execute_script("return window.outerHeight - window.innerHeight")
            drv.set_window_size(1280, int(h) + int(frame) + 20)
            time.sleep(0.5)
            Path(a.out).parent.mkdir(parents=True, exist_ok=True)
            drv.save_screenshot(a.out)
            shown = {k: drv.find_element("id", k).text for k in ("state", "acceleration", "sigma")}
        finally:
            drv.quit()
        print(f"wrote {a.out}: {shown}")
        return 0
    finally:
        proc.terminate()
        try:
            proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()


if __name__ == "__main__":
    sys.exit(main())
