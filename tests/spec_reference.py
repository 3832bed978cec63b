"""Independent reference of the accel-rt wire protocol, written from SPEC.md alone.

Deliberately imports neither ``firmware_protocol`` nor ``crcmod``: everything here is derived
from the text of ``firmware_protocol/SPEC.md`` (section numbers in the comments) so that the
tests in ``test_protocol_spec_independent.py`` check the claim that the document is enough to
implement the sensor side. Where the SPEC left a choice open, the choice made here is marked
``ASSUMPTION``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

# --------------------------------------------------------------------------------------------
# §2 CRCs: one bitwise Rocksoft-model engine, parameterised by the columns of the §2 table.


@dataclass(frozen=True)
class CrcParams:
    width: int
    poly: int
    init: int
    refin: bool
    refout: bool
    xorout: int


def _reflect(value: int, width: int) -> int:
    out = 0
    for _ in range(width):
        out = (out << 1) | (value & 1)
        value >>= 1
    return out


def crc_bitwise(params: CrcParams, data: bytes) -> int:
    """Bit-at-a-time CRC, MSB-first register (reflection handled on input/output)."""
    top = 1 << (params.width - 1)
    mask = (1 << params.width) - 1
    reg = params.init & mask
    for byte in data:
        if params.refin:
            byte = _reflect(byte, 8)
        for bit in range(7, -1, -1):
            fb = bool(reg & top) ^ bool((byte >> bit) & 1)
            reg = (reg << 1) & mask
            if fb:
                reg ^= params.poly
    if params.refout:
        reg = _reflect(reg, params.width)
    return reg ^ params.xorout


CRC16_CCITT_FALSE = CrcParams(16, 0x1021, 0xFFFF, False, False, 0x0000)
CRC32C = CrcParams(32, 0x1EDC6F41, 0xFFFFFFFF, True, True, 0xFFFFFFFF)
CRC8_AUTOSAR = CrcParams(8, 0x2F, 0xFF, False, False, 0xFF)


def crc16(data: bytes) -> int:
    return crc_bitwise(CRC16_CCITT_FALSE, data)


def crc32c(data: bytes) -> int:
    return crc_bitwise(CRC32C, data)


def crc8(data: bytes) -> int:
    return crc_bitwise(CRC8_AUTOSAR, data)


# --------------------------------------------------------------------------------------------
# §3 serial transport

SYNC = b"\xa5\x5a"
HEADER_LEN = 8
MAX_PAYLOAD = 1036

TYPE_DEVICE_INFO = 0x01
TYPE_SAMPLES = 0x02
TYPE_OUTPUT = 0x03
TYPE_HEALTH = 0x04
TYPE_REQUEST = 0x05
TYPE_VECTOR = 0x06  # §3.3 (1.2)
# §3.1 (1.2): bit 6 of the type byte on 0x01-0x05 announces the sensor id in header byte 3
SENSOR_BIT = 0x40

# §3.2 minimum payload lengths ("≥ …"; Samples: 12 + 4·1)
MIN_PAYLOAD = {
    TYPE_DEVICE_INFO: 20,
    TYPE_SAMPLES: 16,
    TYPE_OUTPUT: 28,
    TYPE_HEALTH: 32,
    TYPE_REQUEST: 4,
    TYPE_VECTOR: 60,
}
MIN_PAYLOAD.update({t | SENSOR_BIT: n for t, n in list(MIN_PAYLOAD.items()) if t <= 0x05})

# §3.3 Samples status bits
VALID = 0x01
SATURATED = 0x02
SENSOR_FAULT = 0x04
TIME_VALID = 0x08

# §3.3 DeviceInfo flags
BOOT = 0x01
REPLY = 0x02

U32 = 0xFFFFFFFF


class SpecFrameError(ValueError):
    """Frame rejected by one of the §3.1 / §7 checks."""


def encode_frame(frame_type: int, payload: bytes, sensor: int = 0) -> bytes:
    """§3.1: sync, type, byte 3, uint16 L, CRC-16 (LE) of bytes 0-5, payload, CRC-32C (LE).
    Byte 3 is reserved (0) unless the frame is of sensor k != 0: then the type gets bit 6
    (0x40) and byte 3 is k (§3.1, 1.2)."""
    if not 0 <= len(payload) <= MAX_PAYLOAD:
        raise ValueError("payload length out of range")
    if sensor:
        head = SYNC + struct.pack("<BBH", frame_type | SENSOR_BIT, sensor, len(payload))
    else:
        head = SYNC + struct.pack("<BBH", frame_type, 0, len(payload))
    head += struct.pack("<H", crc16(head))
    body = head + payload
    return body + struct.pack("<I", crc32c(body))


def encode_device_info(
    *,
    device_serial: int,
    sample_interval_ns: int,
    angle_lsb_frad: int,
    next_sample_index: int,
    flags: int = 0,
    sample_format: int = 1,
    protocol_major: int = 1,
    protocol_minor: int = 0,
    sensor: int = 0,
) -> bytes:
    """§3.3 DeviceInfo (0x01), 20-byte payload."""
    if sample_interval_ns == 0 or angle_lsb_frad == 0:
        raise ValueError("δ0 and angle LSB must be non-zero (§3.3)")
    payload = struct.pack(
        "<BBBBIIII",
        protocol_major,
        protocol_minor,
        sample_format,
        flags,
        device_serial,
        sample_interval_ns,
        angle_lsb_frad,
        next_sample_index & U32,
    )
    return encode_frame(TYPE_DEVICE_INFO, payload, sensor)


def encode_samples(
    first_index: int,
    angles: list[int],
    status: int,
    device_time_us: int = 0,
    sample_format: int = 1,
    sensor: int = 0,
) -> bytes:
    """§3.3 Samples (0x02). ``status`` is the raw status byte (TIME_VALID included by caller).

    ASSUMPTION: when TIME_VALID is clear the time field is sent as 0 (the SPEC only says it is
    "meaningful only if TIME_VALID").
    """
    n = len(angles)
    if not 1 <= n <= 256:
        raise ValueError("n must be 1 … 256")
    payload = struct.pack(
        f"<BBHII{n}i",
        sample_format,
        status & 0x0F,  # bits 4-7 reserved
        n,
        first_index & U32,
        device_time_us & U32,
        *angles,
    )
    return encode_frame(TYPE_SAMPLES, payload, sensor)


def decode_frame(frame: bytes) -> tuple[int, bytes]:
    """Check one complete serial frame (§3.1, §7) and return (type, payload)."""
    if len(frame) < HEADER_LEN + 4 or frame[:2] != SYNC:
        raise SpecFrameError("no sync")
    frame_type, _reserved, length, hcrc = struct.unpack_from("<BBHH", frame, 2)
    if crc16(frame[:6]) != hcrc:
        raise SpecFrameError("header CRC")
    if length > MAX_PAYLOAD or length < MIN_PAYLOAD.get(frame_type, 0):
        raise SpecFrameError("length")
    if len(frame) != HEADER_LEN + length + 4:
        raise SpecFrameError("frame size does not match L")
    (fcrc,) = struct.unpack_from("<I", frame, HEADER_LEN + length)
    if crc32c(frame[: HEADER_LEN + length]) != fcrc:
        raise SpecFrameError("frame CRC")
    return frame_type, frame[HEADER_LEN : HEADER_LEN + length]


def decode_frame_sensor(frame: bytes) -> tuple[int, int, bytes]:
    """decode_frame, then (plain type, sensor, payload): a type 0x41-0x45 is the plain type
    of sensor = header byte 3; any other type is sensor 0 (byte 3 reserved, ignored)."""
    frame_type, payload = decode_frame(frame)
    if 0x41 <= frame_type <= 0x45:
        return frame_type & ~SENSOR_BIT, frame[3], payload
    return frame_type, 0, payload


def decode_output(frame: bytes) -> dict:
    """§3.3 Output (0x03). A longer payload is accepted, its tail ignored (§8)."""
    frame_type, sensor, payload = decode_frame_sensor(frame)
    if frame_type != TYPE_OUTPUT:
        raise SpecFrameError("not an Output frame")
    seq, index, accel, sigma, amp, flags = struct.unpack_from("<IIqffB", payload, 0)
    return {
        "sequence": seq,
        "sample_index": index,
        "acceleration_nms2": accel,
        "sigma": sigma,
        "amplitude": amp,
        "flags": flags & 0x1F,  # bit 4 MODEL_MISMATCH (1.1); bits 5-7 reserved (§1)
        "sensor": sensor,
    }


HEALTH_COUNTERS = (
    "frames_ok",
    "crc_failures",
    "resyncs",
    "gaps",
    "samples_lost",
    "duplicates",
    "resets",
)


def decode_health(frame: bytes) -> dict:
    """§3.3 Health (0x04). State is bits 0-3 of byte 0; 3 reserved bytes; 7 × uint32; since
    1.1 a uint32 windows_mismatch at offset 32 when L ≥ 36 (None for a 1.0 payload)."""
    frame_type, sensor, payload = decode_frame_sensor(frame)
    if frame_type != TYPE_HEALTH:
        raise SpecFrameError("not a Health frame")
    state = payload[0] & 0x0F
    counters = struct.unpack_from("<7I", payload, 4)
    mismatch = struct.unpack_from("<I", payload, 32)[0] if len(payload) >= 36 else None
    return {
        "state": state,
        **dict(zip(HEALTH_COUNTERS, counters, strict=True)),
        "windows_mismatch": mismatch,
        "sensor": sensor,
    }


def decode_samples(frame: bytes) -> dict:
    """§3.3 Samples (0x02); only needed to check the §9 worked example."""
    frame_type, sensor, payload = decode_frame_sensor(frame)
    if frame_type != TYPE_SAMPLES:
        raise SpecFrameError("not a Samples frame")
    fmt, status, n, first, time_us = struct.unpack_from("<BBHII", payload, 0)
    if not 1 <= n <= 256 or len(payload) != 12 + 4 * n:
        raise SpecFrameError("n vs L")
    angles = list(struct.unpack_from(f"<{n}i", payload, 12))
    return {
        "sample_format": fmt,
        "status": status & 0x0F,
        "first_index": first,
        "device_time_us": time_us if status & TIME_VALID else None,
        "angles": angles,
        "sensor": sensor,
    }


VECTOR_FIELDS = "<II3q3f3hBBfHBx"  # §3.3 Vector table, offsets 0-59


def decode_vector(frame: bytes) -> dict:
    """§3.3 Vector (0x06, 60 bytes): the offsets of the SPEC table."""
    frame_type, payload = decode_frame(frame)
    if frame_type != TYPE_VECTOR:
        raise SpecFrameError("not a Vector frame")
    seq, index = struct.unpack_from("<II", payload, 0)
    accel = list(struct.unpack_from("<3q", payload, 8))
    sigma = list(struct.unpack_from("<3f", payload, 32))
    corr = list(struct.unpack_from("<3h", payload, 44))
    flags, isolated = payload[50], payload[51]
    (parity,) = struct.unpack_from("<f", payload, 52)
    (mask,) = struct.unpack_from("<H", payload, 56)
    flags &= 0x1F  # bits 5-7 reserved
    return {
        "sequence": seq, "sample_index": index, "acceleration_nms2": accel, "sigma": sigma,
        "correlation": corr, "parity_norm": parity, "sensor_mask": mask,
        "reference_sensor": payload[58],
        "isolated_sensor": isolated if flags & 0x10 else None, "flags": flags,
    }  # fmt: skip


def encode_vector(f: dict) -> bytes:
    """§3.3 Vector from a dict of decode_vector's keys (isolated sensor 0 when none)."""
    iso = f["isolated_sensor"]
    payload = struct.pack(
        VECTOR_FIELDS, f["sequence"], f["sample_index"], *f["acceleration_nms2"], *f["sigma"],
        *f["correlation"], f["flags"], 0 if iso is None else iso, f["parity_norm"],
        f["sensor_mask"], f["reference_sensor"],
    )  # fmt: skip
    return encode_frame(TYPE_VECTOR, payload)


