"""Synthetic captures for tests and the benchmark: the emulator's physics (exact damped
pendulum, noise, seeded) framed by the protocol and written by the runtime's own capture
writers (``SerialCapture``; ``CanCapture`` = python-can's writers by suffix)."""

from __future__ import annotations

import numpy as np

from firmware_protocol import CanEncoder, CanLayout, DeviceInfo, InfoFlags, SampleBlock

from ..drivers.capture import CanCapture, SerialCapture

__all__ = ["angles", "frames", "write_serial_capture", "write_can_capture", "can_messages"]


def angles(n: int, seed: int = 1, duration_hint: float | None = None, config=None):
    """``n`` angle counts from the emulator's physics (default instrument: 1 kHz, 5 Hz)."""
    from ..config import load_config
    from ..emulator import Physics, scenario_from_dict

    cfg = config or load_config(None)
    dt = cfg.instrument.delta0
    sc = scenario_from_dict(
        {"scenario": {"duration": duration_hint or n * dt + 1.0, "seed": seed}}, config=cfg
    )
    pb = Physics(sc, np.random.default_rng([seed, 0])).block(n)
    return np.round(pb.angle / cfg.instrument.angle_lsb).astype(np.int64), dt


def frames(
    counts: np.ndarray,
    delta0: float,
    per_frame: int,
    *,
    t0: float = 1.7e9,
    info_period: float = 1.0,
    status=None,
    index0: int = 0,
    mask: int = 0xFFFF_FFFF,
):
    """[(t, [frames])] one unit per sample frame (DeviceInfo with BOOT first, then every
    ``info_period`` s); ``status`` optionally per sample (frames end on a change)."""
    n = counts.size
    info = DeviceInfo(
        1, int(round(delta0 * 1e9)), 1_000_000, 1, InfoFlags.BOOT, index0 & 0xFFFF_FFFF
    )
    units = [(t0, [info])]
    next_info = t0 + info_period
    st = np.ones(n, np.int64) if status is None else np.asarray(status, np.int64)
    k = 0
    while k < n:
        m = min(per_frame, n - k)
        same = np.flatnonzero(st[k : k + m] != st[k])
        if same.size:
            m = int(same[0])
        t = t0 + (k + m) * delta0
        if t >= next_info:
            units.append(
                (
                    t,
                    [
                        DeviceInfo(
                            1, info.sample_interval_ns, 1_000_000, 1, 0, (index0 + k) & 0xFFFF_FFFF
                        )
                    ],
                )
            )
            next_info += info_period
        units.append(
            (t, [SampleBlock((index0 + k) & mask, tuple(counts[k : k + m].tolist()), int(st[k]))])
        )
        k += m
    return units


def write_serial_capture(path, units, *, split: int | None = None, garbage=()) -> None:
    """A capture of ``units`` as ``accel-rt run --capture`` writes it (one record per
    unit; ``split`` cuts each record's bytes in two at that offset; ``garbage`` (unit
    number, bytes) insert junk before a unit)."""
    from firmware_protocol import encode_serial

    cap = SerialCapture(path)
    junk = dict(garbage)
    for u, (t, fr) in enumerate(units):
        data = b"".join(encode_serial(f) for f in fr)
        if u in junk:
            data = junk[u] + data
        if split and len(data) > split:
            cap.put(t - 1e-5, data[:split])
            cap.put(t, data[split:])
        else:
            cap.put(t, data)
    cap.close()
    if cap.error:
        raise OSError(cap.error)


def can_messages(units, *, layout: CanLayout | None = None, fd: bool = False) -> list:
    """The CAN messages (can.Message, timestamped) of ``units`` in our protocol."""
    enc = CanEncoder(layout or CanLayout(), fd)
    msgs = []
    for t, fr in units:
        for f in fr:
            for m in enc.encode_messages(f):
                m.timestamp = t
                msgs.append(m)
    return msgs


def write_can_capture(
    path, units, *, layout: CanLayout | None = None, fd: bool = False, extra=()
) -> int:
    """A CAN capture (python-can writer by suffix, as ``accel-rt run --capture``);
    ``extra`` messages (can.Message) are written in timestamp order among ours."""
    msgs = can_messages(units, layout=layout, fd=fd)
    if extra:
        msgs = sorted([*msgs, *extra], key=lambda m: m.timestamp)
    cap = CanCapture(path)
    for a in range(0, len(msgs), 4096):
        cap.put(msgs[a].timestamp, msgs[a : a + 4096])
    cap.close()
    if cap.error:
        raise OSError(cap.error)
    return len(msgs)
