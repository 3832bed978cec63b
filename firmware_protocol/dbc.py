"""The DBC database, built from ``CAN_MESSAGES`` with cantools' own objects.

``build_database(layout)`` makes a ``cantools.database.can.Database`` (Message and Signal
objects, each enum or flag signal with its value table as ``choices``, so the DBC's
``VAL_`` lines come from cantools); ``build_dbc(layout)`` is its DBC text (the committed
accel_rt.dbc, with ``\\n`` line ends). Regenerate with ``python tools/gen_protocol_vectors.py``;
a test checks the committed file is current. The database attribute ``BusType = "CAN FD"``
makes cantools write ``VFrameFormat`` (StandardCAN_FD / ExtendedCAN_FD for the FD message)
and ``CANFD_BRS``, which is what cantools, CANalyzer and SavvyCAN read to pick the frame
format.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any

from .can_codec import CAN_MESSAGES, DEFAULT_LAYOUT, CanLayout, CanSignal
from .frames import PROTOCOL_MAJOR, PROTOCOL_MINOR

__all__ = ["DBC_PATH", "build_database", "build_dbc"]

DBC_PATH = Path(__file__).with_name("accel_rt.dbc")
_NODES = ("SENSOR", "HOST")
_COMMENT = "accel-rt wire protocol; generated from firmware_protocol, do not edit."


def _limits(sig: CanSignal) -> tuple[float | None, float | None]:
    """Physical range of a signal (None for floats: unbounded)."""
    if sig.is_float:
        return None, None
    if sig.signed:
        lo, hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        lo, hi = 0, sig.mask
    if sig.scale == 1:
        return lo, hi
    # the shortest decimal of the scaled end (1e-9 · 2**31 → 2.147483648, not ...6480001)
    return float(f"{lo * sig.scale:.15g}"), float(f"{hi * sig.scale:.15g}")


def build_database(layout: CanLayout = DEFAULT_LAYOUT) -> Any:
    """The protocol as a cantools Database for ``layout`` (base id, standard or extended)."""
    from cantools.database.can import Bus, Database, Message, Node, Signal
    from cantools.database.can.formats.dbc import DbcSpecifics
    from cantools.database.can.formats.dbc.dbc_attribute import DbcAttribute
    from cantools.database.can.formats.dbc.dbc_attribute_definition import (
        DbcAttributeDefinition,
    )
    from cantools.database.conversion import BaseConversion

    messages = []
    for spec in CAN_MESSAGES:
        receiver = "HOST" if spec.sender == "SENSOR" else "SENSOR"
        signals = []
        for sig in spec.signals:
            lo, hi = _limits(sig)
            choices = OrderedDict(sig.choices) if sig.choices else None
            conversion = BaseConversion.factory(sig.scale, 0, choices, sig.is_float)
            signals.append(
                Signal(
                    sig.name, sig.start, sig.length, "little_endian", sig.signed,
                    conversion=conversion, minimum=lo, maximum=hi, unit=sig.unit or None,
                    comment=sig.comment or None, receivers=[receiver],
                )
            )  # fmt: skip
        messages.append(
            Message(
                layout.arbitration_id(spec), spec.name, spec.length, signals,
                comment=spec.comment or None, senders=[spec.sender],
                is_extended_frame=layout.extended_id, is_fd=spec.is_fd,
            )
        )  # fmt: skip
    bus_type = DbcAttributeDefinition("BusType", default_value="CAN FD", type_name="STRING")
    dbc = DbcSpecifics(
        attributes=OrderedDict(BusType=DbcAttribute("CAN FD", bus_type)),
        attribute_definitions=OrderedDict(BusType=bus_type),
    )
    return Database(
        messages,
        nodes=[Node(n, None) for n in _NODES],
        buses=[Bus("accel_rt", comment=_COMMENT)],
        version=f"accel-rt protocol {PROTOCOL_MAJOR}.{PROTOCOL_MINOR}",
        dbc_specifics=dbc,
    )


def build_dbc(layout: CanLayout = DEFAULT_LAYOUT) -> str:
    """The DBC text for ``layout`` (cantools' writer; ``\\n`` line ends)."""
    return build_database(layout).as_dbc_string().replace("\r\n", "\n")
