"""Sample index unwrapping: gaps, duplicates and wrap-around at 16 and 32 bits."""

import pytest

from firmware_protocol import SampleIndexTracker


@pytest.mark.parametrize("bits", [16, 32])
def test_wraparound_is_contiguous(bits):
    tracker = SampleIndexTracker(bits)
    mod = 1 << bits
    index = mod - 30
    for _ in range(10):
        update = tracker.update(index % mod, 14)
        assert update.gap == 0 and not update.duplicate
        index += 14
    assert tracker.next_index == mod - 30 + 140 and tracker.gaps == 0


def test_gap_duplicate_overlap_and_reset():
    t = SampleIndexTracker(16)
    t.update(65530, 4)  # next 65534
    assert t.update(10, 4).gap == 12  # 65534 -> 65546 (=10 mod 2^16): 12 lost
    assert t.samples_lost == 12 and t.gaps == 1
    dup = t.update(10, 4)
    assert dup.duplicate and t.duplicates == 1
    overlap = t.update(12, 4)  # 2 old, 2 new
    assert not overlap.duplicate and overlap.new_samples == 2 and t.next_index == 65552
    t.reset()
    assert t.resets == 1 and t.update(0, 1).first_index == 0


def test_largest_measurable_gap():
    t = SampleIndexTracker(16)
    t.update(0, 1)
    assert t.update(1 + 32767, 1).gap == 32767
    with pytest.raises(ValueError):
        SampleIndexTracker(8)
