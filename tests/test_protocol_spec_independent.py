"""Does SPEC.md alone suffice? Check an independent implementation (tests/spec_reference.py,
written from the document only) against the SPEC's own numbers and the golden vectors.

No ``firmware_protocol`` or ``crcmod`` import: the only shared artefacts are SPEC.md and
vectors.json, both read as files.
"""

from __future__ import annotations

import json
import math
import re
import struct
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

import spec_reference as ref  # noqa: E402

ROOT = Path(__file__).resolve().parents[1] / "firmware_protocol"
SPEC = (ROOT / "SPEC.md").read_text(encoding="utf-8")
VECTORS = json.loads((ROOT / "vectors.json").read_text(encoding="utf-8"))


def _section(number: str) -> str:
    """Text of '## <number>. …' up to the next '## ' heading."""
    m = re.search(rf"^## {re.escape(number)}\. .*?(?=^## |\Z)", SPEC, re.M | re.S)
    assert m, f"SPEC.md has no section {number}"
    return m.group(0)


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


# ------------------------------------------------------------------------------------------
# §2 CRCs


def _spec_crc_rows() -> list[tuple[str, ref.CrcParams, int]]:
    rows = []
    for line in _section("2").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 8 or not cells[1] or not cells[2].isdigit():
            continue
        name, _use, width, poly, init, refl, xorout, check = cells
        refin, refout = (part == "yes" for part in refl.split("/"))
        params = ref.CrcParams(
            int(width), int(poly, 16), int(init, 16), refin, refout, int(xorout, 16)
        )
        rows.append((name, params, int(check.strip("*"), 16)))
    return rows


def test_spec_crc_table_check_values():
    rows = _spec_crc_rows()
    assert [r[0] for r in rows] == ["CRC-16/CCITT-FALSE", "CRC-32C (Castagnoli)", "CRC-8/AUTOSAR"]
    for name, params, check in rows:
        assert ref.crc_bitwise(params, b"123456789") == check, name
    # the module's fixed parameter sets are exactly the SPEC's table rows
    assert [r[1] for r in rows] == [ref.CRC16_CCITT_FALSE, ref.CRC32C, ref.CRC8_AUTOSAR]


def test_vector_crc_cases():
    checks = VECTORS["crc_check_values"]
    assert ref.crc16(b"123456789") == checks["CRC-16/CCITT-FALSE"]
    assert ref.crc32c(b"123456789") == checks["CRC-32C"]
    assert ref.crc8(b"123456789") == checks["CRC-8/AUTOSAR"]
    for case in VECTORS["crc"]:
        data = bytes.fromhex(case["input_hex"])
        assert ref.crc16(data) == case["crc16_ccitt_false"], case["input_hex"]
        assert ref.crc32c(data) == case["crc32c"], case["input_hex"]
        assert ref.crc8(data) == case["crc8_autosar"], case["input_hex"]


def test_header_crc_hamming_distance_4():
    """§2: CRC-16/CCITT-FALSE has HD 4 over the 6 header bytes: no 1-, 2- or 3-bit error pattern
    in the 64-bit (48 data + 16 CRC) header is a codeword. Checked via syndromes (CRC is affine,
    so an error is undetected iff the XOR of its single-bit syndromes is 0)."""
    zero = ref.crc16(bytes(6))
    syn = []
    for bit in range(48):
        e = (1 << bit).to_bytes(6, "little")
        syn.append(ref.crc16(e) ^ zero)
    syn += [1 << j for j in range(16)]
    assert all(syn) and len(set(syn)) == 64
    pair = {syn[i] ^ syn[j] for i in range(64) for j in range(i + 1, 64)}
    assert not pair & set(syn)


# ------------------------------------------------------------------------------------------
# serial golden vectors. Layout (from the file itself): VECTORS["serial"] is a list of
# {name, kind, fields, hex}; for kind "samples", fields["status"] omits TIME_VALID, which is
# implied by fields["device_time_us"] being non-null (null → time field 0).


