"""The C reference header reproduces every golden vector and decodes them back."""

import shutil
import struct
import subprocess

import pytest

from firmware_protocol import C_HEADER_PATH
from firmware_protocol.vectors import load_previous_vectors, load_vectors, load_vectors_of

VECTORS = load_vectors()
PREVIOUS = load_previous_vectors()  # protocol 1.0: the C reference of 1.2 still reads them
C_DIR = C_HEADER_PATH.parent
CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


def f32_bits(x):
    return f"{struct.unpack('<I', struct.pack('<f', x))[0]:08x}"


@pytest.fixture(scope="module")
def c_driver(tmp_path_factory):
    if CC is None:
        pytest.skip("no C compiler (cc/gcc/clang) on PATH: C reference not checked")
    exe = tmp_path_factory.mktemp("c") / "test_vectors"
    cmd = [CC, "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-O1",
           f"-I{C_DIR}", str(C_DIR / "test_vectors.c"), "-o", str(exe)]  # fmt: skip
    subprocess.run(cmd, check=True, capture_output=True, text=True)

    def run(lines):
        out = subprocess.run(
            [str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True,
            check=True, timeout=30,
        )  # fmt: skip
        result = out.stdout.splitlines()
        assert len(result) == len(lines)
        return result

    return run


def info_args(f):
    return (f"{f['protocol_major']} {f['protocol_minor']} {f['sample_format']} {f['flags']} "
            f"{f['device_serial']} {f['sample_interval_ns']} {f['angle_lsb_frad']} "
            f"{f['next_sample_index']} {f.get('sensor', 0)}")  # fmt: skip


def output_line(f, sensor=None):
    """The C driver's Output line; ``sensor``: what the C decoder reports (CAN: 0, the base
    id is the sensor), default the vector's own (absent before 1.2: 0)."""
    sensor = f.get("sensor", 0) if sensor is None else sensor
    return (f"{f['sequence']} {f['sample_index']} {f['acceleration_nms2']} "
            f"{f32_bits(f['sigma'])} {f32_bits(f['amplitude'])} {f['flags']} {sensor}")  # fmt: skip


def health_line(f, sensor=None):
    keys = ("state", "frames_ok", "crc_failures", "resyncs", "gaps", "samples_lost",
            "duplicates", "resets")  # fmt: skip
    mismatch = f.get("windows_mismatch")  # absent in 1.0 vectors; None: not carried
    sensor = f.get("sensor", 0) if sensor is None else sensor
    return (" ".join(str(f[k]) for k in keys) + f" {'-' if mismatch is None else mismatch}"
            f" {sensor}")  # fmt: skip


def vector_line(f):
    iso = "-" if f["isolated_sensor"] is None else str(f["isolated_sensor"])
    return " ".join(
        [str(f["sequence"]), str(f["sample_index"]), *map(str, f["acceleration_nms2"]),
         *map(f32_bits, f["sigma"]), *map(str, f["correlation"]), str(f["flags"]), iso,
         f32_bits(f["parity_norm"]), str(f["sensor_mask"]), str(f["reference_sensor"])]
    )  # fmt: skip


def test_c_crcs(c_driver):
    lines = [f"crc {v['input_hex'] or '-'}" for v in VECTORS["crc"]]
    expect = [f"{v['crc16_ccitt_false']:04x} {v['crc32c']:08x} {v['crc8_autosar']:02x}"
              for v in VECTORS["crc"]]  # fmt: skip
    assert c_driver(lines) == expect


def serial_cases(vectors=VECTORS):
    """(command line, expected output) for every serial vector."""
    for v in vectors["serial"]:
        f = v["fields"]
        if v["kind"] == "device_info":
            yield v["name"], f"s_info {info_args(f)}", v["hex"]
        elif v["kind"] == "samples":
            t = f["device_time_us"]
            cmd = (f"s_samples {f.get('sensor', 0)} {f['first_index']} {f['status']} "
                   f"{int(t is not None)} {t or 0} {len(f['angles'])} "
                   + " ".join(map(str, f["angles"])))  # fmt: skip
            yield v["name"], cmd, v["hex"]
        elif v["kind"] == "output":
            yield v["name"], f"s_output {v['hex']}", output_line(f)
        elif v["kind"] == "health":
            yield v["name"], f"s_health {v['hex']}", health_line(f)
        elif v["kind"] == "request":
            yield v["name"], f"s_request {v['hex']}", f"{f['command']} {f.get('sensor', 0)}"
        elif v["kind"] == "vector":
            yield v["name"], f"s_vector {v['hex']}", vector_line(f)
            yield v["name"] + "[enc]", f"s_vector_enc {vector_line(f)}", v["hex"]


def can_cases(vectors=VECTORS):
    for v in vectors["can"]:
        f, data = v["fields"], [fr["data"] for fr in v["frames"]]
        decoded = v["decoded"]
        if v["kind"] == "samples":
            # one C call per CAN message: counter advances by one per message
            for k, d in enumerate(decoded):
                counter = (v["counter"] + k) & 0x0F
                if v["fd"]:
                    cmd = (f"c_samples_fd {counter} {d['first_index']} {d['status']} "
                           f"{len(d['angles'])} " + " ".join(map(str, d["angles"])))  # fmt: skip
                else:
                    cmd = f"c_sample {counter} {d['first_index']} {d['status']} {d['angles'][0]}"
                yield f"{v['name']}[{k}]", cmd, data[k]
        elif v["kind"] == "device_info":
            yield v["name"], f"c_info {v['counter']} {info_args(f)}", " ".join(data)
        elif v["kind"] == "output":
            yield v["name"], "c_output " + " ".join(data), output_line(decoded[0], 0)
        elif v["kind"] == "health":
            yield v["name"], "c_health " + " ".join(data), health_line(decoded[0], 0)
        elif v["kind"] == "request":
            yield v["name"], "c_request " + data[0], f"{decoded[0]['command']} 0"
        elif v["kind"] == "vector":
            yield v["name"], "c_vector " + " ".join(data), vector_line(decoded[0])
            # the C encoder from the fields (its own saturation) gives the same 8 payloads
            yield (v["name"] + "[enc]", f"c_vector_enc {v['counter']} {vector_line(f)}",
                   " ".join(data))  # fmt: skip


@pytest.mark.parametrize("cases", [serial_cases, can_cases], ids=["serial", "can"])
def test_c_reproduces_every_vector(c_driver, cases):
    names, lines, expect = zip(*cases(), strict=True)
    got = c_driver(list(lines))
    mismatches = [(n, g, e) for n, g, e in zip(names, got, expect, strict=True) if g != e]
    assert not mismatches
    assert len(names) >= 12


@pytest.mark.parametrize("version", ["1.0", "1.1"])
@pytest.mark.parametrize("cases", [serial_cases, can_cases], ids=["serial", "can"])
def test_c_reproduces_every_previous_minor_vector(c_driver, cases, version):
    """The 1.0 and 1.1 vectors, encoded and decoded by the 1.2 header (1.0: no counter, "-";
    every one of them sensor 0)."""
    names, lines, expect = zip(*cases(load_vectors_of(version)), strict=True)
    got = c_driver(list(lines))
    assert [(n, g) for n, g, e in zip(names, got, expect, strict=True) if g != e] == []


def test_c_rejects_corrupted_output(c_driver):
    v = next(v for v in VECTORS["serial"] if v["kind"] == "output")
    raw = bytearray.fromhex(v["hex"])
    raw[12] ^= 0x01
    cv = next(v for v in VECTORS["can"] if v["kind"] == "output")
    parts = [bytearray.fromhex(fr["data"]) for fr in cv["frames"]]
    parts[1][3] ^= 0x80
    got = c_driver([f"s_output {raw.hex()}", "c_output " + " ".join(p.hex() for p in parts)])
    assert got == ["ERR -5", "ERR -5"]


def test_c_encoders_reject_what_can_cannot_carry(c_driver):
    """SPEC §4: SampleFormat has 4 bits on CAN (formats >= 16 cannot be sent: ART_E_RANGE);
    an FD sample message needs SampleCount 1..14 (n = 0 encodes nothing, n > 14 uses 14)."""
    fourteen = " ".join(str(k) for k in range(15))
    got = c_driver([
        "c_info 0 1 0 16 0 1 100000 1000000 0",
        "c_info 0 1 0 15 0 1 100000 1000000 0",
        "c_samples_fd 0 0 1 0",
        f"c_samples_fd 0 0 1 15 {fourteen}",
    ])  # fmt: skip
    assert got[0] == "ERR -8"
    assert not got[1].startswith("ERR")
    assert got[2] == "ERR 0"
    assert bytes.fromhex(got[3])[4] == 14


def test_c_health_model_part_rules(c_driver):
    """SPEC §4 (1.1): with ModelPart set, the three-part call needs ART_HealthModel (none:
    ART_E_SHORT; another counter: ART_E_COUNTER; a flipped bit: ART_E_CRC); the two-part
    call of 1.0 (art_can_decode_health) reads the same Health without the counter."""
    from firmware_protocol import Health, encode_can

    link, samples, model = (f.data.hex() for f in encode_can(Health(2, 1, 2, 3, 4, 5, 6, 7, 42), 5))
    other = encode_can(Health(2, 1, 2, 3, 4, 5, 6, 7, 42), 6)[2].data.hex()
    bad = bytearray.fromhex(model)
    bad[3] ^= 0x01
    got = c_driver([
        f"c_health {link} {samples} {model}",
        f"c_health {link} {samples}",
        f"c_health {link} {samples} {other}",
        f"c_health {link} {samples} {bad.hex()}",
        f"c_health2 {link} {samples}",
    ])  # fmt: skip
    assert got == ["2 1 2 3 4 5 6 7 42 0", "ERR -1", "ERR -7", "ERR -5", "2 1 2 3 4 5 6 7 - 0"]


def test_c_vector_rejects_corruption_and_invalid_values(c_driver):
    """1.2: a flipped bit fails the CRC (serial CRC-32C, CAN E2E with DataID 0x20 + offset);
    a correlation of -32768 is ART_E_LENGTH; parts of two counters ART_E_COUNTER; a sensor
    Request is read with its sensor id."""
    from firmware_protocol import (
        DEFAULT_VECTOR_LAYOUT,
        Request,
        VectorFlags,
        VectorFrame,
        crc32c,
        encode_can,
        encode_serial,
    )

    v = VectorFrame(1, 2, (3, 4, 5), (0.5, 0.25, 0.125), (1, 2, 3), 0.0, 7, 0, 1,
                    VectorFlags.ISOLATED)  # fmt: skip
    raw = bytearray(encode_serial(v))
    flipped = bytearray(raw)
    flipped[20] ^= 0x04
    invalid = bytearray(raw)
    invalid[8 + 44 : 8 + 46] = b"\x00\x80"
    invalid[-4:] = crc32c(bytes(invalid[:-4])).to_bytes(4, "little")
    parts = [m.data.hex() for m in encode_can(v, 3, DEFAULT_VECTOR_LAYOUT)]
    other = [m.data.hex() for m in encode_can(v, 4, DEFAULT_VECTOR_LAYOUT)]
    bad = bytearray.fromhex(parts[7])
    bad[7] ^= 0x01
    got = c_driver([
        f"s_vector {flipped.hex()}",
        f"s_vector {invalid.hex()}",
        "c_vector " + " ".join(parts[:7] + [bad.hex()]),
        "c_vector " + " ".join(parts[:7] + [other[7]]),
        f"s_request {encode_serial(Request(1, 9)).hex()}",
    ])  # fmt: skip
    assert got == ["ERR -5", "ERR -4", "ERR -5", "ERR -7", "1 9"]
