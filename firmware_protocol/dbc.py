"""DBC text generated from ``CAN_MESSAGES`` (the committed accel_rt.dbc is its output).

Regenerate with ``python tools/gen_protocol_vectors.py``; a test checks the committed
file is current. CAN FD messages carry ``VFrameFormat = StandardCAN_FD`` (or
ExtendedCAN_FD) and the database ``BusType = "CAN FD"``, which is what cantools, CANalyzer
and SavvyCAN read to pick the frame format.
"""

from __future__ import annotations

from pathlib import Path

from .can_codec import CAN_MESSAGES, DEFAULT_LAYOUT, CanLayout, CanSignal

__all__ = ["DBC_PATH", "build_dbc"]

DBC_PATH = Path(__file__).with_name("accel_rt.dbc")

_VFRAMEFORMATS = [
    "StandardCAN", "ExtendedCAN", "reserved", "J1939PG", "reserved", "reserved", "reserved",
    "reserved", "reserved", "reserved", "reserved", "reserved", "reserved", "reserved",
    "StandardCAN_FD", "ExtendedCAN_FD",
]  # fmt: skip


def _num(x: float) -> str:
    return f"{x:.15g}"


def _range(sig: CanSignal) -> tuple[str, str]:
    if sig.is_float:
        return "0", "0"  # unbounded
    if sig.signed:
        lo, hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        lo, hi = 0, sig.mask
    if sig.scale == 1:
        return str(lo), str(hi)
    return _num(lo * sig.scale), _num(hi * sig.scale)


def build_dbc(layout: CanLayout = DEFAULT_LAYOUT) -> str:
    """The DBC database for ``layout`` (base id, standard or extended ids)."""
    ext = layout.extended_id
    lines = [
        'VERSION "accel-rt protocol 1.0"',
        "",
        "NS_ :",
        "    CM_",
        "    BA_DEF_",
        "    BA_",
        "    VAL_",
        "    BA_DEF_DEF_",
        "    SIG_VALTYPE_",
        "",
        "BS_:",
        "",
        "BU_: SENSOR HOST",
        "",
    ]
    comments = ['CM_ "accel-rt wire protocol; generated from firmware_protocol, do not edit.";']
    attributes = []
    valtypes = []
    for spec in CAN_MESSAGES:
        can_id = layout.arbitration_id(spec)
        dbc_id = can_id | (0x8000_0000 if ext else 0)
        receiver = "HOST" if spec.sender == "SENSOR" else "SENSOR"
        lines.append(f"BO_ {dbc_id} {spec.name}: {spec.length} {spec.sender}")
        for sig in spec.signals:
            sign = "-" if sig.signed else "+"
            lo, hi = _range(sig)
            lines.append(
                f" SG_ {sig.name} : {sig.start}|{sig.length}@1{sign} "
                f'({_num(sig.scale)},0) [{lo}|{hi}] "{sig.unit}" {receiver}'
            )
            if sig.comment:
                comments.append(f'CM_ SG_ {dbc_id} {sig.name} "{sig.comment}";')
            if sig.is_float:
                valtypes.append(f"SIG_VALTYPE_ {dbc_id} {sig.name} : 1;")
        lines.append("")
        comments.append(f'CM_ BO_ {dbc_id} "{spec.comment}";')
        fmt = ("ExtendedCAN" if ext else "StandardCAN") + ("_FD" if spec.is_fd else "")
        attributes.append(f'BA_ "VFrameFormat" BO_ {dbc_id} {_VFRAMEFORMATS.index(fmt)};')
    choices = ",".join(f'"{c}"' for c in _VFRAMEFORMATS)
    lines += comments
    lines += [
        f'BA_DEF_ BO_ "VFrameFormat" ENUM {choices};',
        'BA_DEF_ "BusType" STRING ;',
        'BA_DEF_DEF_ "VFrameFormat" "StandardCAN";',
        'BA_DEF_DEF_ "BusType" "CAN FD";',
        'BA_ "BusType" "CAN FD";',
    ]
    lines += attributes
    lines += valtypes
    return "\n".join(lines) + "\n"