# --------------------------------------------------------------------------------------------
# §4 CAN / CAN FD

DEFAULT_BASE_ID = 0x100
OFF_SAMPLES = 0x00
OFF_SAMPLES_FD = 0x01
FD_SLOTS = 14


def e2e_crc(offset: int, body: bytes) -> int:
    """§4: CRC-8/AUTOSAR over DataID (one byte = id offset) then payload bytes 1 … end."""
    return crc8(bytes([offset & 0xFF]) + body)


# §4 (1.2) the Vector block: DataID 0x20 + offset; 8 classic messages, offsets 0x00-0x07
VECTOR_DATA_ID = 0x20


def decode_can_vector(parts: dict[int, bytes]) -> dict:
    """The Vector of its 8 parts {offset: data}, bit positions from the §4 tables (Intel)."""
    for off, data in parts.items():
        if len(data) != 8 or e2e_crc(VECTOR_DATA_ID + off, data[1:]) != data[0]:
            raise SpecFrameError(f"vector part {off}: E2E CRC")
    if len({d[1] & 0x0F for d in parts.values()}) != 1 or sorted(parts) != list(range(8)):
        raise SpecFrameError("parts")

    def bits(off, start, length, signed=False):
        v = int.from_bytes(parts[off], "little") >> start & ((1 << length) - 1)
        return v - (1 << length) if signed and v >> (length - 1) else v

    def f32(off, start):
        return struct.unpack("<f", struct.pack("<I", bits(off, start, 32)))[0]

    flags = (bits(0, 12, 1) | bits(0, 13, 1) << 1 | bits(0, 14, 1) << 2 | bits(0, 15, 1) << 3
             | bits(7, 12, 1) << 4)  # fmt: skip
    return {
        "sequence": bits(6, 48, 16), "sample_index": bits(7, 16, 16),
        "acceleration_nms2": [bits(k, 16, 48, True) for k in (0, 1, 2)],
        "sigma": [f32(k, 16) for k in (3, 4, 5)],
        "correlation": [bits(k, 48, 16, True) for k in (3, 4, 5)],
        "parity_norm": f32(6, 16), "sensor_mask": bits(7, 32, 16),
        "reference_sensor": bits(7, 56, 8),
        "isolated_sensor": bits(7, 48, 8) if flags & 0x10 else None, "flags": flags,
    }  # fmt: skip


