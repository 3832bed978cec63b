"""A light start (issue 13, point 5): the command line imports a command's heavy machinery
only for that command, and compiled modules are warmed at first use with one line of
notice when numba compiles them (``accel_rt.jit``), never a silent stall.

The import checks run in fresh interpreters (``sys.modules`` of this one is full); the
notice check compiles a one-kernel module in an empty ``NUMBA_CACHE_DIR``, twice.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import textwrap
import threading
import time

import pytest

import accel_rt.jit as jit
from accel_rt.cli import build_parser, discover_commands, main

HEAVY = (
    "numpy",
    "scipy",
    "numba",
    "can",
    "serial",
    "cantools",
    "pyarrow",
    "matplotlib",
    "distributed",  # replay --cluster only
    "dask",
)


def _modules_after(code: str) -> set[str]:
    """Top-level packages imported by ``code`` in a fresh interpreter."""
    probe = code + "\nimport sys; print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))"
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, env=os.environ
    ).stdout
    return set(out.split())


@pytest.mark.parametrize("argv", [["--version"], ["--help"]], ids=["version", "help"])
def test_version_and_help_import_no_heavy_module(argv):
    code = textwrap.dedent(f"""
        import contextlib, io
        from accel_rt.cli import main
        with contextlib.redirect_stdout(io.StringIO()):
            try:
                main({argv!r})
            except SystemExit:
                pass
        """)
    loaded = _modules_after(code)
    assert "accel_rt" in loaded
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_building_the_parser_imports_no_command():
    loaded = _modules_after(
        "from accel_rt.cli import build_parser; build_parser()\n"
        "import sys; assert not [m for m in sys.modules "
        "if m.startswith('accel_rt.commands.') and "
        "m != 'accel_rt.commands._common']"
    )
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_a_command_imports_only_itself():
    code = textwrap.dedent("""
        import contextlib, io, sys
        from accel_rt.cli import main
        with contextlib.redirect_stdout(io.StringIO()):
            try:
                main(["emulate", "--help"])
            except SystemExit:
                pass
        cmds = sorted(m for m in sys.modules if m.startswith("accel_rt.commands.")
                      and m != "accel_rt.commands._common")  # the light shared helpers
        assert cmds == ["accel_rt.commands.emulate"], cmds
        """)
    _modules_after(code)


def test_help_constants_are_the_configs():
    import accel_rt.cli as cli
    import accel_rt.commands._common as common
    import accel_rt.config as config

    assert common.DEFAULT_MEMORY_BUDGET_MB == config.DEFAULT_MEMORY_BUDGET_MB
    assert common.MEMORY_BUDGET_ENV == config.MEMORY_BUDGET_ENV == cli.MEMORY_BUDGET_ENV


def test_discovery_reads_what_the_modules_say():
    """NAME, HELP and the description read from the sources are the modules' own."""
    for cmd in discover_commands():
        mod = importlib.import_module(cmd.module)
        assert (cmd.name, cmd.help, cmd.doc) == (mod.NAME, mod.HELP, mod.__doc__)


def test_lazy_and_complete_parsers_parse_alike():
    argv = ["replay", "a.artcap", "--hop", "5", "--csv", "o.csv"]
    lazy, full = (
        build_parser(argv).parse_args(argv),
        build_parser(argv, complete=True).parse_args(argv),
    )
    assert vars(lazy) == vars(full)


def test_interrupt_while_a_command_imports(monkeypatch, capsys):
    """SIGINT (KeyboardInterrupt) while argparse imports the command: 130, one line."""
    real = importlib.import_module

    def interrupted(name, *a, **k):
        if name == "accel_rt.commands.demo":
            raise KeyboardInterrupt
        return real(name, *a, **k)

    monkeypatch.delitem(sys.modules, "accel_rt.commands.demo", raising=False)
    monkeypatch.setattr(importlib, "import_module", interrupted)
    assert main(["demo"]) == 130
    assert capsys.readouterr().err.strip() == "accel-rt: interrupted"


# -- accel_rt.jit ----------------------------------------------------------------------

KERNEL = """
import numpy as np
from numba import njit

__all__ = ["twice", "warm"]


@njit(cache=True)
def twice(x):
    return x * 2.0


def warm():
    assert twice(np.arange(3.0))[2] == 4.0
"""

