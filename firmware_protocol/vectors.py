"""Golden vectors: frames and their exact bytes, generated from this package.

``build_vectors()`` is the source of ``vectors.json`` (written by
``tools/gen_protocol_vectors.py``). Each vector names a frame kind, its fields (the
dataclass fields; floats are float32 values) and the bytes: ``hex`` for a serial frame,
``frames`` (id, data, fd) for CAN. Tests decode the bytes back to the fields, re-encode
the fields to the bytes, and let the C reference do both. CAN vectors also list
``decoded``: the frames a receiver reconstructs (indices and counters truncated to their CAN
width, one SampleBlock per CAN message).
"""

from __future__ import annotations

import dataclasses
import json
import struct
from pathlib import Path
from typing import Any

from .can_codec import (
    DEFAULT_VECTOR_LAYOUT,
    CanDecoder,
    CanLayout,
    CanVectorDecoder,
    encode_can,
    sensor_base_id,
)
from .crc import CRC_CHECK_VALUES, crc8_autosar, crc16_ccitt_false, crc32c
from .frames import (
    CAN_FD_SAMPLES,
    MAX_SERIAL_SAMPLES,
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    DeviceInfo,
    Frame,
    Health,
    HealthState,
    InfoFlags,
    Output,
    OutputFlags,
    Request,
    SampleBlock,
    SampleStatus,
    VectorFlags,
    VectorFrame,
)
from .serial_codec import encode_serial

__all__ = [
    "VECTORS_FILE",
    "PREVIOUS_VECTORS_FILE",
    "KINDS",
    "build_vectors",
    "frame_from_vector",
    "load_vectors",
    "load_previous_vectors",
    "load_vectors_of",
    "PREVIOUS_VERSIONS",
]

VECTORS_FILE = Path(__file__).with_name("vectors.json")
#: The golden vectors of protocol 1.0, frozen as that version generated them: a 1.1
#: receiver decodes every one of them (and a 1.1 encoder, given their fields, gives the
#: same bytes: a Health without ``windows_mismatch`` has the 1.0 layout).
PREVIOUS_VECTORS_FILE = Path(__file__).with_name("vectors_1.0.json")
#: The golden vectors of every earlier minor version, frozen as that version generated them
#: (vectors_1.1.json is the vectors.json of 1.1): a 1.2 receiver decodes each of them to its
#: fields, and a 1.2 encoder given those fields produces the same bytes (sensor 0).
PREVIOUS_VERSIONS = {
    "1.0": PREVIOUS_VECTORS_FILE,
    "1.1": Path(__file__).with_name("vectors_1.1.json"),
}
KINDS: dict[str, type] = {
    "device_info": DeviceInfo,
    "samples": SampleBlock,
    "output": Output,
    "health": Health,
    "request": Request,
    "vector": VectorFrame,
}
_KIND_OF = {cls: kind for kind, cls in KINDS.items()}

