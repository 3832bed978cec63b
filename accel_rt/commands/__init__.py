"""Subcommands of ``accel-rt``: one module each, found by ``accel_rt.cli``.

``check_number`` (the argument check every command uses) is re-exported for the
dispatcher; ``_common`` holds the helpers the commands share and stays light (no numpy,
no scipy), as ``accel-rt --help`` imports it.
"""

from ._common import check_number

__all__ = ["check_number"]
