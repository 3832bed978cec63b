"""The estimator's memory against the budget's estimate (docs/EXIT_STATUS.md).

Each configuration is built in a fresh process (``build_estimator()`` + ``pipeline_for``)
and its peak RSS growth and tracemalloc peak printed beside ``config.estimator_memory_bytes``'s
figure. ``--windows 1000,10000,30000`` chooses the K of the default instrument (the
refined compensation's fit takes minutes past K = 30 000 on this machine).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = r"""
import json, sys, tracemalloc
from accel_rt.config import from_dict
from accel_rt.stream import pipeline_for
class Src: index_bits, kind = 32, "serial"
def rss(key):
    return next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith(key))
cfg = from_dict(json.loads(sys.argv[1]))
base = rss("VmRSS:"); tracemalloc.start()
pipeline_for(cfg, cfg.build_estimator(), Src, cfg.estimator.hop, cfg.estimator.max_gap)
print(json.dumps([tracemalloc.get_traced_memory()[1], rss("VmHWM:") - base]))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", default="1000,10000")
    a = ap.parse_args()
    from accel_rt.config import estimator_memory_bytes, from_dict

    env = dict(os.environ, ACCEL_RT_MEMORY_BUDGET_MB="1e9")
    print("| configuration | estimate | RSS peak growth | tracemalloc peak |")
    print("| --- | ---: | ---: | ---: |")
    for k in map(int, a.windows.split(",")):
        d = {"estimator": {"window": k}}
        est = estimator_memory_bytes(from_dict(d))
        out = subprocess.run(
            [sys.executable, "-c", CHILD, json.dumps(d)],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        traced, rss = json.loads(out.splitlines()[-1])
        print(
            f"| default, K = {k} | {est / 1e6:.1f} MB | {rss / 1e6:.1f} MB | "
            f"{traced / 1e6:.1f} MB |"
        )


if __name__ == "__main__":
    main()
