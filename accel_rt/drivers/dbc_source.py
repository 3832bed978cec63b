"""Third-party sensors: the angle (and optionally a counter) from any DBC-described frame.

``DbcSource(bus_factory, dbc_path, message, angle_signal, counter_signal=None)`` decodes
the message with cantools, converts the angle signal's physical value to radians from
its unit (rad, mrad, µrad/urad, nrad, deg, arcmin, arcsec; a unit-less signal is taken
as radians unless ``unit`` overrides it) and yields ``accel_rt.stream.Samples``. With a
counter signal, its value is the sample index (its bit length sets the index width);
without, samples are numbered as they arrive.

Range checks: an angle that is not finite, lies outside the signal's DBC range
``[minimum|maximum]`` (when the DBC gives one: not both 0), or exceeds ``max_abs_angle``
radians in magnitude (default 0.5 rad ≈ 28.6°, far past any pendulous sensing element's
swing; None: no limit) is an invalid sample: it keeps its place (its index) but goes to
the pipeline marked invalid (value 0), so it is masked like any invalid sample, never
estimated; ``decoder_stats()["out_of_range"]`` counts them. Counters: a message whose
counter equals the previous one (a stale message sent again) is a duplicate, and so is one
a little behind the latest (less than half the counter's range: an old message late or
repeated) — dropped and counted in ``decoder_stats()["duplicates"]``, never numbered as
the next wrap-around of a short counter. Two such messages in a row whose counters follow
each other are a sensor restart: numbering goes on from them (a gap, as before).
"""

from __future__ import annotations

import math

import numpy as np

from ..stream import Samples
from .can_source import CanSource

__all__ = ["DbcSource", "UNIT_TO_RAD", "DEFAULT_MAX_ABS_ANGLE"]

#: |angle| beyond this (rad) is not a pendulous sensing element's: an invalid sample.
DEFAULT_MAX_ABS_ANGLE = 0.5

UNIT_TO_RAD = {
    "rad": 1.0, "mrad": 1e-3, "urad": 1e-6, "µrad": 1e-6, "μrad": 1e-6, "nrad": 1e-9,
    "deg": math.pi / 180, "°": math.pi / 180, "degree": math.pi / 180,
    "degrees": math.pi / 180, "mdeg": math.pi / 180e3, "arcmin": math.pi / 10800,
    "arcsec": math.pi / 648000, "": 1.0,
}  # fmt: skip


