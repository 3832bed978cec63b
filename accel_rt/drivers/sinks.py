"""Publishers and human sinks: output/health frames on serial or CAN, CSV, JSON lines,
and a live status line.

Every sink has ``publish(frames, estimates, t_host)``, ``health(frame, info)`` and
``close()``; failures of a bus publisher are counted, never raised into the pipeline.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np

from firmware_protocol import HealthState, encode_serial

from .serial_source import LinkError

__all__ = ["SerialPublisher", "CanPublisher", "CsvSink", "JsonLinesSink", "StatusLine",
           "format_status"]


class _Sink:
    errors = 0
    frames = 0

    def publish(self, frames, est, t_host) -> None:  # pragma: no cover - interface
        pass

    def health(self, frame, info) -> None:
        pass

    def close(self) -> None:
        pass


class SerialPublisher(_Sink):
    """Output and Health frames as serial frames on a port (``write(bytes)`` object:
    a SerialSource to answer on the same port, or a pyserial port of its own)."""

    def __init__(self, port, owns: bool = False) -> None:
        self.port = port
        self.owns = owns
        self.errors = 0
        self.frames = 0

    def _write(self, data: bytes) -> None:
        try:
            self.port.write(data)
        except (LinkError, OSError, Exception):  # noqa: BLE001 - count, keep running
            self.errors += 1

    def publish(self, frames, est, t_host) -> None:
        if frames:
            self._write(b"".join(encode_serial(f) for f in frames))
            self.frames += len(frames)

    def health(self, frame, info) -> None:
        self._write(encode_serial(frame))

    def close(self) -> None:
        if self.owns:
            try:
                self.port.close()
            except Exception:  # noqa: BLE001
                pass


class CanPublisher(_Sink):
    """Output and Health frames as CAN messages (``send_frame(frame)`` object: a
    CanSource to answer on the same bus, or ``CanBusWriter`` for another bus)."""

    def __init__(self, sender) -> None:
        self.sender = sender
        self.errors = 0
        self.frames = 0

    def publish(self, frames, est, t_host) -> None:
        for f in frames:
            try:
                self.sender.send_frame(f)
                self.frames += 1
            except Exception:  # noqa: BLE001
                self.errors += 1

    def health(self, frame, info) -> None:
        try:
            self.sender.send_frame(frame)
        except Exception:  # noqa: BLE001
            self.errors += 1


class CsvSink(_Sink):
    """One row per estimate."""

    COLUMNS = ("sample_index", "host_time", "acceleration", "sigma", "amplitude",
               "alpha_h", "delta_alpha_h", "missing", "flags")

    def __init__(self, path) -> None:
        try:
            self.f = open(path, "w", encoding="utf-8", buffering=1 << 16)  # noqa: SIM115
        except OSError as exc:
            raise ValueError(f"cannot write {path}: {exc.strerror}") from None
        self.f.write(",".join(self.COLUMNS) + "\n")
        self.frames = 0

    def publish(self, frames, est, t_host) -> None:
        n = len(est)
        if not n:
            return
        rows = [
            f"{i},{t_host:.6f},{a:.12g},{s:.6g},{amp:.9g},{ah:.12g},{d:.6g},{m},{f.flags}"
            for i, a, s, amp, ah, d, m, f in zip(
                est.index.tolist(), est.acceleration.tolist(),
                est.sigma_acceleration.tolist(), est.amplitude.tolist(),
                est.alpha_h.tolist(), est.delta_alpha_h.tolist(), est.missing.tolist(),
                frames, strict=True)
        ]
        self.f.write("\n".join(rows) + "\n")
        self.frames += n

    def close(self) -> None:
        self.f.close()


class JsonLinesSink(_Sink):
    """One JSON object per estimate ({"type": "output", ...}) and per health report."""

    def __init__(self, path) -> None:
        try:
            self.f = open(path, "w", encoding="utf-8", buffering=1 << 16)  # noqa: SIM115
        except OSError as exc:
            raise ValueError(f"cannot write {path}: {exc.strerror}") from None
        self.frames = 0

    def publish(self, frames, est, t_host) -> None:
        for k, fr in enumerate(frames):
            self.f.write(json.dumps({
                "type": "output", "sample_index": int(est.index[k]), "host_time": t_host,
                "acceleration": float(est.acceleration[k]),
                "sigma": float(est.sigma_acceleration[k]),
                "amplitude": float(est.amplitude[k]), "missing": int(est.missing[k]),
                "flags": fr.flags, "sequence": fr.sequence}) + "\n")
        self.frames += len(frames)

    def health(self, frame, info) -> None:
        rec = {"type": "health", "state": HealthState(frame.state).name}
        rec.update({k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in info.items()})
        self.f.write(json.dumps(rec) + "\n")

    def close(self) -> None:
        self.f.close()


def format_status(state, info: dict, last_acc: float | None) -> str:
    acc = "—" if last_acc is None or not np.isfinite(last_acc) else f"{last_acc:.6f} m/s²"
    rate = info.get("rate_hz")
    jit = info.get("jitter_rms_s")
    rate_s = "—" if rate is None or not math.isfinite(rate) else f"{rate:.0f} Hz"
    jit_s = "—" if jit is None or not math.isfinite(jit) else f"{jit * 1e6:.0f} µs"
    return (f"{HealthState(state).name:<10} a={acc}  in={rate_s} jitter={jit_s}  "
            f"gaps={info.get('gaps', 0)} lost={info.get('samples_lost', 0)} "
            f"dup={info.get('duplicates', 0)} crc={info.get('crc_failures', 0)} "
            f"restarts={info.get('restarts', 0)} out={info.get('outputs', 0)}")


class StatusLine(_Sink):
    """A live one-line status on a TTY (rewritten in place), at most ``rate`` Hz."""

    def __init__(self, stream=None, force: bool = False) -> None:
        self.stream = stream or sys.stderr
        self.enabled = force or self.stream.isatty()
        self.last_acc = None
        self.width = 0

    def publish(self, frames, est, t_host) -> None:
        if len(est):
            self.last_acc = float(est.acceleration[-1])

    def health(self, frame, info) -> None:
        if not self.enabled:
            return
        line = format_status(frame.state, info, self.last_acc)
        pad = max(0, self.width - len(line))
        self.width = len(line)
        self.stream.write("\r" + line + " " * pad)
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.width:
            self.stream.write("\n")
            self.stream.flush()
