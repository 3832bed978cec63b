"""Output framing: estimates → the Output frames' flags, accelerations and sequence numbers;
and the Health frame of the host's counters (``health_frame``).

One rule, ``frame_fields``, for the live frames (``OutputFraming.frames``) and the
replay's bulk columns (``OutputFraming.flags``, which tabulates it for the values that fit):

* flags — GAP_DEGRADED for a window with masked samples, else TRACKING; FAULT for a window
  completed under a sensor fault or a DeviceInfo δ0 mismatch (``Estimates.fault``);
  MODEL_MISMATCH for a window whose χ² is beyond the configured tail probability
  (``Estimates.mismatch``, a bool per estimate; estimates without that field — None or
  absent — never set it);
* acceleration in nm/s² as int64, rounded half to even (``np.rint``); a value that does not
  fit (NaN, ±inf, beyond int64) is sent clamped — NaN as 0, others at the int64 end of
  their sign — with FAULT, and counted;
* the sequence number advances by one per estimate (mod 2³²), whether or not the frames
  are built.
"""

from __future__ import annotations

import numpy as np

from firmware_protocol import Health, Output, OutputFlags

__all__ = ["OutputFraming", "frame_fields", "estimate_mismatch", "health_frame"]

_U32 = 0xFFFF_FFFF
_I64_MIN, _I64_MAX = -(2**63), 2**63 - 1
# the range a value is sent as is: -2**63 ≤ a ≤ 2**63 - 2048 (floats there are 1024 apart;
# 2**63 does not fit, and 2**63 - 1024 has always been clamped by the live frames)
_A_LO, _A_HI = float(_I64_MIN), 2.0**63 - 2048
_FAULT = int(OutputFlags.FAULT)
_TRACKING = int(OutputFlags.TRACKING)
_DEGRADED = int(OutputFlags.GAP_DEGRADED)
_MISMATCH = int(OutputFlags.MODEL_MISMATCH)


def frame_fields(a_nm: float, missing, fault, mismatch=False) -> tuple[int, int, bool]:
    """The rule, for one estimate: ``(acceleration sent in nm/s², flags, clamped?)`` of an
    acceleration ``a_nm`` (nm/s², float), its window's masked-sample count ``missing``,
    sensor-fault state ``fault`` and χ² verdict ``mismatch``."""
    fl = (
        (_DEGRADED if missing else _TRACKING)
        | (_FAULT if fault else 0)
        | (_MISMATCH if mismatch else 0)
    )
    if a_nm != a_nm:  # NaN: no value to clamp to
        return 0, fl | _FAULT, True
    if not _A_LO <= a_nm <= _A_HI:  # ±inf too
        return (_I64_MAX if a_nm > 0 else _I64_MIN), fl | _FAULT, True
    return round(a_nm), fl, False  # half to even, as np.rint


# the flags of a value that fits, by (missing > 0) + 2·fault + 4·mismatch: the rule's,
# tabulated
_FLAGS = np.array(
    [
        frame_fields(0.0, m, f, x)[1]
        for x in (False, True)
        for f in (False, True)
        for m in (False, True)
    ],
    dtype=np.int64,
)


def estimate_mismatch(r) -> np.ndarray | None:
    """The batch's ``mismatch`` verdicts as a bool array, or None where the estimates carry
    none (``r.mismatch`` absent or None: an estimator without the χ² test)."""
    m = getattr(r, "mismatch", None)
    if m is None:
        return None
    m = np.asarray(m, dtype=bool)
    if m.shape != (len(r),):
        raise ValueError(f"mismatch has shape {m.shape}, the batch {len(r)} estimates")
    return m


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
        mm = estimate_mismatch(r)
        mismatch = [False] * len(r) if mm is None else mm.tolist()
        for idx, acc, sig, amp, miss, fault, mis in zip(
            r.index.tolist(),
            r.acceleration.tolist(),
            r.sigma_acceleration.tolist(),
            r.amplitude.tolist(),
            r.missing.tolist(),
            r.fault.tolist(),
            mismatch,
            strict=True,
        ):
            a, fl, c = frame_fields(acc * 1e9, miss, fault, mis)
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
        mm = estimate_mismatch(r)
        # the table row as uint8 bits (bool views: no int64 temporaries)
        row = (r.missing > 0).view(np.uint8) | (np.asarray(r.fault, bool).view(np.uint8) << 1)
        if mm is not None:
            row |= mm.view(np.uint8) << 2
        fl = _FLAGS[row]
        clamped = 0
        big = float(np.max(np.abs(r.acceleration))) * 1e9 if n else 0.0
        if not big <= _A_HI:  # some value may not fit (or NaN)
            a = r.acceleration * 1e9
            odd = np.flatnonzero(~(np.abs(a) <= _A_HI))
            miss, fault = r.missing[odd].tolist(), r.fault[odd].tolist()
            mis = [False] * odd.size if mm is None else mm[odd].tolist()
            for k, i in enumerate(odd.tolist()):
                _, fl[i], c = frame_fields(float(a[i]), miss[k], fault[k], mis[k])
                clamped += c
        self.sequence = (self.sequence + n) & _U32
        return fl, clamped


def health_frame(state, link: dict | None, tracker, stats) -> Health:
    """The Health frame of the host's counters (SPEC §3.3), mod 2³²: ``link`` the decoder's
    ``{"frames_ok", "crc_failures", "resyncs"}``, ``tracker`` the index tracker's ``gaps``
    and ``samples_lost``, ``stats`` the pipeline's ``duplicates``, ``out_of_order``,
    ``resets`` and ``windows_mismatch`` (estimates flagged MODEL_MISMATCH; 0 for a
    pipeline without the χ² test, so a 1.1 host always sends the counter)."""
    link = link or {}

    def u32(v) -> int:
        return int(v) & _U32

    return Health(
        int(state),
        frames_ok=u32(link.get("frames_ok", 0)),
        crc_failures=u32(link.get("crc_failures", 0)),
        resyncs=u32(link.get("resyncs", 0)),
        gaps=u32(tracker.gaps),
        samples_lost=u32(tracker.samples_lost),
        duplicates=u32(stats.duplicates + stats.out_of_order),
        resets=u32(stats.resets),
        windows_mismatch=u32(getattr(stats, "windows_mismatch", 0)),
    )
