"""Output framing: estimates → the Output frames' flags, accelerations and sequence numbers.

One rule, ``frame_fields``, for the live frames (``OutputFraming.frames``) and the
replay's bulk columns (``OutputFraming.flags``, which tabulates it for the values that fit):

* flags — GAP_DEGRADED for a window with masked samples, else TRACKING; FAULT for a window
  completed under a sensor fault or a DeviceInfo δ0 mismatch (``Estimates.fault``);
* acceleration in nm/s² as int64, rounded half to even (``np.rint``); a value that does not
  fit (NaN, ±inf, beyond int64) is sent clamped — NaN as 0, others at the int64 end of
  their sign — with FAULT, and counted;
* the sequence number advances by one per estimate (mod 2³²), whether or not the frames
  are built.
"""

from __future__ import annotations

import numpy as np

from firmware_protocol import Output, OutputFlags

__all__ = ["OutputFraming", "frame_fields"]

_U32 = 0xFFFF_FFFF
_I64_MIN, _I64_MAX = -(2**63), 2**63 - 1
# the range a value is sent as is: -2**63 ≤ a ≤ 2**63 - 2048 (floats there are 1024 apart;
# 2**63 does not fit, and 2**63 - 1024 has always been clamped by the live frames)
_A_LO, _A_HI = float(_I64_MIN), 2.0**63 - 2048
_FAULT = int(OutputFlags.FAULT)
_TRACKING = int(OutputFlags.TRACKING)
_DEGRADED = int(OutputFlags.GAP_DEGRADED)


def frame_fields(a_nm: float, missing, fault) -> tuple[int, int, bool]:
    """The rule, for one estimate: ``(acceleration sent in nm/s², flags, clamped?)`` of an
    acceleration ``a_nm`` (nm/s², float), its window's masked-sample count ``missing``
    and sensor-fault state ``fault``."""
    fl = (_DEGRADED if missing else _TRACKING) | (_FAULT if fault else 0)
    if a_nm != a_nm:  # NaN: no value to clamp to
        return 0, fl | _FAULT, True
    if not _A_LO <= a_nm <= _A_HI:  # ±inf too
        return (_I64_MAX if a_nm > 0 else _I64_MIN), fl | _FAULT, True
    return round(a_nm), fl, False  # half to even, as np.rint


# the flags of a value that fits, by (missing > 0) + 2·fault: the rule's, tabulated
_FLAGS = np.array(
    [frame_fields(0.0, m, f)[1] for f in (False, True) for m in (False, True)], dtype=np.int64
)


class OutputFraming:
    """The Output frames of successive batches of estimates (``sequence``: the next
    frame's sequence number)."""

    def __init__(self) -> None:
        self.sequence = 0

    def frames(self, r) -> tuple[list[Output], int]:
        """The Output frames of a batch (``frame_fields`` per estimate: a Python loop,
        which the frames need anyway), and how many values had to be clamped."""
        frames = []
        clamped = 0
        seq = self.sequence
        for idx, acc, sig, amp, miss, fault in zip(
            r.index.tolist(),
            r.acceleration.tolist(),
            r.sigma_acceleration.tolist(),
            r.amplitude.tolist(),
            r.missing.tolist(),
            r.fault.tolist(),
            strict=True,
        ):
            a, fl, c = frame_fields(acc * 1e9, miss, fault)
            clamped += c
            frames.append(Output(seq, idx & _U32, a, sig, amp, fl))
            seq = (seq + 1) & _U32
        self.sequence = seq
        return frames, clamped

    def flags(self, r) -> tuple[np.ndarray, int]:
        """Per estimate, the frame's flags (int64) as ``frames`` sets them, vectorized, and
        how many values are clamped; the sequence number advances as if the frames were
        sent. Values that fit take the rule's table; the others (rare: non-finite or
        beyond int64) go through ``frame_fields`` one by one."""
        n = len(r)
        fl = _FLAGS[(r.missing > 0) + 2 * r.fault]
        clamped = 0
        big = float(np.max(np.abs(r.acceleration))) * 1e9 if n else 0.0
        if not big <= _A_HI:  # some value may not fit (or NaN)
            a = r.acceleration * 1e9
            odd = np.flatnonzero(~(np.abs(a) <= _A_HI))
            miss, fault = r.missing[odd].tolist(), r.fault[odd].tolist()
            for k, i in enumerate(odd.tolist()):
                _, fl[i], c = frame_fields(float(a[i]), miss[k], fault[k])
                clamped += c
        self.sequence = (self.sequence + n) & _U32
        return fl, clamped
