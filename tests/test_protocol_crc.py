"""CRC definitions against their published check values, and crcmod's C extension."""

import importlib

import pytest

from firmware_protocol import (
    CRC_CHECK_INPUT,
    CRC_CHECK_VALUES,
    crc8_autosar,
    crc16_ccitt_false,
    crc32c,
    crc_extension_in_use,
)


@pytest.mark.parametrize("name", sorted(CRC_CHECK_VALUES))
def test_published_check_value(name):
    func, check = CRC_CHECK_VALUES[name]
    assert func(CRC_CHECK_INPUT) == check


def test_check_values_are_the_published_ones():
    # Literal values from the CRC catalogue (reveng), not from our table.
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc32c(b"123456789") == 0xE3069283
    assert crc8_autosar(b"123456789") == 0xDF


def test_crc8_autosar_parameters_bitwise():
    # Independent bitwise CRC-8 (poly 0x2F, init 0xFF, xorout 0xFF): pins crcmod's
    # initCrc convention (it XORs the given init with xorOut).
    def ref(data):
        crc = 0xFF
        for byte in data:
            crc ^= byte
            for _ in range(8):
                crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        return crc ^ 0xFF

    for data in (b"", b"\x00", b"123456789", bytes(range(256))):
        assert crc8_autosar(data) == ref(data)


def test_crcmod_c_extension_in_use():
    importlib.import_module("crcmod._crcfunext")
    assert crc_extension_in_use()


def test_crcs_accept_bytearray_and_memoryview():
    data = bytearray(b"123456789")
    assert crc32c(memoryview(data)) == crc32c(data) == 0xE3069283
