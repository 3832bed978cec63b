"""``accel-rt`` command line: a thin dispatcher over ``accel_rt.commands``.

Each subcommand is a module in ``accel_rt/commands/`` with ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; modules are found by name, so adding a
command touches nothing else. A command's module is imported only when it runs (or shows
its ``--help``): ``accel-rt --version`` and ``--help`` read NAME and HELP from the sources
and import neither numpy nor scipy, numba or python-can. A ``ValueError`` (bad
configuration, bad argument) ends the command with one clear sentence and exit code 2,
never a traceback.

:func:`main` is the one error boundary of every command: an expected failure (a bad
option, configuration, file, port or bus: ValueError, OSError, UnicodeDecodeError,
python-can and pyserial errors) is one line on stderr and exit status 2; SIGINT before a
command takes it over is "accel-rt: interrupted", 130; anything else is a bug: one line
"accel-rt: internal error (this is a bug, please report it): …" and exit status 70
(EX_SOFTWARE), the traceback with ``accel-rt --debug`` or ``ACCEL_RT_DEBUG=1``. Every
status of every command: docs/EXIT_STATUS.md.
"""

from __future__ import annotations

import argparse
import ast
import errno
import importlib
import importlib.util
import os
import pkgutil
import sys
import traceback
from typing import NamedTuple

from . import __version__, commands

#: exit statuses (docs/EXIT_STATUS.md); the commands return 0, 1, 3, 4 themselves
EXIT_OK, EXIT_NOTHING, EXIT_REFUSED, EXIT_OUTPUT_FAILED, EXIT_DAMAGED = 0, 1, 2, 3, 4
EXIT_SOFTWARE = 70  # EX_SOFTWARE: an unexpected exception, a bug
EXIT_INTERRUPTED = 130
DEBUG_ENV = "ACCEL_RT_DEBUG"
MEMORY_BUDGET_ENV = "ACCEL_RT_MEMORY_BUDGET_MB"  # accel_rt.config.MEMORY_BUDGET_ENV


class CommandInfo(NamedTuple):
    """What the top-level parser shows of a subcommand, and where its code is."""

    name: str
    help: str
    doc: str | None
    module: str


def discover_commands() -> list[CommandInfo]:
    """Every subcommand module of ``accel_rt.commands`` (not ``_*``), sorted by module
    name, with its NAME, HELP and docstring read from the source without importing it:
    the modules import numpy, scipy, numba and python-can, which ``accel-rt --help`` and
    ``--version`` do not need. A module whose NAME or HELP is not a plain string literal
    is imported to read them (correct, only slower)."""
    found = []
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue  # shared helpers, not a subcommand
        module = f"{commands.__name__}.{info.name}"
        found.append(_read_command(module))
    return found


def _read_command(module: str) -> CommandInfo:
    spec = importlib.util.find_spec(module)
    origin = getattr(spec, "origin", None) if spec is not None else None
    consts: dict = {}
    doc = None
    if origin and origin.endswith(".py"):
        try:
            with open(origin, "rb") as f:
                tree = ast.parse(f.read(), origin)
        except (OSError, SyntaxError, ValueError):
            tree = None  # the import below says what is wrong
        if tree is not None:
            doc = ast.get_docstring(tree, clean=False)
            for node in tree.body:
                if (
                    isinstance(node, ast.Assign)
                    and len(node.targets) == 1
                    and isinstance(node.targets[0], ast.Name)
                    and node.targets[0].id in ("NAME", "HELP")
                    and isinstance(node.value, ast.Constant)
                    and isinstance(node.value.value, str)
                ):
                    consts[node.targets[0].id] = node.value.value
    if "NAME" not in consts or "HELP" not in consts:
        mod = importlib.import_module(module)
        return CommandInfo(mod.NAME, mod.HELP, mod.__doc__, module)
    return CommandInfo(consts["NAME"], consts["HELP"], doc, module)


def _command_named(argv, names) -> str | None:
    """The subcommand ``argv`` asks for: its first word that is not an option (the
    top-level options take no value), when that is a command's name."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in names else None
    return None


def build_parser(argv=None, complete: bool = False) -> argparse.ArgumentParser:
    """The ``accel-rt`` parser for the command line ``argv`` (default ``sys.argv[1:]``).

    Every command is listed (NAME, HELP from :func:`discover_commands`); only the one
    ``argv`` names gets its own arguments, i.e. only its module is imported: ``accel-rt
    --help`` imports none, ``accel-rt run …`` imports ``run`` and nothing else.
    ``complete=True`` adds every command's arguments (imports them all)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(
        prog="accel-rt",
        description=("Real-time acceleration from a pendulous accelerometer's angle samples."),
    )
    ap.add_argument("--version", action="version", version=f"accel-rt {__version__}")
    ap.add_argument(
        "--debug",
        action="store_true",
        help=f"print the traceback of an internal error or a refused input (also {DEBUG_ENV}=1)",
    )
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    found = discover_commands()
    wanted = _command_named(argv, {c.name for c in found})
    for cmd in found:
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.doc)
        if complete or cmd.name == wanted:
            mod = importlib.import_module(cmd.module)
            mod.add_arguments(p)
            p.set_defaults(func=mod.run)
    return ap


