"""Helpers shared by the subcommands (not a subcommand: ``accel_rt.cli`` skips ``_*``).

Light at import (argparse-level only): the heavy modules are imported inside the checks
that need them, so a command's ``--help`` stays quick.
"""

from __future__ import annotations


def add_estimator_arguments(p) -> None:
    """``--config``, ``--hop``, ``--max-gap``: the instrument and the pipeline's options."""
    p.add_argument("--config", metavar="F", help="instrument TOML (default: built-in)")
    p.add_argument("--hop", type=int, help="emit every N-th window (config estimator.hop)")
    p.add_argument("--max-gap", type=int, help="mask gaps up to N samples (config)")
    add_memory_budget_argument(p)


def bus_config(args) -> dict | None:
    """The ``can.Bus`` keyword arguments from python-can's CLI options (``can.cli``), or
    None when neither an interface nor a channel was given."""
    cfg = {}
    for key in ("channel", "interface", "bitrate", "fd", "data_bitrate", "timing"):
        if key in args and getattr(args, key) is not None:
            cfg[key] = getattr(args, key)
    if "bus_kwargs" in args and args.bus_kwargs:
        cfg.update(args.bus_kwargs)
    return cfg if ("interface" in cfg or "channel" in cfg) else None


# --------------------------------------------------------------------------------------
# option ranges: one sentence (ValueError) before any work


def check_number(
    option: str, value, *, lo=None, hi=None, lo_open: bool = False, unit: str = "", why: str = ""
) -> None:
    """Refuse ``value`` of ``option`` unless it is finite and within [lo, hi] (``lo_open``:
    strictly above lo). None (the option not given) passes."""
    if value is None:
        return
    import math

    u = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        want = f"{'>' if lo_open else '≥'} {_num(lo)} and ≤ {_num(hi)}{u}"
    elif lo is not None:
        want = f"{'>' if lo_open else '≥'} {_num(lo)}{u}"
    else:
        want = f"≤ {_num(hi)}{u}"
    try:
        finite = math.isfinite(value)
    except OverflowError:
        finite = False
    ok = (
        finite
        and (lo is None or (value > lo if lo_open else value >= lo))
        and (hi is None or value <= hi)
    )
    if not ok:
        what = "a finite number " if not finite else ""
        shown = value if isinstance(value, int) else _num(value)
        raise ValueError(f"{option} {shown}: must be {what}{want}" + (f" ({why})" if why else ""))


def _num(x) -> str:
    if isinstance(x, int):
        return str(x)
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e16 else f"{x:g}"


#: ``accel_rt.config``'s DEFAULT_MEMORY_BUDGET_MB and MEMORY_BUDGET_ENV, for the help text:
#: importing the config imports the estimator (scipy), which ``COMMAND --help`` does not
#: need (tests/test_startup.py checks they agree)
DEFAULT_MEMORY_BUDGET_MB = 512.0
MEMORY_BUDGET_ENV = "ACCEL_RT_MEMORY_BUDGET_MB"


def add_memory_budget_argument(p) -> None:
    p.add_argument(
        "--memory-budget",
        type=float,
        metavar="MB",
        help="refuse an estimator whose weights and buffers would need more "
        f"(default {DEFAULT_MEMORY_BUDGET_MB:g} MB, or ${MEMORY_BUDGET_ENV})",
    )


def check_estimator_options(args) -> None:
    """``--hop``, ``--max-gap``, ``--memory-budget`` and python-can's bit rates."""
    from ..config import MAX_GAP, MAX_HOP

    check_number("--hop", getattr(args, "hop", None), lo=1, hi=MAX_HOP)
    check_number("--max-gap", getattr(args, "max_gap", None), lo=0, hi=MAX_GAP, unit="samples")
    check_number(
        "--memory-budget",
        getattr(args, "memory_budget", None),
        lo=0,
        lo_open=True,
        hi=1e7,
        unit="MB",
    )
    for opt, attr in (("--bitrate", "bitrate"), ("--data-bitrate", "data_bitrate")):
        v = getattr(args, attr, None)
        if isinstance(v, int | float):
            check_number(opt, v, lo=0, lo_open=True, hi=100_000_000, unit="bit/s")


def input_file(path, what: str, option: str | None = None):
    """``path`` checked as a readable regular file (accel_rt.files), or ValueError."""
    from ..files import check_input_file

    return check_input_file(path, what, option)


def dbc_file(path) -> None:
    """``--dbc FILE`` checked before python-can/cantools open it."""
    from ..files import InputFileError, check_input_file

    try:
        check_input_file(path, "DBC file")
    except InputFileError as exc:
        raise ValueError(f"--dbc {path}: cannot read the DBC ({exc.reason})") from None


def dbc_limit(args) -> dict:
    """``--dbc-max-angle`` as DbcSource's ``max_abs_angle`` keyword (empty: its default),
    refused unless a positive finite number of radians."""
    v = getattr(args, "dbc_max_angle", None)
    if v is None:
        return {}
    check_number("--dbc-max-angle", v, lo=0.0, hi=10.0, lo_open=True, unit="rad")
    return {"max_abs_angle": float(v)}
