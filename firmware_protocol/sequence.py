"""Sample index unwrapping and gap/duplicate detection (the host side of the counters).

Serial frames carry the full 32-bit sample index, CAN frames its low 16 bits. Both wrap
modulo 2**bits. A receiver compares each block's index with the index it expects next
(previous first index + previous count), modulo 2**bits:

* difference 0: contiguous;
* 0 < d < 2**(bits-1): ``d`` samples were lost (a gap);
* otherwise the block starts ``2**bits - d`` samples in the past: a duplicate (or an
  overlap, whose new tail is kept).

So a gap is measured exactly as long as it is shorter than 2**(bits-1) samples (3.3 s at
10 kHz on CAN, 2.5 days on serial). The tracker has no duplicate window: the host adds
one (W, SPEC.md §5) and calls ``reset`` when the device restarted — a DeviceInfo with
BOOT or new δ0/LSB, a block or a DeviceInfo next index more than W samples in the past,
or a silence longer than 0.9 * 2**(bits-1) * δ0. The first block after construction or
``reset`` sets the expected index.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["IndexUpdate", "SampleIndexTracker"]


class IndexUpdate(NamedTuple):
    """Result of ``SampleIndexTracker.update``.

    ``first_index`` is the block's unwrapped index (monotonic, unbounded);
    ``gap`` the number of samples lost just before it; ``duplicate`` True when the whole
    block was already received; ``new_samples`` how many of its samples are new (the tail).
    """

    first_index: int
    gap: int
    duplicate: bool
    new_samples: int


class SampleIndexTracker:
    """Unwraps ``bits``-wide sample indices and counts gaps, lost samples, duplicates."""

    def __init__(self, bits: int = 32) -> None:
        if bits < 16:
            raise ValueError("sample index needs at least 16 bits")
        self.bits = bits
        self._modulus = 1 << bits
        self._half = 1 << (bits - 1)
        self.gaps = 0
        self.samples_lost = 0
        self.duplicates = 0
        self.resets = 0
        self._next: int | None = None

    @property
    def next_index(self) -> int | None:
        """Unwrapped index expected next, None before the first block."""
        return self._next

    def reset(self, *, count: bool = True) -> None:
        """Forget the position (device reboot, long silence); counts a reset if asked."""
        if count and self._next is not None:
            self.resets += 1
        self._next = None

    def update(self, wire_index: int, count: int) -> IndexUpdate:
        """Account for a block of ``count`` samples whose first index on the wire is
        ``wire_index`` (already reduced modulo 2**bits)."""
        expected = self._next
        if expected is None:
            self._next = wire_index + count
            return IndexUpdate(wire_index, 0, False, count)
        delta = (wire_index - expected) % self._modulus
        if delta < self._half:
            if delta:
                self.gaps += 1
                self.samples_lost += delta
            first = expected + delta
            self._next = first + count
            return IndexUpdate(first, delta, False, count)
        back = self._modulus - delta
        first = expected - back
        if back >= count:
            self.duplicates += 1
            return IndexUpdate(first, 0, True, 0)
        self._next = first + count
        return IndexUpdate(first, 0, False, count - back)
