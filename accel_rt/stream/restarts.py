"""Why the pipeline's window restarted (``Pipeline.last_restart``, the ``restarts_*``
counters of ``PipelineStats``)."""

from __future__ import annotations

import enum

__all__ = ["RestartReason"]


class RestartReason(enum.Enum):
    """A window restart's cause; ``counter``: its ``PipelineStats`` field (None: counted
    only in ``restarts``)."""

    GAP = "gap"  # a gap longer than max_gap samples
    INVALID = "invalid"  # a run of more than max_gap invalid samples
    RESET = "reset"  # the device's counter went backwards, or a silence beyond its range
    INFO = "info"  # a DeviceInfo with BOOT or changed timing/scale; an unknown version
    LINK = "link"  # the link was restored
    BEHIND = "behind"  # samples skipped: the estimator fell behind (samples_behind)

    @property
    def counter(self) -> str | None:
        return None if self is RestartReason.BEHIND else f"restarts_{self.value}"
