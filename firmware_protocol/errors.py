"""Error policy, error events, typed exceptions and decoder counters."""

from __future__ import annotations

import enum
from dataclasses import dataclass, fields
from typing import NamedTuple

__all__ = [
    "ErrorPolicy",
    "ErrorReason",
    "DecodeError",
    "ProtocolError",
    "CrcError",
    "HeaderError",
    "LengthError",
    "UnknownTypeError",
    "TruncatedError",
    "SkippedBytesError",
    "CounterError",
    "IncompleteError",
    "VersionError",
    "DecoderStats",
    "CanDecoderStats",
]


class ErrorPolicy(enum.Enum):
    """What a decoder does with rejected input. Counters are always maintained.

    IGNORE: drop it silently (only the counters record it).
    COUNT (default): also yield a ``DecodeError`` event in the output stream.
    RAISE: raise the matching ``ProtocolError`` subclass; the bad bytes are consumed first,
    so feeding more data afterwards continues cleanly.
    """

    IGNORE = "ignore"
    COUNT = "count"
    RAISE = "raise"


class ErrorReason(enum.Enum):
    """Why bytes or a frame were rejected."""

    SKIPPED = "skipped"  # bytes outside any frame while searching for sync
    BAD_HEADER = "bad_header"  # serial header CRC-16 mismatch
    BAD_LENGTH = "bad_length"  # length field out of range or inconsistent with the type
    BAD_CRC = "bad_crc"  # serial CRC-32C or CAN E2E CRC-8 mismatch
    TRUNCATED = "truncated"  # frame cut short by the next frame or by end of stream
    UNKNOWN_TYPE = "unknown_type"  # well-formed frame of an unknown type or sample format
    COUNTER_JUMP = "counter_jump"  # CAN E2E counter did not advance by one
    INCOMPLETE = "incomplete"  # CAN multi-part frame missing a part
    UNSUPPORTED_VERSION = "unsupported_version"  # DeviceInfo of an unknown protocol major


class DecodeError(NamedTuple):
    """Error event yielded under ``ErrorPolicy.COUNT``.

    ``nbytes`` is the number of input bytes discarded (serial) or the CAN payload length;
    ``detail`` is a short human-readable explanation.
    """

    reason: ErrorReason
    nbytes: int
    detail: str = ""


class ProtocolError(Exception):
    """Base of the exceptions raised under ``ErrorPolicy.RAISE``."""

    reason: ErrorReason = ErrorReason.SKIPPED

    def __init__(self, event: DecodeError) -> None:
        super().__init__(f"{event.reason.value}: {event.detail} ({event.nbytes} bytes)")
        self.event = event
        self.frames: tuple = ()  # CAN: frames the offending message still completed


class SkippedBytesError(ProtocolError):
    reason = ErrorReason.SKIPPED


class HeaderError(ProtocolError):
    reason = ErrorReason.BAD_HEADER


class LengthError(ProtocolError):
    reason = ErrorReason.BAD_LENGTH


class CrcError(ProtocolError):
    reason = ErrorReason.BAD_CRC


class TruncatedError(ProtocolError):
    reason = ErrorReason.TRUNCATED


class UnknownTypeError(ProtocolError):
    reason = ErrorReason.UNKNOWN_TYPE


class CounterError(ProtocolError):
    reason = ErrorReason.COUNTER_JUMP


class IncompleteError(ProtocolError):
    reason = ErrorReason.INCOMPLETE


class VersionError(ProtocolError):
    reason = ErrorReason.UNSUPPORTED_VERSION


EXCEPTION_BY_REASON: dict[ErrorReason, type[ProtocolError]] = {
    cls.reason: cls
    for cls in (
        SkippedBytesError,
        HeaderError,
        LengthError,
        CrcError,
        TruncatedError,
        UnknownTypeError,
        CounterError,
        IncompleteError,
        VersionError,
    )
}


class _Counters:
    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]


@dataclass(slots=True)
class DecoderStats(_Counters):
    """Serial decoder counters.

    Byte accounting invariant: ``bytes_in == bytes_accepted + bytes_discarded +
    SerialDecoder.buffered``. Frame counters count frames; ``bytes_skipped`` counts bytes
    discarded outside any frame (garbage, a broken frame's tail after a bad header).
    ``resyncs`` counts the times the decoder lost frame alignment and had to search.
    """

    bytes_in: int = 0
    bytes_accepted: int = 0
    bytes_discarded: int = 0
    frames_ok: int = 0
    samples_ok: int = 0
    bad_header: int = 0
    bad_length: int = 0
    bad_crc: int = 0
    truncated: int = 0
    unknown_type: int = 0
    unsupported_version: int = 0  # DeviceInfo frames of an unknown protocol major (dropped)
    bytes_skipped: int = 0
    resyncs: int = 0


@dataclass(slots=True)
class CanDecoderStats(_Counters):
    """CAN decoder counters (per decoder, all ids of one layout)."""

    messages_in: int = 0
    frames_ok: int = 0
    samples_ok: int = 0
    foreign_ids: int = 0  # ids outside the layout, remote and error frames
    bad_length: int = 0
    bad_crc: int = 0
    counter_jumps: int = 0  # E2E counter advanced by more than one (messages lost)
    counter_repeats: int = 0  # E2E counter did not advance (message repeated)
    incomplete: int = 0  # multi-part frames abandoned for a missing part
    unknown_type: int = 0  # reserved for frames of an unknown kind (not counted in 1.0)
    unsupported_version: int = 0  # DeviceInfo of an unknown protocol major (dropped)