def _serial(kind: str) -> list[dict]:
    cases = [v for v in VECTORS["serial"] if v["kind"] == kind]
    assert cases, kind
    return cases


def _encode_samples_vector(fields: dict) -> bytes:
    t = fields["device_time_us"]
    status = fields["status"] | (ref.TIME_VALID if t is not None else 0)
    return ref.encode_samples(
        fields["first_index"], fields["angles"], status, t or 0, sensor=fields.get("sensor", 0)
    )


@pytest.mark.parametrize("case", _serial("device_info"), ids=lambda c: c["name"])
def test_serial_device_info_vectors(case):
    assert ref.encode_device_info(**case["fields"]).hex() == case["hex"]


@pytest.mark.parametrize("case", _serial("samples"), ids=lambda c: c["name"])
def test_serial_samples_vectors(case):
    assert _encode_samples_vector(case["fields"]).hex() == case["hex"]
    back = ref.decode_samples(bytes.fromhex(case["hex"]))
    assert back["first_index"] == case["fields"]["first_index"]
    assert back["angles"] == case["fields"]["angles"]
    assert back["device_time_us"] == case["fields"]["device_time_us"]
    assert back["sensor"] == case["fields"].get("sensor", 0)


def _same(a, b) -> bool:
    if isinstance(b, float):
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
    return a == b and type(a) is type(b)


@pytest.mark.parametrize("case", _serial("output"), ids=lambda c: c["name"])
def test_serial_output_vectors_decode(case):
    got = ref.decode_output(bytes.fromhex(case["hex"]))
    assert got.keys() == case["fields"].keys()
    for key, want in case["fields"].items():
        assert _same(got[key], want), key


@pytest.mark.parametrize("case", _serial("health"), ids=lambda c: c["name"])
def test_serial_health_vectors_decode(case):
    got = ref.decode_health(bytes.fromhex(case["hex"]))
    assert got == case["fields"]


def test_serial_request_vector_framing():
    for case in _serial("request"):
        frame_type, sensor, payload = ref.decode_frame_sensor(bytes.fromhex(case["hex"]))
        assert frame_type == ref.TYPE_REQUEST
        assert payload == bytes([case["fields"]["command"], 0, 0, 0])
        assert sensor == case["fields"]["sensor"]


@pytest.mark.parametrize("case", _serial("vector"), ids=lambda c: c["name"])
def test_serial_vector_frames_both_ways(case):
    """§3.3 Vector (1.2): decoded at the SPEC's offsets, and re-encoded to the same bytes."""
    got = ref.decode_vector(bytes.fromhex(case["hex"]))
    assert got.keys() == case["fields"].keys()
    for key, want in case["fields"].items():
        if isinstance(want, list):
            assert all(_same(a, b) for a, b in zip(got[key], want, strict=True)), key
        else:
            assert _same(got[key], want), key
    assert ref.encode_vector(case["fields"]).hex() == case["hex"]


def test_every_serial_vector_has_valid_framing():
    types = {
        "device_info": ref.TYPE_DEVICE_INFO,
        "samples": ref.TYPE_SAMPLES,
        "output": ref.TYPE_OUTPUT,
        "health": ref.TYPE_HEALTH,
        "request": ref.TYPE_REQUEST,
    }
    types["vector"] = ref.TYPE_VECTOR
    for case in VECTORS["serial"]:
        frame_type, sensor, _payload = ref.decode_frame_sensor(bytes.fromhex(case["hex"]))
        assert frame_type == types[case["kind"]], case["name"]
        assert sensor == case["fields"].get("sensor", 0), case["name"]
        raw_type = bytes.fromhex(case["hex"])[2]
        # sensor 0 keeps the plain type (the 1.1 bytes); the sensor byte only on a variant
        assert (raw_type & ref.SENSOR_BIT != 0) == (sensor != 0), case["name"]