def _finish(offset: int, body: bytes) -> bytes:
    return bytes([e2e_crc(offset, body)]) + body


def encode_can_samples(
    first_index: int,
    angles: list[int],
    status: int,
    counter: int,
    *,
    fd: bool,
    base_id: int = DEFAULT_BASE_ID,
) -> list[tuple[int, bytes]]:
    """Samples → ART_Samples (0x00, one angle per 8-byte message) or ART_SamplesFd (0x01, up to
    14 angles per 64-byte message). Returns [(can_id, data), ...].

    ASSUMPTION (not stated in §4): every CAN message is its own logical frame, so the E2E
    counter advances by one per message: message k carries (counter + k) mod 16 and the low
    16 bits of the index of its own first sample. Status bits 0-2 (VALID, SATURATED,
    SENSOR_FAULT) go to bits 12-14; TIME_VALID and the device time are not carried on CAN.
    """
    per_msg = FD_SLOTS if fd else 1
    offset = OFF_SAMPLES_FD if fd else OFF_SAMPLES
    flags = status & 0x07
    out = []
    for k, start in enumerate(range(0, len(angles), per_msg)):
        chunk = angles[start : start + per_msg]
        ctr = (counter + k) & 0x0F
        index16 = (first_index + start) & 0xFFFF
        if fd:
            slots = list(chunk) + [0] * (FD_SLOTS - len(chunk))
            # bytes 1-3: counter|flags, index; byte 4: SampleCount; bytes 5-7 reserved
            body = struct.pack(f"<BHB3x{FD_SLOTS}i", ctr | flags << 4, index16, len(chunk), *slots)
        else:
            body = struct.pack("<BHi", ctr | flags << 4, index16, chunk[0])
        out.append((base_id + offset, _finish(offset, body)))
    return out


