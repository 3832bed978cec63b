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
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .can_codec import (
    CAN_MESSAGES,
    DEFAULT_LAYOUT,
    DEFAULT_VECTOR_LAYOUT,
    VECTOR_MESSAGES,
    CanLayout,
    CanMessageSpec,
    CanSignal,
    check_can_id_blocks,
)
from .frames import PROTOCOL_MAJOR, PROTOCOL_MINOR

__all__ = ["DBC_PATH", "build_database", "build_bus_database", "build_dbc"]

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
    blocks = [(spec.name, spec, layout) for spec in CAN_MESSAGES]
    if vector_layout is None:
        check_can_id_blocks([layout], ["sensor block"])
    else:
        check_can_id_blocks([layout, vector_layout], ["sensor block", "vector block"])
        blocks += [(spec.name, spec, vector_layout) for spec in VECTOR_MESSAGES]
    return _database(blocks)


def build_bus_database(
    sensors: Mapping[str, CanLayout | int],
    vector_layout: CanLayout | None = DEFAULT_VECTOR_LAYOUT,
) -> Any:
    """A cantools Database of a whole multi-sensor bus (since 1.2): every sensor's block,
    its messages named ``<sensor>_<message>`` (e.g. ``tilt_x_ART_Samples``), and the
    Vector block unless ``vector_layout`` is None. Overlapping blocks: ValueError naming
    them (SPEC.md §4.1)."""
    layouts = {
        name: lay if isinstance(lay, CanLayout) else CanLayout(int(lay))
        for name, lay in sensors.items()
    }
    for name in layouts:
        if not name.isidentifier():
            raise ValueError(f"sensor name {name!r} is not a DBC identifier")
    names = list(layouts) + (["vector"] if vector_layout is not None else [])
    all_layouts = list(layouts.values()) + ([vector_layout] if vector_layout is not None else [])
    check_can_id_blocks(all_layouts, names)
    blocks = [
        (f"{name}_{spec.name}", spec, lay) for name, lay in layouts.items() for spec in CAN_MESSAGES
    ]
    if vector_layout is not None:
        blocks += [(spec.name, spec, vector_layout) for spec in VECTOR_MESSAGES]
    return _database(blocks)


def _database(blocks: list[tuple[str, CanMessageSpec, CanLayout]]) -> Any:
    """cantools objects for (message name, spec, layout) triples."""
    from cantools.database.can import Bus, Database, Message, Node, Signal
    from cantools.database.can.formats.dbc import DbcSpecifics
    from cantools.database.can.formats.dbc.dbc_attribute import DbcAttribute
    from cantools.database.can.formats.dbc.dbc_attribute_definition import (
        DbcAttributeDefinition,
    )
    from cantools.database.conversion import BaseConversion

    messages = []
    for msg_name, spec, lay in blocks:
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
                lay.base_id + spec.offset, msg_name, spec.length, signals,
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