def test_serial_decoder_rejects_single_bit_flips():
    for case in _serial("output") + _serial("health"):
        frame = bytearray.fromhex(case["hex"])
        for i in range(len(frame) * 8):
            frame[i // 8] ^= 1 << (i % 8)
            with pytest.raises(ref.SpecFrameError):
                ref.decode_frame(bytes(frame))
            frame[i // 8] ^= 1 << (i % 8)


def test_longer_output_payload_accepted_tail_ignored():
    """§8: a minor version may append to Output; receivers ignore the tail."""
    (case,) = [c for c in _serial("output") if c["name"] == "output_tracking"]
    _t, payload = ref.decode_frame(bytes.fromhex(case["hex"]))
    longer = ref.encode_frame(ref.TYPE_OUTPUT, payload + b"\x99\x98\x97\x96")
    assert ref.decode_output(longer) == ref.decode_output(bytes.fromhex(case["hex"]))


# ------------------------------------------------------------------------------------------
# CAN golden vectors. Layout: VECTORS["can"] is a list of {name, kind, fields, counter, fd,
# base_id, extended_id, frames: [{id, data, fd}], decoded}; "counter" is the E2E counter of the
# first message.


def _can(kind: str) -> list[dict]:
    cases = [v for v in VECTORS["can"] if v["kind"] == kind]
    assert cases, kind
    return cases


@pytest.mark.parametrize("case", _can("samples"), ids=lambda c: c["name"])
def test_can_samples_vectors(case):
    f = case["fields"]
    got = ref.encode_can_samples(
        f["first_index"],
        f["angles"],
        f["status"],
        case["counter"],
        fd=case["fd"],
        base_id=case["base_id"],
    )
    want = [(fr["id"], fr["data"]) for fr in case["frames"]]
    assert [(i, d.hex()) for i, d in got] == want
    assert all(fr["fd"] == case["fd"] for fr in case["frames"])


@pytest.mark.parametrize("case", _can("vector"), ids=lambda c: c["name"])
def test_can_vector_block_decodes_at_the_spec_bit_positions(case):
    """§4 (1.2) the Vector block's 8 messages, read at the SPEC's bit positions with DataID
    0x20 + offset, give what a receiver reconstructs (saturated, counters at 16 bits)."""
    parts = {fr["id"] - case["base_id"]: bytes.fromhex(fr["data"]) for fr in case["frames"]}
    got = ref.decode_can_vector(parts)
    (want,) = case["decoded"]
    assert got.keys() == want.keys()
    for key, value in want.items():
        if isinstance(value, list):
            assert all(_same(a, b) for a, b in zip(got[key], value, strict=True)), key
        else:
            assert _same(got[key], value), key


@pytest.mark.parametrize("case", VECTORS["can"], ids=lambda c: c["name"])
def test_can_e2e_header_of_every_vector_message(case):
    """§4 E2E header on every message type, incl. 29-bit ids: byte 0 = CRC-8/AUTOSAR of
    (id − base) followed by bytes 1…n−1; low nibble of byte 1 = counter. Multi-part logical
    frames (DeviceInfo, Output, Health) share one counter; sample messages count up."""
    for k, fr in enumerate(case["frames"]):
        data = bytes.fromhex(fr["data"])
        assert len(data) == (64 if fr["fd"] else 8)
        offset = fr["id"] - case["base_id"]
        assert 0 <= offset <= 0x0F
        assert fr["id"] < (1 << 29 if case["extended_id"] else 1 << 11)
        data_id = offset + (ref.VECTOR_DATA_ID if case["kind"] == "vector" else 0)
        assert ref.e2e_crc(data_id, data[1:]) == data[0]
        step = k if case["kind"] == "samples" else 0
        assert data[1] & 0x0F == (case["counter"] + step) % 16


# ------------------------------------------------------------------------------------------
# §9 worked examples, parsed from the SPEC text


def _hex_tokens(line: str) -> list[str]:
    out = []
    for tok in line.split():
        if not re.fullmatch(r"[0-9a-f]{2}", tok):
            break
        out.append(tok)
    return out


def test_worked_example_serial_samples():
    block = re.search(r"```\n(a5 5a .*?)```", _section("9"), re.S).group(1)
    frame = bytes.fromhex("".join(t for line in block.splitlines() for t in _hex_tokens(line)))
    assert len(frame) == 36
    # "header CRC-16/CCITT-FALSE of a5 5a 02 00 18 00 = 0x9817"
    assert ref.crc16(bytes.fromhex("a55a02001800")) == 0x9817
    # "CRC-32C of the 32 bytes before it = 0x95c39908"
    assert ref.crc32c(frame[:32]) == 0x95C39908
    got = ref.decode_samples(frame)
    assert got == {
        "sample_format": 1,
        "status": ref.SENSOR_FAULT | ref.TIME_VALID,
        "first_index": 42,
        "device_time_us": 0xFFFFFFFF,
        "angles": [1000, -1000, 2_000_000_000],
        "sensor": 0,
    }
    assert ref.encode_samples(42, [1000, -1000, 2_000_000_000], 0x0C, 0xFFFFFFFF) == frame


def test_worked_example_can_classic_sample():
    sec = _section("9")
    data = bytes.fromhex(re.search(r"angle −123 456 789: `([0-9a-f ]+)`", sec).group(1))
    assert data == bytes.fromhex("6915ffffeb32a4f8")
    assert ref.crc8(bytes.fromhex("00") + data[1:]) == 0x69
    assert ref.decode_can_sample(0x100, data) == {
        "counter": 5,
        "status": ref.VALID,
        "first_index": 65535,
        "angles": [-123_456_789],
    }
    assert ref.encode_can_samples(65535, [-123_456_789], ref.VALID, 5, fd=False) == [(0x100, data)]


def test_worked_example_serial_output():
    sec = _section("9")
    text = re.search(r"TRACKING:\n`([0-9a-f ]+)`", sec).group(1)
    got = ref.decode_output(bytes.fromhex(text.replace(" ", "")))
    assert got == {
        "sequence": 7,
        "sample_index": 123_456,
        "acceleration_nms2": 9_806_650_123,
        "sigma": _f32(2.5e-8),
        "amplitude": _f32(0.0125),
        "flags": 0x02,  # TRACKING
        "sensor": 0,
    }


# ------------------------------------------------------------------------------------------
# §10 bus load, recomputed


_PCT = r"([\d.]+) %"


def _pct_pair(cell: str) -> tuple[float, float] | None:
    m = re.match(rf"{_PCT} … {_PCT}", cell)
    return (float(m.group(1)), float(m.group(2))) if m else None


def _close(mine: float, printed: str) -> bool:
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return abs(mine - float(printed)) <= 0.5 * 10**-decimals + 1e-9


def _table_rows(text: str) -> list[list[str]]:
    rows = []
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and re.fullmatch(r"\d+ kHz", cells[0]):
            rows.append(cells)
    return rows


def _check_load_table(rows, frames_per_s, frame_time_us, bitrates):
    """frame_time_us(bitrate_index, worst) → µs. Returns list of disagreements."""
    bad = []
    for rate_cell, fps_cell, *cols in rows:
        rate = int(rate_cell.split()[0]) * 1000
        fps = frames_per_s(rate)
        if not _close(fps, fps_cell.replace(" ", "")):
            bad.append((rate_cell, "frames/s", fps_cell, fps))
        for b, cell in enumerate(cols):
            loads = [fps * frame_time_us(b, w) * 1e-6 * 100 for w in (False, True)]
            pair = _pct_pair(cell)
            if pair is None:
                assert "impossible" in cell
                if loads[1] <= 100:
                    bad.append((rate_cell, bitrates[b], cell, loads))
                continue
            printed = re.findall(r"[\d.]+(?= %)", cell)
            if not all(_close(m, p) for m, p in zip(loads, printed, strict=True)):
                bad.append((rate_cell, bitrates[b], cell, [round(x, 2) for x in loads]))
            if "impossible" in cell and loads[0] <= 100:
                bad.append((rate_cell, bitrates[b], "impossible?", loads))
    return bad


def test_classic_bus_load_table():
    sec = _section("10")
    assert "111 bits" in sec and "⌊(34 + 64 − 1)/4⌋ = 24" in sec and "**135 bits**" in sec
    assert ref.classic_bits(8, False) == 111 and ref.classic_bits(8, True) == 135
    classic = sec.split("CAN FD, 11-bit id")[0]
    rows = _table_rows(classic)
    assert len(rows) == 4
    rates = (1e6, 500e3)
    bad = _check_load_table(
        rows,
        lambda r: r,
        lambda b, w: ref.classic_bits(8, w) / rates[b] * 1e6,
        ["1 Mbit/s", "500 kbit/s"],
    )
    assert not bad
    # "Host traffic adds 3 classic frames per Output (100 Hz: 40.5 kbit/s = 4.1 % …)"
    assert 3 * 100 * ref.classic_bits(8, True) == 40_500


FD_RATES = ((1e6, 5e6), (500e3, 2e6))


def _fd_section() -> str:
    return "CAN FD, 11-bit id" + _section("10").split("CAN FD, 11-bit id")[1]


def _spec_fd_bits() -> dict[bool, tuple[int, int]]:
    """The bit counts SPEC §10 states: arbitration 26 (nominal) / 30 (worst); data 549 / 678."""
    sec = _fd_section()
    m = re.search(
        r"= (\d+)\s+worst\s+case\s+incl\.\s+\d+\s+stuff\s+bits\s+\((\d+)\s+without\)", sec
    )
    arb_worst, arb_nom = int(m.group(1)), int(m.group(2))
    data_nom = int(re.search(r"7 fixed\s+stuff bits = (\d+)", sec).group(1))
    data_worst = int(re.search(r"\*\*(\d+)\*\*\s+worst\s+case", sec).group(1))
    return {False: (arb_nom, data_nom), True: (arb_worst, data_worst)}


def test_fd_table_is_consistent_with_its_own_bit_counts():
    """With the SPEC's own stated bit counts the frame times and the load table follow."""
    sec = _fd_section()
    bits = _spec_fd_bits()
    assert bits[False][1] == ref.fd_bits(64, False)[1] == 549  # data phase agrees
    assert bits[True][1] == ref.fd_bits(64, True)[1] == 678

    def t(b, w):
        arb, data = bits[w]
        return (arb / FD_RATES[b][0] + data / FD_RATES[b][1]) * 1e6

    times = re.search(
        r"1 M / 5 Mbit/s ([\d.]+) … ([\d.]+) µs;\s+500 k / 2 Mbit/s ([\d.]+) … ([\d.]+) µs", sec
    ).groups()
    assert [
        _close(t(b, w), p)
        for (b, w), p in zip([(0, False), (0, True), (1, False), (1, True)], times, strict=True)
    ] == [True] * 4
    bad = _check_load_table(_table_rows(sec), lambda r: r / 14, t, ["1M/5M", "500k/2M"])
    assert not bad


def test_fd_bus_load_table_matches_iso_bit_count():
    sec = _fd_section()
    assert ref.fd_bits(64, False) == (30, 549) and ref.fd_bits(64, True) == (34, 678)

    def t(b, w):
        return ref.fd_frame_time_us(64, FD_RATES[b][0], FD_RATES[b][1], w)

    bad = _check_load_table(_table_rows(sec), lambda r: r / 14, t, ["1M/5M", "500k/2M"])
    assert not bad, bad
    assert _spec_fd_bits() == {False: ref.fd_bits(64, False), True: ref.fd_bits(64, True)}


def test_serial_bandwidth_paragraph():
    """§6: frame is 24 + 4n bytes; n = 10 at 10 kHz → 64 kB/s, 640 kbit/s 8N1, 69 % of
    921 600 baud; n = 50 → 448 kbit/s."""
    assert len(ref.encode_samples(0, [0] * 10, ref.VALID)) == 24 + 4 * 10
    frames_per_s = 10_000 / 10
    assert frames_per_s * (24 + 40) == 64_000
    assert frames_per_s * (24 + 40) * 10 == 640_000
    assert round(640_000 / 921_600 * 100) == 69
    assert 10_000 / 50 * (24 + 200) * 10 == 448_000
