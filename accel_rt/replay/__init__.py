"""Replay of captured bus logs through the live pipeline.

    replay_file(path, ReplayOptions(...)) -> ReplayResult   one capture or log
    replay_files(paths, opt, jobs=2, writer=None)          several, in parallel processes
    ReplayResult.columns   sample_index, time, alpha_h, alpha_0h, acceleration,
                           sigma_acceleration, amplitude, phase, flags, missing, delta_alpha_h
    ReplayResult.summary   frames read/used/skipped by reason, gaps, resets, estimate
                           statistics, timing jitter and gaps
    write_csv, write_parquet, write_can_log, write_summary, format_summary, plot

Inputs: accel-rt serial captures (``accel-rt run --capture``) and every log python-can
reads (.asc .blf .log .trc .csv .mf4 .db, .gz of the text ones); our protocol's frames or
a DBC-described third-party signal. See docs/REPLAY.md.
"""

from .engine import (
    COLUMNS,
    NothingUsable,
    ReplayOptions,
    ReplayResult,
    expand_inputs,
    replay_file,
    replay_files,
)
from .report import (
    acceleration_adev,
    format_summary,
    plot,
    write_can_log,
    write_csv,
    write_parquet,
    write_summary,
)
from .sources import ReplayInputError, input_kind

__all__ = [
    "COLUMNS",
    "NothingUsable",
    "ReplayOptions",
    "ReplayResult",
    "ReplayInputError",
    "expand_inputs",
    "replay_file",
    "replay_files",
    "acceleration_adev",
    "format_summary",
    "plot",
    "write_can_log",
    "write_csv",
    "write_parquet",
    "write_summary",
    "input_kind",
]