def decode_can_sample(can_id: int, data: bytes, base_id: int = DEFAULT_BASE_ID) -> dict:
    """Classic ART_Samples decode (for the §9 worked example)."""
    offset = can_id - base_id
    if offset != OFF_SAMPLES or len(data) != 8:
        raise SpecFrameError("not ART_Samples")
    if e2e_crc(offset, data[1:]) != data[0]:
        raise SpecFrameError("E2E CRC")
    b1, index16, angle = struct.unpack_from("<BHi", data, 1)
    return {
        "counter": b1 & 0x0F,
        "status": b1 >> 4 & 0x07,
        "first_index": index16,
        "angles": [angle],
    }


# --------------------------------------------------------------------------------------------
# §10 bus load, own computation


def classic_bits(n_bytes: int, worst: bool) -> int:
    """Classic CAN 2.0A data frame incl. 3-bit IFS: 47 + 8n bits, of which 34 + 8n are
    stuffable (SOF … CRC); worst case ⌊(34 + 8n − 1)/4⌋ stuff bits."""
    bits = 47 + 8 * n_bytes
    if worst:
        bits += (34 + 8 * n_bytes - 1) // 4
    return bits


def fd_crc_len(n_bytes: int) -> int:
    return 17 if n_bytes <= 16 else 21


