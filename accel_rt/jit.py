"""Compiled (numba) modules loaded once per process, warmed, and never a silent stall.

    load_compiled("accel_rt.replay._scan", "the replay's frame scan") -> module

imports the module (its kernels are ``@njit(cache=True)``), then calls its ``warm()`` — a
function each compiled module defines, calling every kernel once on tiny inputs of the
exact types its callers pass — so numba compiles or loads every kernel now, not in the
middle of a run. Loading from numba's on-disk cache takes milliseconds per kernel;
compiling takes seconds, so when numba compiles one line goes to stderr as it starts::

    accel-rt: compiling the replay's frame scan once (a few seconds; cached for later runs)

and nothing when the cache is warm. "Compiles" is numba's own word: its ``numba:compile``
event (``numba.core.event``), which a dispatcher broadcasts only after its cache missed
(cache empty, from another numba or Python, older than the source, another CPU, or a
signature not cached yet) — no guess from a timer, no false notice on a slow machine. The
cache lives beside the sources (``__pycache__``) or in ``$NUMBA_CACHE_DIR``; ``accel-rt
warm`` fills it ahead of time.

Thread-safe; each module is loaded and warmed once per process (a second caller waits
for the first's warm-up).
"""

from __future__ import annotations

import importlib
import sys
import threading
from types import ModuleType

__all__ = ["load_compiled", "warm_estimator", "COMPILED_MODULES"]

#: every compiled module of accel-rt and what its notice calls it (``accel-rt warm``)
COMPILED_MODULES = {
    "accel_rt.replay._scan": "the replay's frame scan",
    "accel_rt.estimation._kernels": "the window estimator's compiled loops",
}

_locks_lock = threading.Lock()
_locks: dict[str, threading.Lock] = {}  # one per module: one warm-up at a time for it
_loaded: dict[str, ModuleType] = {}


def load_compiled(module: str, what: str) -> ModuleType:
    """The compiled module ``module`` (dotted name), imported and warmed (its ``warm()``
    called) once per process. ``what`` names it in the one line said on stderr when numba
    compiles one of its kernels (a cold cache): ``accel-rt: compiling {what} once (a few
    seconds; cached for later runs)``."""
    mod = _loaded.get(module)
    if mod is not None:
        return mod
    # the import outside our locks: importlib serializes it on its own, and importing a
    # package may itself load (another of) its compiled modules
    mod = importlib.import_module(module)
    with _locks_lock:
        lock = _locks.setdefault(module, threading.Lock())
    with lock:
        if module in _loaded:
            return _loaded[module]
        from numba.core.event import install_listener

        with install_listener("numba:compile", _compile_notice(mod.__name__, what)):
            mod.warm()
        _loaded[module] = mod
        return mod


def warm_estimator() -> None:
    """Load (or compile, saying so) the window estimator's kernels now: ``accel-rt run`` and
    ``demo`` call it while they set up, so a cold cache's compile happens before the
    reader starts, not as a stall of seconds in the middle of the stream (a backlog
    beyond ``--max-lag``, counted in samples_behind)."""
    name = "accel_rt.estimation._kernels"
    load_compiled(name, COMPILED_MODULES[name])


def _compile_notice(module: str, what: str):
    """A numba event listener that says the notice at the first compile of one of
    ``module``'s kernels (the ``numba:compile`` start event; other modules' compiles are
    not ours to announce). Built here: importing ``accel_rt.jit`` imports no numba."""
    from numba.core.event import Listener

    class CompileNotice(Listener):
        said = False

        def on_start(self, event) -> None:
            if self.said:
                return
            disp = (event.data or {}).get("dispatcher")
            if getattr(getattr(disp, "py_func", None), "__module__", None) != module:
                return
            self.said = True
            try:
                print(
                    f"accel-rt: compiling {what} once (a few seconds; cached for later runs)",
                    file=sys.stderr,
                    flush=True,
                )
            except (OSError, ValueError):  # stderr closed: the compile goes on regardless
                pass

        def on_end(self, event) -> None:
            pass

    return CompileNotice()