#: How to read the file (also in SPEC.md §9); written into vectors.json as "_comment".
CONVENTIONS = [
    "All integers are plain JSON numbers, all byte strings lowercase hex.",
    "fields: the frame's fields as in firmware_protocol's dataclasses; floats are the float32 "
    "value the wire carries (sigma, amplitude).",
    "samples: status holds VALID (1), SATURATED (2) and SENSOR_FAULT (4) only; on serial "
    "TIME_VALID (8) is set on the wire exactly when device_time_us is not null, and a null "
    "device_time_us is sent as time field 0. CAN carries no device time.",
    "serial[].hex: the complete frame, sync to CRC-32C.",
    "can[].counter: the E2E counter of the first message; sample messages count up by one "
    "per message, the parts of a DeviceInfo/Output/Health share the counter.",
    "can[].frames: the messages in sending order (id = base_id + offset, data = the 8- or "
    "64-byte payload, fd = CAN FD message).",
    "can[].decoded: what a receiver reconstructs from frames: indices and counters truncated "
    "to their CAN width, one SampleBlock per CAN message, an out-of-range acceleration "
    "saturated to int48 with FAULT set.",
    "health: windows_mismatch (since 1.1) null means the frame does not carry the counter "
    "(the 1.0 layout: a 32-byte serial payload; on CAN no ART_HealthModel part, ModelPart 0).",
    "sensor (since 1.2): on serial a frame of sensor k != 0 has frame type 0x40 | type and k in "
    "header byte 3; sensor 0 keeps the plain type and byte 3 = 0 (the 1.1 bytes). On CAN only "
    "DeviceInfo carries it (ART_InfoScale.Sensor); for the other kinds can[].sensor is the "
    "sensor the receiver assigns to the base id (CanDecoder(layout, sensor=...)), not on the wire.",
    "vector (since 1.2): serial type 0x06; on CAN the 8 messages of the Vector block "
    "(base_id = the vector base id, E2E DataID 0x20 + offset); acceleration_nms2, sigma and "
    "correlation are [x, y, z] / [xy, yz, zx] lists, correlation in counts of 1/32767, "
    "isolated_sensor null when the ISOLATED flag (0x10) is clear.",
]

_F32 = struct.Struct("<f")
I32_MIN, I32_MAX = -(2**31), 2**31 - 1
V, SAT, FAULT = SampleStatus.VALID, SampleStatus.SATURATED, SampleStatus.SENSOR_FAULT