LOADER = (
    "from accel_rt.jit import load_compiled; "
    "m = load_compiled('startup_kernel', 'the test kernel'); print(m.twice(2.0))"
)


def _load_in_fresh_process(src_dir, cache_dir) -> subprocess.CompletedProcess:
    env = dict(
        os.environ,
        NUMBA_CACHE_DIR=str(cache_dir),
        PYTHONPATH=os.pathsep.join([str(src_dir), os.environ.get("PYTHONPATH", "")]),
    )
    return subprocess.run(
        [sys.executable, "-c", LOADER], capture_output=True, text=True, env=env, timeout=300
    )


NOTICE = "accel-rt: compiling the test kernel once (a few seconds; cached for later runs)"


def test_cold_cache_says_one_line_warm_cache_nothing(tmp_path):
    """An empty NUMBA_CACHE_DIR: the notice, once; the same directory again: nothing
    (numba honours NUMBA_CACHE_DIR for cache=True kernels, and the index says warm)."""
    src, cache = tmp_path / "src", tmp_path / "cache"
    src.mkdir()
    cache.mkdir()
    (src / "startup_kernel.py").write_text(KERNEL)
    first = _load_in_fresh_process(src, cache)
    assert first.returncode == 0, first.stderr
    assert first.stdout.strip() == "4.0"
    assert first.stderr.splitlines() == [NOTICE]
    assert any(cache.rglob("startup_kernel.twice-*.nbi"))  # written where we said
    second = _load_in_fresh_process(src, cache)
    assert second.returncode == 0, second.stderr
    assert second.stderr == ""
    (src / "startup_kernel.py").write_text(KERNEL + "\n# changed\n")  # stale index
    os.utime(src / "startup_kernel.py", (time.time() + 5, time.time() + 5))
    third = _load_in_fresh_process(src, cache)
    assert third.stderr.splitlines() == [NOTICE]


def _fake_module(tmp_path, monkeypatch, name: str, body: str):
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(body))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    monkeypatch.delitem(jit._loaded, name, raising=False)


def test_loaded_and_warmed_once_across_threads(tmp_path, monkeypatch, capsys):
    _fake_module(
        tmp_path,
        monkeypatch,
        "startup_slow",
        """
        import time
        calls = []

        def warm():
            calls.append(1)
            time.sleep(0.2)
        """,
    )
    got = []
    threads = [
        threading.Thread(
            target=lambda: got.append(jit.load_compiled("startup_slow", "the slow one"))
        )
        for _ in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(got) == 4 and all(m is got[0] for m in got)
    assert got[0].calls == [1]
    assert capsys.readouterr().err == ""  # slow, but nothing compiled: no notice


def test_notice_only_for_the_modules_own_compiles(tmp_path, monkeypatch, capsys):
    """In-process (no cache): compiling the module's kernel says it, once; compiling
    another module's kernel during the warm-up is not announced as this one's."""
    _fake_module(
        tmp_path,
        monkeypatch,
        "startup_other",
        """
        from numba import njit

        @njit
        def inc(x):
            return x + 1
        """,
    )
    _fake_module(
        tmp_path,
        monkeypatch,
        "startup_own",
        """
        from numba import njit
        import startup_other

        @njit
        def dec(x):
            return x - 1

        def warm():
            assert startup_other.inc(1) == 2
            assert dec(1) == 0
            assert dec(2) == 1
        """,
    )
    _fake_module(
        tmp_path,
        monkeypatch,
        "startup_foreign",
        """
        import startup_other

        def warm():
            assert startup_other.inc(1.5) == 2.5
        """,
    )
    jit.load_compiled("startup_own", "the own one")
    assert capsys.readouterr().err.splitlines() == [
        "accel-rt: compiling the own one once (a few seconds; cached for later runs)"
    ]
    jit.load_compiled("startup_own", "the own one")
    jit.load_compiled("startup_foreign", "the foreign one")
    assert capsys.readouterr().err == ""


def test_warm_command_ahead_of_time(tmp_path, monkeypatch, capsys):
    _fake_module(tmp_path, monkeypatch, "startup_quick", "def warm():\n    pass\n")
    monkeypatch.setattr(jit, "COMPILED_MODULES", {"startup_quick": "the quick one"})
    assert main(["warm"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("accel-rt warm: the quick one: ready in "), err
