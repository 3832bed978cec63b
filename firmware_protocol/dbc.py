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

from .can_codec import (
    CAN_MESSAGES,
    DEFAULT_LAYOUT,
    DEFAULT_VECTOR_LAYOUT,
    VECTOR_MESSAGES,
    CanLayout,
    CanSignal,
    check_can_id_blocks,
)
from .frames import PROTOCOL_MAJOR, PROTOCOL_MINOR

__all__ = ["DBC_PATH", "build_database", "build_dbc"]

DBC_PATH = Path(__file__).with_name("accel_rt.dbc")
_NODES = ("SENSOR", "HOST")
_COMMENT = "accel-rt wire protocol; generated from firmware_protocol, do not edit."


def _limits(sig: CanSignal) -> tuple[float | None, float | None]:
    """Physical range of a signal (None for floats: unbounded)."""
    if sig.is_float:
        return None, None
    if sig.raw_range is not None:
        lo, hi = sig.raw_range
    elif sig.signed:
        lo, hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        lo, hi = 0, sig.mask
    if sig.scale == 1:
        return lo, hi
    # the shortest decimal of the scaled end (1e-9 · 2**31 → 2.147483648, not ...6480001)
    return float(f"{lo * sig.scale:.15g}"), float(f"{hi * sig.scale:.15g}")


def build_database(
    layout: CanLayout = DEFAULT_LAYOUT, vector_layout: CanLayout | None = DEFAULT_VECTOR_LAYOUT
) -> Any:
    """The protocol as a cantools Database for ``layout`` (base id, standard or extended)
    and, unless ``vector_layout`` is None, the Vector block on its base id (since 1.2; the
    two blocks must not overlap: ValueError)."""
    from cantools.database.can import Bus, Database, Message, Node, Signal
    from cantools.database.can.formats.dbc import DbcSpecifics
    from cantools.database.can.formats.dbc.dbc_attribute import DbcAttribute
    from cantools.database.can.formats.dbc.dbc_attribute_definition import (
        DbcAttributeDefinition,
    )
    from cantools.database.conversion import BaseConversion

    blocks = [(spec, layout) for spec in CAN_MESSAGES]
    if vector_layout is None:
        check_can_id_blocks([layout], ["sensor block"])
    else:
        check_can_id_blocks([layout, vector_layout], ["sensor block", "vector block"])
        blocks += [(spec, vector_layout) for spec in VECTOR_MESSAGES]
    messages = []
    for spec, lay in blocks:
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
                lay.base_id + spec.offset, spec.name, spec.length, signals,
                comment=spec.comment or None, senders=[spec.sender],
                is_extended_frame=lay.extended_id, is_fd=spec.is_fd,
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


def build_dbc(
    layout: CanLayout = DEFAULT_LAYOUT, vector_layout: CanLayout | None = DEFAULT_VECTOR_LAYOUT
) -> str:
    """The DBC text for ``layout`` and the Vector block (cantools' writer; ``\\n`` line
    ends)."""
    return build_database(layout, vector_layout).as_dbc_string().replace("\r\n", "\n")
