"""The three CRCs of the protocol, built on crcmod's C extension.

=====================  ======  ====  ======  ======  =======  ===========================
name                   width   poly  init    refin   xorout   check ("123456789")
=====================  ======  ====  ======  ======  =======  ===========================
CRC-16/CCITT-FALSE     16      1021  FFFF    no      0000     0x29B1  (serial header)
CRC-32C (Castagnoli)   32      1EDC6F41 FFFFFFFF yes FFFFFFFF 0xE3069283  (serial frame)
CRC-8/AUTOSAR          8       2F    FF      no      FF       0xDF    (CAN E2E)
=====================  ======  ====  ======  ======  =======  ===========================

CRC-8/AUTOSAR is not among ``crcmod.predefined``'s names, so it is built with
``crcmod.mkCrcFun``. crcmod's ``initCrc`` is the *initial register XORed with xorOut*
(crcmod applies xorOut to the initial value it is given), so init 0xFF with xorout 0xFF
is passed as ``initCrc=0x00``; the check value test pins this down.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import crcmod
import crcmod.predefined

__all__ = [
    "CRC_CHECK_INPUT",
    "CRC_CHECK_VALUES",
    "crc8_autosar",
    "crc16_ccitt_false",
    "crc32c",
    "crc_extension_in_use",
]

CrcFunction = Callable[[bytes | bytearray | memoryview], int]

#: CRC-16/CCITT-FALSE: covers the 6 bytes of the serial header before the header CRC.
crc16_ccitt_false: CrcFunction = crcmod.predefined.mkPredefinedCrcFun("crc-ccitt-false")
#: CRC-32C: covers the whole serial frame (header + payload) before the trailing CRC.
crc32c: CrcFunction = crcmod.predefined.mkPredefinedCrcFun("crc-32c")
#: CRC-8/AUTOSAR (poly 0x2F, init 0xFF, xorout 0xFF, not reflected): CAN E2E byte 0.
crc8_autosar: CrcFunction = crcmod.mkCrcFun(0x12F, initCrc=0x00, rev=False, xorOut=0xFF)

#: The standard check input and the published check value of each CRC.
CRC_CHECK_INPUT = b"123456789"
CRC_CHECK_VALUES = {
    "CRC-16/CCITT-FALSE": (crc16_ccitt_false, 0x29B1),
    "CRC-32C": (crc32c, 0xE3069283),
    "CRC-8/AUTOSAR": (crc8_autosar, 0xDF),
}


def crc_extension_in_use() -> bool:
    """True when crcmod runs its C extension (the pure-Python fallback is ~50x slower)."""
    return bool(getattr(sys.modules["crcmod.crcmod"], "_usingExtension", False))