def fd_bits(n_bytes: int, worst: bool) -> tuple[int, int]:
    """CAN FD base-format (11-bit id) data frame with BRS: (arbitration-rate bits, data-rate bits).

    ASSUMPTIONS (ISO 11898-1:2015):
      * arbitration rate: SOF 1 + id 11 + RRS 1 + IDE 1 + FDF 1 + res 1 + BRS 1 = 17 bits
        before the switch, CRC delimiter 1 + ACK slot 1 + ACK delimiter 1 + EOF 7 + IFS 3 = 13
        after it (the switch points, mid-BRS and mid-CRC-delimiter, are rounded to whole bits);
      * data rate: ESI 1 + DLC 4 + 8n data + stuff count 4 (3 Gray + parity) + CRC-17/21 +
        fixed stuff bits (one before the stuff count, then one every 4 bits: 6 for CRC-17,
        7 for CRC-21);
      * dynamic stuffing from SOF to the end of the data field, worst case ⌊(L − 1)/4⌋ over
        that whole run of L bits, split as ⌊(17 − 1)/4⌋ = 4 in the arbitration phase and the
        rest in the data phase.
    """
    crc = fd_crc_len(n_bytes)
    fixed_stuff = (4 + crc + 3) // 4
    arb_pre, arb_post = 17, 13
    data = 1 + 4 + 8 * n_bytes + 4 + crc + fixed_stuff
    arb = arb_pre + arb_post
    if worst:
        dyn_total = (arb_pre + 1 + 4 + 8 * n_bytes - 1) // 4
        dyn_arb = (arb_pre - 1) // 4
        arb += dyn_arb
        data += dyn_total - dyn_arb
    return arb, data


def fd_frame_time_us(n_bytes: int, arb_bps: float, data_bps: float, worst: bool) -> float:
    arb, data = fd_bits(n_bytes, worst)
    return (arb / arb_bps + data / data_bps) * 1e6