class DbcSource(CanSource):
    kind = "dbc"

    def __init__(
        self,
        bus_factory,
        dbc_path: str,
        message: str,
        angle_signal: str,
        counter_signal: str | None = None,
        unit: str | None = None,
        max_abs_angle: float | None = DEFAULT_MAX_ABS_ANGLE,
        **kwargs,
    ) -> None:
        import cantools  # here: ~9 MB of RSS that a run without --dbc never needs

        try:
            self.db = cantools.database.load_file(dbc_path)
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise ValueError(f"{dbc_path}: cannot read the DBC file ({exc})") from None
        try:
            self.message = (
                self.db.get_message_by_name(message)
                if not message.isdigit() and not message.lower().startswith("0x")
                else self.db.get_message_by_frame_id(int(message, 0))
            )
        except KeyError:
            raise ValueError(f"{dbc_path}: no message {message!r}") from None
        names = {s.name: s for s in self.message.signals}
        if angle_signal not in names:
            raise ValueError(
                f"{self.message.name}: no signal {angle_signal!r} (signals: {', '.join(names)})"
            )
        sig = names[angle_signal]
        u = (unit if unit is not None else (sig.unit or "")).strip()
        if u not in UNIT_TO_RAD:
            raise ValueError(
                f"{self.message.name}.{angle_signal}: unit {u!r} is not an "
                f"angle unit ({', '.join(k for k in UNIT_TO_RAD if k)})"
            )
        self.scale = UNIT_TO_RAD[u]
        self.angle_signal = angle_signal
        if max_abs_angle is not None and not (max_abs_angle > 0):  # NaN too
            raise ValueError(f"max_abs_angle = {max_abs_angle}: must be > 0 rad (None: no limit)")
        self.max_abs_angle = math.inf if max_abs_angle is None else float(max_abs_angle)
        # the DBC range [minimum|maximum] in the signal's own unit ([0|0]: none given)
        lo, hi = sig.minimum, sig.maximum
        if lo is not None and hi is not None and lo == hi:
            lo = hi = None
        span = (
            abs(hi - lo)
            if lo is not None and hi is not None
            else abs(lo if lo is not None else hi or 0.0)
        )
        tol = 1e-9 * max(span, 1.0)  # decoding rounds: an end value itself is in range
        self.range_min = -math.inf if lo is None else float(lo) - tol
        self.range_max = math.inf if hi is None else float(hi) + tol
        self.counter_signal = counter_signal
        if counter_signal is not None:
            if counter_signal not in names:
                raise ValueError(f"{self.message.name}: no counter signal {counter_signal!r}")
            self.index_bits = max(16, names[counter_signal].length)
            self._counter_bits = names[counter_signal].length
        else:
            self.index_bits = 32
            self._counter_bits = 0
        filt = [
            {
                "can_id": self.message.frame_id,
                "can_mask": 0x1FFFFFFF if self.message.is_extended_frame else 0x7FF,
                "extended": self.message.is_extended_frame,
            }
        ]
        super().__init__(bus_factory, filters=filt, **kwargs)
        self.frames_ok = 0
        self.decode_failures = 0
        self.foreign = 0
        self.out_of_range = 0  # angles masked: non-finite, outside the DBC range or limit
        self.duplicates = 0  # messages dropped: counter repeated or behind the latest
        self.counter_restarts = 0  # two consecutive counters behind: the sensor restarted
        self._index_u = 0  # unwrapped index of the latest accepted counter
        self._last_counter = None
        self._behind = None  # counter of the latest message dropped as behind

    def decode(self, messages) -> list:
        out = []
        fid = self.message.frame_id
        for m in messages:
            if m.arbitration_id != fid or m.is_error_frame or m.is_remote_frame:
                self.foreign += 1
                continue
            try:
                values = self.message.decode(bytes(m.data), decode_choices=False)
            except Exception:  # noqa: BLE001 - cantools raises several types
                self.decode_failures += 1
                continue
            self.frames_ok += 1
            idx = None
            if self.counter_signal is not None:
                idx = self._index(int(values[self.counter_signal]))
                if idx is None:  # a duplicate: the sample was already given
                    self.duplicates += 1
                    continue
            raw = float(values[self.angle_signal])
            angle = raw * self.scale
            if self.range_min <= raw <= self.range_max and abs(angle) <= self.max_abs_angle:
                out.append(Samples(idx, np.array([angle]), True))
            else:  # NaN fails every comparison: masked too
                self.out_of_range += 1
                out.append(Samples(idx, np.zeros(1), False))
        return out

    def _index(self, counter: int) -> int | None:
        """The wire index of a counter value, or None for a duplicate.

        A short (e.g. 8-bit) counter is widened to the 16-bit index the tracker expects:
        a step forward of less than half the counter's range is new samples (a gap when
        more than 1), a step of 0 or backwards is a stale message (dropped), unless two
        consecutive messages are behind and follow each other (the sensor restarted)."""
        bits = self._counter_bits
        mod = 1 << bits
        last = self._last_counter
        if last is None:
            step = 0 if bits >= 16 else counter
        else:
            step = (counter - last) % mod
            if step == 0:
                self._behind = None
                return None
            if step >= mod // 2 and bits < 16:  # behind the latest
                restart = self._behind is not None and counter == (self._behind + 1) % mod
                self._behind = counter
                if not restart:
                    return None
                self.counter_restarts += 1
        self._behind = None
        self._last_counter = counter
        if bits >= 16:
            return counter  # the pipeline tracks wide counters itself (duplicate window)
        self._index_u += step
        return self._index_u & 0xFFFF

    def link_stats(self) -> dict:
        return {"frames_ok": self.frames_ok, "crc_failures": self.decode_failures, "resyncs": 0}

    def decoder_stats(self) -> dict:
        return {
            "frames_ok": self.frames_ok,
            "decode_failures": self.decode_failures,
            "foreign_ids": self.foreign,
            "receive_errors": self.receive_errors,
            "out_of_range": self.out_of_range,
            "duplicates": self.duplicates,
            "counter_restarts": self.counter_restarts,
        }
