"""Helpers shared by the subcommands (not a subcommand: ``accel_rt.cli`` skips ``_*``)."""

from __future__ import annotations


def add_estimator_arguments(p) -> None:
    """``--config``, ``--hop``, ``--max-gap``: the instrument and the pipeline's options."""
    p.add_argument("--config", metavar="F", help="instrument TOML (default: built-in)")
    p.add_argument("--hop", type=int, help="emit every N-th window (config estimator.hop)")
    p.add_argument("--max-gap", type=int, help="mask gaps up to N samples (config)")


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
