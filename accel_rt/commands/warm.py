"""``accel-rt warm``: compile accel-rt's numba kernels now, once, ahead of the first run.

After an install (or an upgrade of accel-rt, numba or Python) the first replay or the first
bulk estimation compiles its kernels, a few seconds each time a cache is cold (one line on
stderr says so). ``accel-rt warm`` does it all up front and fills numba's on-disk cache
(``__pycache__`` beside the sources, or ``$NUMBA_CACHE_DIR``), so later runs load them in
milliseconds. One line per compiled module: what it is, and how long it took.

Exit status: 0 every module is ready (a failure is the command line's: docs/EXIT_STATUS.md).
"""

from __future__ import annotations

NAME = "warm"
HELP = "compile the numba kernels once ahead of time (after an install or an upgrade)"


def add_arguments(p) -> None:
    pass  # nothing to choose: every compiled module is warmed


def run(args) -> int:
    import sys
    import time

    from .. import jit

    for module, what in jit.COMPILED_MODULES.items():
        t0 = time.perf_counter()
        jit.load_compiled(module, what)
        print(
            f"accel-rt warm: {what}: ready in {time.perf_counter() - t0:.2f} s",
            file=sys.stderr,
            flush=True,
        )
    return 0
