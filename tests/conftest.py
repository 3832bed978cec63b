"""Session set-up shared by every test module."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels_warm():
    """Compile (or load from numba's cache) every compiled module once, before any test:
    the timed live runs (in-process and subprocess) then measure the stream, not a cold
    cache's first compile (seconds, in a fresh clone), which would back their queue up
    beyond max_lag. The notice test (tests/test_startup.py) uses its own empty cache."""
    from accel_rt.jit import COMPILED_MODULES, load_compiled

    for module, what in COMPILED_MODULES.items():
        load_compiled(module, what)
