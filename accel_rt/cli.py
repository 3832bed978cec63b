"""``accel-rt`` command line: a thin dispatcher over ``accel_rt.commands``.

Each subcommand is a module in ``accel_rt/commands/`` with ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; modules are found by name, so adding a
command touches nothing else. A ``ValueError`` (bad configuration, bad argument) ends the
command with one clear sentence and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from . import __version__, commands


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="accel-rt", description=(
        "Real-time acceleration from a pendulous accelerometer's angle samples."))
    ap.add_argument("--version", action="version", version=f"accel-rt {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue  # shared helpers, not a subcommand
        mod = importlib.import_module(f"{commands.__name__}.{info.name}")
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.__doc__)
        mod.add_arguments(p)
        p.set_defaults(func=mod.run)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:  # configuration errors: one clear sentence, no traceback
        print(f"accel-rt {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
