"""Subcommands of ``accel-rt``: one module each, found by ``accel_rt.cli``."""