def main(argv=None) -> int:
    try:
        args = build_parser(argv).parse_args(argv)
    except KeyboardInterrupt:  # SIGINT while the command's module imports (scipy, numba)
        print("accel-rt: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    debug = bool(args.debug) or os.environ.get(DEBUG_ENV, "").strip() not in ("", "0")
    name = f"accel-rt {args.command}"
    saved = os.environ.get(MEMORY_BUDGET_ENV)
    try:
        from .commands import check_number  # light: no numpy, no scipy

        budget = getattr(args, "memory_budget", None)
        if budget is not None:  # the command and its worker processes (replay) see it
            check_number("--memory-budget", budget, lo=0, lo_open=True, hi=1e7, unit="MB")
            os.environ[MEMORY_BUDGET_ENV] = repr(float(budget))
        return args.func(args)
    except KeyboardInterrupt:  # before the command installed its own SIGINT handler
        print("accel-rt: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - the one error boundary of every command
        sentence = describe_error(exc)
        if sentence is not None:
            if debug:
                traceback.print_exc()
            print(f"{name}: {sentence}", file=sys.stderr)
            return EXIT_REFUSED
        if debug:
            traceback.print_exc()
        print(
            f"accel-rt: internal error (this is a bug, please report it): "
            f"{type(exc).__name__}: {_one_line(exc)}; run with --debug or {DEBUG_ENV}=1 "
            "for the traceback",
            file=sys.stderr,
        )
        return EXIT_SOFTWARE
    finally:
        if saved is None:
            os.environ.pop(MEMORY_BUDGET_ENV, None)
        else:
            os.environ[MEMORY_BUDGET_ENV] = saved


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 300 else text[:297] + "..."


def describe_error(exc: BaseException) -> str | None:
    """The one sentence for an expected failure (a bad input, option, file, port or bus),
    or None for an unexpected one (a bug)."""
    try:
        import serial
    except ImportError:  # pragma: no cover - pyserial is a dependency
        serial = None
    try:
        import can
    except ImportError:  # pragma: no cover - python-can is a dependency
        can = None
    if serial is not None and isinstance(exc, serial.SerialException):
        return f"serial port: {_one_line(exc)}"
    if can is not None and isinstance(exc, can.CanError):
        return f"CAN bus: {_one_line(exc)}"
    if isinstance(exc, UnicodeDecodeError):
        return f"an input is not UTF-8 text ({exc.reason} at byte {exc.start}); give a text file"
    if isinstance(exc, ValueError):  # config validation, the commands' own sentences
        return _one_line(exc)
    if isinstance(exc, OSError):
        return _os_error(exc)
    if isinstance(exc, MemoryError):
        return (
            f"out of memory ({_one_line(exc) or 'MemoryError'}): lower "
            "estimator.window or estimator.hop, or free memory"
        )
    if isinstance(exc, ImportError):
        mod = getattr(exc, "name", None)
        fix = f"pip install {mod}" if mod else "reinstall accel-rt"
        return f"a required module is missing ({_one_line(exc)}): {fix}"
    return None


_OS_FIXES = {
    errno.ENOENT: "no such file or directory",
    errno.EISDIR: "is a directory: give a file",
    errno.ENOTDIR: "a part of the path is not a directory",
    errno.EACCES: "permission denied: check the file's permissions",
    errno.EPERM: "operation not permitted: check the file's permissions",
    errno.ENOSPC: "no space left on the device: free space or write elsewhere",
    errno.EROFS: "the file system is read-only: write elsewhere",
    errno.EMFILE: "too many open files: raise the limit (ulimit -n)",
    errno.EBUSY: "the device is busy: is another program using it?",
    errno.ENXIO: "no such device or address",
}


def _os_error(exc: OSError) -> str:
    where = exc.filename if exc.filename is not None else None
    if exc.filename2 is not None:
        where = f"{exc.filename} → {exc.filename2}"
    reason = _OS_FIXES.get(exc.errno) or (exc.strerror or _one_line(exc) or type(exc).__name__)
    return f"{where}: {reason}" if where is not None else f"{reason} ({type(exc).__name__})"


if __name__ == "__main__":
    sys.exit(main())