def _fields(frame: Frame) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(frame):
        value = getattr(frame, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
        if isinstance(value, tuple) and value and isinstance(value[0], float):
            out[f.name] = [_F32.unpack(_F32.pack(x))[0] for x in value]  # float32 on the wire
        elif isinstance(value, int) and not isinstance(value, bool):
            out[f.name] = int(value)  # IntFlag -> plain int for JSON
        elif isinstance(value, float):
            out[f.name] = _F32.unpack(_F32.pack(value))[0]  # the value the wire carries
    return out


def frame_from_vector(vector: dict[str, Any]) -> Frame:
    """The frame object a vector describes."""
    fields = dict(vector["fields"])
    for name, value in fields.items():
        if isinstance(value, list):  # angles; a vector's xyz triples
            fields[name] = tuple(value)
    return KINDS[vector["kind"]](**fields)


def _serial_frames() -> list[tuple[str, Frame]]:
    ramp = tuple((k * 7_919_993) % (2**32) - 2**31 for k in range(MAX_SERIAL_SAMPLES))
    return [
        ("info_default_boot", DeviceInfo(0x00C0FFEE, flags=InfoFlags.BOOT)),
        # protocol major stays 1: a DeviceInfo of another major is dropped (SPEC §8)
        ("info_extremes", DeviceInfo(0xFFFFFFFF, 0xFFFFFFFF, 0xFFFFFFFF, 0xFF,
                                     InfoFlags.REPLY, 0xFFFFFFFF, 1, 0xFF)),  # fmt: skip
        ("samples_one_timed", SampleBlock(0, (1,), V, device_time_us=123_456_789)),
        ("samples_extremes", SampleBlock(0xFFFFFFF0, (I32_MIN, I32_MAX, 0, -1), V | SAT)),
        ("samples_fault", SampleBlock(42, (1000, -1000, 2_000_000_000), FAULT, 0xFFFFFFFF)),
        ("samples_densest", SampleBlock(1_000_000, ramp, V, device_time_us=100)),
        ("output_tracking", Output(7, 123_456, 9_806_650_123, 2.5e-8, 0.0125,
                                   OutputFlags.TRACKING)),
        ("output_extremes", Output(0xFFFFFFFF, 0xFFFFFFFF, -(2**63), -0.0, 3.4028234663852886e38,
                                   OutputFlags.FAULT | OutputFlags.GAP_DEGRADED)),  # fmt: skip
        ("output_warming", Output(0, 0, 0, 1.0, 0.0, OutputFlags.WARMING_UP)),
        # 1.1: MODEL_MISMATCH (bit 4) on a tracking and on a degraded, faulted window
        ("output_mismatch", Output(8, 123_457, 9_806_712_345, 2.5e-8, 0.0125,
                                   OutputFlags.TRACKING | OutputFlags.MODEL_MISMATCH)),
        ("output_mismatch_all_flags", Output(9, 0xFFFFFFFF, -1, 7.5e-6, 0.5,
                                             OutputFlags.GAP_DEGRADED | OutputFlags.FAULT
                                             | OutputFlags.MODEL_MISMATCH)),
        ("health_tracking", Health(HealthState.TRACKING, 3600, 2, 1, 3, 17, 1, 0)),
        ("health_max", Health(HealthState.FAULT, *([0xFFFFFFFF] * 7))),
        # 1.1: the mismatched-window counter appended at payload offset 32 (36 bytes)
        ("health_mismatch", Health(HealthState.TRACKING, 3600, 2, 1, 3, 17, 1, 0, 42)),
        ("health_mismatch_zero", Health(HealthState.WARMING_UP, windows_mismatch=0)),
        ("health_mismatch_max", Health(HealthState.FAULT, *([0xFFFFFFFF] * 8))),
        ("request_info", Request()),
        # 1.2: several sensors on one link (type 0x40 | type, sensor id in header byte 3)
        ("info_sensor3_boot", DeviceInfo(0x00C0FFEE, flags=InfoFlags.BOOT, sensor=3)),
        ("info_sensor255", DeviceInfo(0x12345678, 1_000_000, 2_000_000, 1, InfoFlags.REPLY,
                                      70_000, sensor=255)),  # fmt: skip
        ("samples_sensor1", SampleBlock(42, (1000, -1000, 2_000_000_000), V, 0xFFFFFFFF, 1)),
        ("samples_sensor2_untimed", SampleBlock(7, (I32_MIN, I32_MAX), V | SAT, None, 2)),
        ("output_sensor2", Output(7, 123_456, 9_806_650_123, 2.5e-8, 0.0125,
                                  OutputFlags.TRACKING, sensor=2)),
        ("output_sensor15_mismatch", Output(8, 1, -5, 1e-3, 0.5, OutputFlags.GAP_DEGRADED
                                            | OutputFlags.MODEL_MISMATCH, sensor=15)),
        ("health_sensor1", Health(HealthState.TRACKING, 3600, 2, 1, 3, 17, 1, 0, 42, sensor=1)),
        ("health_sensor4_no_counter", Health(HealthState.DEGRADED, 9, sensor=4)),
        ("request_sensor5", Request(sensor=5)),
        # 1.2: the Vector frame (type 0x06)
        ("vector_four_sensors_isolated", VectorFrame(
            12, 123_456, (1_234_567, -2_345_678, 9_806_650_123), (2.5e-8, 3.5e-8, 1.25e-8),
            (5461, -21845, 0), 4.75e-7, 0b1111, 0, 2,
            VectorFlags.PARITY_FAULT | VectorFlags.ISOLATED)),
        ("vector_three_sensors", VectorFrame(
            0, 0, (0, 0, -9_806_650_000), (1e-6, 1e-6, 2e-6), (32767, -32767, 16384), 0.0,
            0b0000_0111_0000_0000, 8)),
        ("vector_extremes", VectorFrame(
            0xFFFFFFFF, 0xFFFFFFFF, (-(2**63), 2**63 - 1, -1), (-0.0, 3.4028234663852886e38, 0.0),
            (-32767, 32767, -1), 1.0, 0xFFFF, 255, 15,
            VectorFlags.DEGRADED | VectorFlags.FAULT | VectorFlags.MODEL_MISMATCH
            | VectorFlags.PARITY_FAULT | VectorFlags.ISOLATED)),
    ]  # fmt: skip


def _can_cases() -> list[tuple[str, Frame, int, bool, CanLayout]]:
    std, ext = CanLayout(), CanLayout(0x18FF_0000, extended_id=True)
    s2, vec = CanLayout(sensor_base_id(2)), DEFAULT_VECTOR_LAYOUT
    vext = CanLayout(0x18FF_0100, extended_id=True)
    return [
        ("can_sample_classic", SampleBlock(65535, (-123_456_789,), V), 5, False, std),
        ("can_samples_classic_x3", SampleBlock(65534, (1, -1, I32_MAX), V | SAT), 14, False, std),
        ("can_samples_fd_full", SampleBlock(0xFFFF, tuple(range(-7, 7)), V), 15, True, std),
        ("can_samples_fd_partial", SampleBlock(300, (I32_MIN, 5, 6, 7, I32_MAX), FAULT), 0, True,
         std),
        ("can_samples_fd_x2", SampleBlock(10, tuple(range(1, CAN_FD_SAMPLES + 4)), V), 3, True,
         std),
        ("can_info_boot", DeviceInfo(0x00C0FFEE, flags=InfoFlags.BOOT), 0, False, std),
        ("can_info_reply", DeviceInfo(0x00C0FFEE, flags=InfoFlags.REPLY, next_sample_index=70000),
         9, False, std),
        ("can_output_tracking", Output(7, 123_456, 9_806_650_123, 2.5e-8, 0.0125,
                                       OutputFlags.TRACKING), 1, False, std),
        ("can_output_extremes", Output(0xFFFF, 0xFFFF, -(2**47), 1.0, 2.0,
                                       OutputFlags.WARMING_UP | OutputFlags.FAULT), 15, False,
         std),
        ("can_output_extended_id", Output(1, 2, 2**47 - 1, 0.5, 0.25, 0), 2, False, ext),
        ("can_output_saturated", Output(3, 4, -(2**50), 0.5, 0.25, OutputFlags.TRACKING), 4,
         False, std),
        ("can_output_mismatch", Output(8, 123_457, 9_806_712_345, 2.5e-8, 0.0125,
                                       OutputFlags.TRACKING | OutputFlags.MODEL_MISMATCH), 2,
         False, std),
        ("can_output_mismatch_saturated", Output(5, 6, 2**50, 1.5, 0.5,
                                                 OutputFlags.GAP_DEGRADED
                                                 | OutputFlags.MODEL_MISMATCH), 11, False, std),
        ("can_health", Health(HealthState.DEGRADED, 65535, 2, 3, 4, 5, 255, 1), 6, False, std),
        # 1.1: ART_HealthSamples.ModelPart = 1 and a third part, ART_HealthModel (0x0B)
        ("can_health_mismatch", Health(HealthState.TRACKING, 3600, 2, 1, 3, 17, 1, 0, 42), 7,
         False, std),
        ("can_health_mismatch_max", Health(HealthState.FAULT, *([0xFFFFFFFF] * 8)), 15, False,
         std),
        ("can_health_mismatch_extended_id", Health(HealthState.DEGRADED, 1, 0, 0, 2, 9, 0, 0,
                                                   70_000), 0, False, ext),
        ("can_request", Request(), 0, False, std),
        # 1.2: sensor 2 on its own base id 0x120 (the id is the sensor; DeviceInfo says it too)
        ("can_info_sensor2", DeviceInfo(0x00C0FFEE, flags=InfoFlags.BOOT, sensor=2), 0, False,
         s2),
        ("can_samples_fd_sensor2", SampleBlock(500, (1, 2, 3), V, None, 2), 4, True, s2),
        ("can_output_sensor2", Output(7, 123_456, 9_806_650_123, 2.5e-8, 0.0125,
                                      OutputFlags.TRACKING, sensor=2), 1, False, s2),
        ("can_health_sensor2", Health(HealthState.TRACKING, 3600, 2, 1, 3, 17, 1, 0, 42,
                                      sensor=2), 7, False, s2),
        # 1.2: the Vector block (8 messages) on the vector base id
        ("can_vector_four_sensors_isolated", VectorFrame(
            12, 123_456, (1_234_567, -2_345_678, 9_806_650_123), (2.5e-8, 3.5e-8, 1.25e-8),
            (5461, -21845, 0), 4.75e-7, 0b1111, 0, 2,
            VectorFlags.PARITY_FAULT | VectorFlags.ISOLATED), 3, False, vec),
        ("can_vector_three_sensors", VectorFrame(
            0, 0, (0, 0, -9_806_650_000), (1e-6, 1e-6, 2e-6), (32767, -32767, 16384), 0.0,
            0b0000_0111_0000_0000, 8), 0, False, vec),
        ("can_vector_saturated", VectorFrame(
            70_000, 0xFFFF, (2**50, -(2**47), 2**47 - 1), (1.0, 2.0, 3.0), (-1, 0, 1), 0.5, 0xFFFF,
            15, 15, VectorFlags.DEGRADED | VectorFlags.ISOLATED), 15, False, vec),
        ("can_vector_extended_id", VectorFrame(
            1, 2, (3, 4, 5), (0.5, 0.25, 0.125), (0, 0, 0), 0.0, 0b111, 0), 9, False, vext),
    ]  # fmt: skip


def build_vectors() -> dict[str, Any]:
    """All golden vectors as a JSON-ready dict."""
    check = CRC_CHECK_VALUES
    crc_inputs = [b"123456789", b"", b"\x00", b"\xff" * 4, bytes(range(64))]
    crc = [
        {
            "input_hex": data.hex(),
            "crc16_ccitt_false": crc16_ccitt_false(data),
            "crc32c": crc32c(data),
            "crc8_autosar": crc8_autosar(data),
        }
        for data in crc_inputs
    ]
    serial = [
        {"name": name, "kind": _KIND_OF[type(f)], "fields": _fields(f),
         "hex": encode_serial(f).hex()}
        for name, f in _serial_frames()
    ]  # fmt: skip
    can = []
    for name, frame, counter, fd, layout in _can_cases():
        frames = encode_can(frame, counter, layout, fd)
        sensor = getattr(frame, "sensor", 0)
        if type(frame) is VectorFrame:
            decoder: CanDecoder = CanVectorDecoder(layout)
        else:
            decoder = CanDecoder(layout, sensor=0 if type(frame) is DeviceInfo else sensor)
        decoded = [item for f in frames for item in decoder.feed(f)]
        case = {
            "name": name, "kind": _KIND_OF[type(frame)], "fields": _fields(frame),
            "counter": counter, "fd": fd, "base_id": layout.base_id,
            "extended_id": layout.extended_id,
            "frames": [{"id": f.arbitration_id, "data": f.data.hex(), "fd": f.is_fd}
                       for f in frames],
            "decoded": [_fields(item) for item in decoded],
        }  # fmt: skip
        if sensor and type(frame) is not DeviceInfo:
            case["sensor"] = sensor  # the receiver's assignment of the base id (not on the wire)
        can.append(case)
    return {
        "protocol": f"{PROTOCOL_MAJOR}.{PROTOCOL_MINOR}",
        "note": "generated by tools/gen_protocol_vectors.py from firmware_protocol; do not edit",
        "_comment": CONVENTIONS,
        "crc_check_values": {name: value for name, (_, value) in check.items()},
        "crc": crc,
        "serial": serial,
        "can": can,
    }


def dump_vectors(vectors: dict[str, Any]) -> str:
    return json.dumps(vectors, indent=1) + "\n"


def load_vectors() -> dict[str, Any]:
    """The committed vectors.json."""
    return json.loads(VECTORS_FILE.read_text())


def load_previous_vectors() -> dict[str, Any]:
    """The golden vectors of protocol 1.0 (``vectors_1.0.json``, never regenerated)."""
    return json.loads(PREVIOUS_VECTORS_FILE.read_text())


def load_vectors_of(version: str) -> dict[str, Any]:
    """The frozen golden vectors of an earlier minor version ("1.0", "1.1")."""
    return json.loads(PREVIOUS_VERSIONS[version].read_text())
