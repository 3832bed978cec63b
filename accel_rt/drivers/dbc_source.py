"""Third-party sensors: the angle (and optionally a counter) from any DBC-described frame.

``DbcSource(bus_factory, dbc_path, message, angle_signal, counter_signal=None)`` decodes
the message with cantools, converts the angle signal's physical value to radians from
its unit (rad, mrad, µrad/urad, nrad, deg, arcmin, arcsec; a unit-less signal is taken
as radians unless ``unit`` overrides it) and yields ``accel_rt.stream.Samples``. With a
counter signal, its value is the sample index (its bit length sets the index width);
without, samples are numbered as they arrive.
"""

from __future__ import annotations

import math

import cantools
import numpy as np

from ..stream import Samples
from .can_source import CanSource

__all__ = ["DbcSource", "UNIT_TO_RAD"]

UNIT_TO_RAD = {
    "rad": 1.0, "mrad": 1e-3, "urad": 1e-6, "µrad": 1e-6, "μrad": 1e-6, "nrad": 1e-9,
    "deg": math.pi / 180, "°": math.pi / 180, "degree": math.pi / 180,
    "degrees": math.pi / 180, "mdeg": math.pi / 180e3, "arcmin": math.pi / 10800,
    "arcsec": math.pi / 648000, "": 1.0,
}  # fmt: skip


class DbcSource(CanSource):
    kind = "dbc"

    def __init__(self, bus_factory, dbc_path: str, message: str, angle_signal: str,
                 counter_signal: str | None = None, unit: str | None = None,
                 **kwargs) -> None:
        try:
            self.db = cantools.database.load_file(dbc_path)
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise ValueError(f"{dbc_path}: cannot read the DBC file ({exc})") from None
        try:
            self.message = (self.db.get_message_by_name(message) if not message.isdigit()
                            and not message.lower().startswith("0x")
                            else self.db.get_message_by_frame_id(int(message, 0)))
        except KeyError:
            raise ValueError(f"{dbc_path}: no message {message!r}") from None
        names = {s.name: s for s in self.message.signals}
        if angle_signal not in names:
            raise ValueError(f"{self.message.name}: no signal {angle_signal!r} (signals: "
                             f"{', '.join(names)})")
        sig = names[angle_signal]
        u = (unit if unit is not None else (sig.unit or "")).strip()
        if u not in UNIT_TO_RAD:
            raise ValueError(f"{self.message.name}.{angle_signal}: unit {u!r} is not an "
                             f"angle unit ({', '.join(k for k in UNIT_TO_RAD if k)})")
        self.scale = UNIT_TO_RAD[u]
        self.angle_signal = angle_signal
        self.counter_signal = counter_signal
        if counter_signal is not None:
            if counter_signal not in names:
                raise ValueError(f"{self.message.name}: no counter signal {counter_signal!r}")
            self.index_bits = max(16, names[counter_signal].length)
            self._counter_bits = names[counter_signal].length
        else:
            self.index_bits = 32
            self._counter_bits = 0
        filt = [{"can_id": self.message.frame_id,
                 "can_mask": 0x1FFFFFFF if self.message.is_extended_frame else 0x7FF,
                 "extended": self.message.is_extended_frame}]
        super().__init__(bus_factory, filters=filt, **kwargs)
        self.frames_ok = 0
        self.decode_failures = 0
        self.foreign = 0
        self._unwrap_hi = 0
        self._last_counter = None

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
            angle = float(values[self.angle_signal]) * self.scale
            idx = None
            if self.counter_signal is not None:
                idx = self._index(int(values[self.counter_signal]))
            out.append(Samples(idx, np.array([angle]), math.isfinite(angle)))
        return out

    def _index(self, counter: int) -> int:
        # widen a short (e.g. 8-bit) counter to the 16-bit index the tracker expects
        bits = self._counter_bits
        if bits >= 16:
            return counter
        if self._last_counter is not None and counter < self._last_counter:
            self._unwrap_hi = (self._unwrap_hi + (1 << bits)) & 0xFFFF
        self._last_counter = counter
        return (self._unwrap_hi + counter) & 0xFFFF

    def link_stats(self) -> dict:
        return {"frames_ok": self.frames_ok, "crc_failures": self.decode_failures,
                "resyncs": 0}

    def decoder_stats(self) -> dict:
        return {"frames_ok": self.frames_ok, "decode_failures": self.decode_failures,
                "foreign_ids": self.foreign, "receive_errors": self.receive_errors}
