"""The examples in the public entry points' docstrings run and give what they show.

Each entry point a user starts from carries a numpydoc docstring with an ``Examples``
section of at least one doctest; this test runs them (``doctest``, so a changed result or
a broken example fails here) and fails when an entry point has none.
"""

from __future__ import annotations

import doctest
import importlib
import inspect

import numpy as np
import pytest

#: (module, attribute): the public entry points of the package.
ENTRY_POINTS = [
    ("accel_rt.estimation", "WindowEstimator"),
    ("accel_rt.stream", "SlidingEstimator"),
    ("accel_rt.stream", "Pipeline"),
    ("accel_rt.replay", "replay_file"),
    ("accel_rt.estimation", "fit_ringdown"),
    ("accel_rt.estimation", "fit_noise"),
    ("firmware_protocol", "encode_serial"),
    ("firmware_protocol", "SerialDecoder"),
    ("firmware_protocol", "encode_can"),
    ("firmware_protocol", "CanDecoder"),
]


def _examples(obj) -> list[doctest.DocTest]:
    """The doctests of ``obj``'s own docstring, run in its module's namespace (plus np)."""
    finder = doctest.DocTestFinder(recurse=False)
    module = inspect.getmodule(obj)
    return [
        t
        for t in finder.find(obj, obj.__name__, module=module, extraglobs={"np": np})
        if t.examples
    ]


@pytest.mark.parametrize("module, name", ENTRY_POINTS, ids=[n for _, n in ENTRY_POINTS])
def test_entry_point_examples_run(module, name):
    obj = getattr(importlib.import_module(module), name)
    tests = _examples(obj)
    assert tests, f"{module}.{name} has no doctest example in its docstring"
    assert "Examples" in (obj.__doc__ or ""), f"{module}.{name}: no numpydoc Examples section"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for t in tests:
        runner.run(t)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{module}.{name}: {result.failed} example(s) failed"
