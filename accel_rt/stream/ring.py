"""Preallocated sample ring buffer with contiguous windowed reads.

Storage is a *mirror* buffer: every sample is written twice, at ``p`` and ``p + C``
(``C`` the capacity), so the newest ``L ≤ C`` samples are always one contiguous slice
``[h + C − L, h + C)`` of the double-length array (``h`` the write position). Reads are
numpy views, writes are at most four slice assignments per array, whatever the block
size; nothing is allocated after construction.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RingBuffer"]


class RingBuffer:
    """Samples (float64), validity flags (bool) and unwrapped indices (int64).

    ``write(values, valid, first_index)`` appends a block of consecutive samples;
    ``tail(n)`` returns views (values, valid, indices) of the newest ``n`` samples in
    order, oldest first; ``span(a, b)`` the values of samples a … b−1 counted from the
    last clear (a view). ``count`` is the number of samples written since the last
    ``clear()`` (not capped by the capacity). A ring is the
    :class:`~accel_rt.estimation.evaluate.SampleStore` the streaming evaluator reads.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity = {capacity}: must be ≥ 1")
        self.capacity = int(capacity)
        c2 = 2 * self.capacity
        self._x = np.zeros(c2)
        self._ok = np.zeros(c2, dtype=bool)
        self._idx = np.zeros(c2, dtype=np.int64)
        self._head = 0
        self.count = 0

    def clear(self) -> None:
        """Forget the contents (no reallocation)."""
        self._head = 0
        self.count = 0

    def __len__(self) -> int:
        return min(self.count, self.capacity)

    def write(self, values, valid, first_index: int) -> None:
        """Append consecutive samples ``first_index, first_index + 1, …``.

        ``valid`` is a bool array (or a scalar) marking samples present; an invalid
        sample's value is stored as 0 (estimators must not read it).
        """
        values = np.asarray(values, dtype=float)
        m = values.shape[0]
        if m == 0:
            return
        C = self.capacity
        if m == 1:  # the 1 kHz single-sample case: scalar stores only
            h = self._head
            ok = bool(valid) if np.ndim(valid) == 0 else bool(valid[0])
            v = float(values[0]) if ok else 0.0
            self._x[h] = self._x[h + C] = v
            self._ok[h] = self._ok[h + C] = ok
            self._idx[h] = self._idx[h + C] = first_index
            self._head = (h + 1) % C
            self.count += 1
            return
        if isinstance(valid, bool | np.bool_):
            valid = np.full(m, bool(valid))
        else:
            valid = np.broadcast_to(np.asarray(valid, dtype=bool), (m,))
        if m > C:  # only the newest C samples can be kept
            skip = m - C
            self._head = (self._head + skip) % C
            self.count += skip
            first_index += skip
            values, valid, m = values[skip:], valid[skip:], C
        h = self._head
        idx = np.arange(first_index, first_index + m, dtype=np.int64)
        n1 = min(m, C - h)  # up to the wrap point
        for arr, src in ((self._x, values), (self._ok, valid), (self._idx, idx)):
            arr[h : h + n1] = src[:n1]
            arr[h + C : h + C + n1] = src[:n1]
            if n1 < m:
                arr[: m - n1] = src[n1:]
                arr[C : C + m - n1] = src[n1:]
        if not valid.all():
            bad = h + np.flatnonzero(~valid)
            bad %= C
            self._x[bad] = 0.0
            self._x[bad + C] = 0.0
        self._head = (h + m) % C
        self.count += m

    def write_one(self, value: float, index: int) -> None:
        """Append one valid sample (scalar stores only)."""
        h = self._head
        C = self.capacity
        self._x[h] = self._x[h + C] = value
        self._ok[h] = self._ok[h + C] = True
        self._idx[h] = self._idx[h + C] = index
        self._head = (h + 1) % C
        self.count += 1

    def tail_values(self, n: int):
        """View of the newest ``n`` ≤ len values (no checks: the hot path)."""
        end = self._head + self.capacity
        return self._x[end - n : end]

    def span(self, a: int, b: int) -> np.ndarray:
        """View of the values of samples a … b−1 (counted from the last clear); they must
        still be held: count − capacity ≤ a ≤ b ≤ count."""
        count = self.count
        if not count - self.capacity <= a <= b <= count:
            raise ValueError(
                f"span({a}, {b}): the buffer holds samples {max(0, count - self.capacity)}"
                f" … {count - 1}"
            )
        end = self._head + self.capacity - (count - b)
        return self._x[end - (b - a) : end]

    def tail(self, n: int):
        """Views of the newest ``n`` samples: (values, valid, indices), oldest first."""
        if not 0 <= n <= len(self):
            raise ValueError(f"tail({n}): the buffer holds {len(self)} samples")
        end = self._head + self.capacity
        s = slice(end - n, end)
        return self._x[s], self._ok[s], self._idx[s]
