"""The one registry of inputs (accel_rt.replay.inputs): python-can's readers by suffix, our
captures by content, sample files for calibrate; one sentence for what it does not know;
the ReplayInput protocol the engine reads inputs through; the capture record reader."""

from __future__ import annotations

import gzip
import struct

import can
import numpy as np
import pytest

from accel_rt.cli import main
from accel_rt.drivers.capture import (
    CAPTURE_MAGIC,
    FLUSH,
    LINK_LOST,
    LINK_RESTORED,
    PIECE,
    SKIPPED,
    SerialCapture,
    event_value,
    read_capture,
    scan_capture,
)
from accel_rt.replay import ReplayOptions, replay_file, synth
from accel_rt.replay.inputs import (
    CAN_LOG,
    CAPTURE,
    REPLAY_KINDS,
    SAMPLES,
    SERIAL_STREAM,
    InputBase,
    ReplayInput,
    ReplayInputError,
    identify,
    input_formats,
    open_replay_input,
)
from accel_rt.replay.logs import open_log
from accel_rt.replay.records import CALIBRATE_KINDS

# the suffixes python-can can both write and read here (.mf4 needs asammdf)
WRITABLE = sorted(set(can.io.MESSAGE_READERS) & set(can.io.logger.MESSAGE_WRITERS) - {".mf4"})


def _log(path, n=40):
    with can.Logger(str(path)) as log:
        for k in range(n):
            log.on_message_received(
                can.Message(timestamp=1000.0 + k * 1e-3, arbitration_id=0x100, data=bytes(8))
            )
    return path


def test_every_python_can_suffix_maps_to_its_reader():
    formats = input_formats()
    assert set(can.io.MESSAGE_READERS) <= set(formats)
    for suffix, reader in can.io.MESSAGE_READERS.items():
        f = formats[suffix]
        assert f.kind == CAN_LOG and f.can_reader is reader, suffix
        assert f.text == issubclass(reader, can.io.generic.TextIOMessageReader), suffix
    assert formats[".artcap"].kind == CAPTURE
    assert {formats[s].kind for s in (".npz", ".npy", ".txt", ".tsv", ".dat")} == {SAMPLES}


@pytest.mark.parametrize("suffix", WRITABLE)
def test_the_log_reader_is_the_registrys(tmp_path, suffix):
    p = _log(tmp_path / f"m{suffix}")
    fmt = identify(p)
    assert fmt.kind == CAN_LOG and fmt.can_reader is can.io.MESSAGE_READERS[suffix]
    reader = open_log(p)
    try:
        assert type(reader) is can.io.MESSAGE_READERS[suffix]
        assert len(list(reader)) == 40
    finally:
        reader.stop()


def test_unknown_suffix_is_one_sentence_naming_the_file_and_the_kinds(tmp_path):
    p = tmp_path / "rec.xyz"
    p.write_bytes(b"hello")
    with pytest.raises(ReplayInputError) as e:
        identify(p)
    text = str(e.value)
    assert "\n" not in text and text.startswith("rec.xyz: unknown log format '.xyz'")
    assert "accel-rt captures (.artcap)" in text
    for suffix in can.io.MESSAGE_READERS:
        assert suffix in text
    # calibrate's kinds: the sample tables too; its default reads any other file as bytes
    with pytest.raises(ReplayInputError) as e:
        identify(p, CALIBRATE_KINDS - {SERIAL_STREAM}, reader="calibrate")
    assert "calibrate reads" in str(e.value) and ".npz" in str(e.value)
    assert identify(p, CALIBRATE_KINDS, default=SERIAL_STREAM).kind == SERIAL_STREAM


def test_content_before_suffix(tmp_path):
    cap = tmp_path / "renamed.bin"
    cap.write_bytes(CAPTURE_MAGIC + struct.pack("<HH", 1, 0))
    assert identify(cap).kind == CAPTURE
    bad = tmp_path / "bad.artcap"
    bad.write_bytes(b"nope")
    with pytest.raises(ReplayInputError, match="not an accel-rt serial capture"):
        identify(bad)
    # a .csv: python-can's log by its header, else (for calibrate) a table of samples
    log = _log(tmp_path / "m.csv")
    table = tmp_path / "t.csv"
    table.write_text("time,angle\n0,0.1\n0.001,0.2\n")
    assert identify(log, CALIBRATE_KINDS).kind == CAN_LOG
    assert identify(table, CALIBRATE_KINDS).kind == SAMPLES
    assert identify(table, REPLAY_KINDS).kind == CAN_LOG  # replay: python-can judges it
    gz = tmp_path / "m.csv.gz"
    gz.write_bytes(gzip.compress(log.read_bytes()))
    fmt = identify(gz, CALIBRATE_KINDS)
    assert fmt.kind == CAN_LOG and fmt.compressed


@pytest.mark.parametrize(
    "name,words",
    [
        ("r.npz", "a NumPy archive, which replay does not read"),
        ("r.mf4.gz", "python-can cannot read a gzip-compressed .mf4 file"),
        ("r.db.gz", "python-can cannot read a gzip-compressed .db file"),
        ("r.npz.gz", "a gzip-compressed .npz file is not read"),
    ],
)
def test_kinds_a_reader_does_not_read_are_one_sentence(tmp_path, name, words, capsys):
    p = tmp_path / name
    p.write_bytes(b"\x1f\x8b\x08" + bytes(20))
    with pytest.raises(ReplayInputError, match=words):
        identify(p)
    assert main(["replay", str(p)]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and name in err[0] and words in err[0], err


def test_inputs_implement_the_protocol(tmp_path):
    counts, dt = synth.angles(1200, seed=3)
    blf = tmp_path / "c.blf"
    synth.write_can_capture(blf, synth.frames(counts, dt, 1, mask=0xFFFF))
    cap = tmp_path / "c.artcap"
    synth.write_serial_capture(cap, synth.frames(counts, dt, 20))
    for p, kind in ((blf, "can"), (cap, "serial")):
        inp = open_replay_input(p)
        assert isinstance(inp, ReplayInput) and isinstance(inp, InputBase)
        assert inp.kind == kind and inp.paths == [p] and inp.defects == []
        n = sum(len(items) for _, items in inp.batches())
        assert n > 0 and inp.frames_read > 0
    # the defaults of an input with the least: no timing arrays, no live decoder, …
    base = InputBase(tmp_path / "x")
    assert (
        base.timing_arrays(),
        base.live_decoder(),
        base.flushes_recorded,
        base.records_skipped,
        base.link_events,
        base.stimes,
    ) == (None, None, False, 0, 0, {})


def test_open_replay_input_is_a_plain_function_of_a_path(tmp_path):
    """What a fleet replay's worker calls: path (and a layout) in, reader out; the result
    is the engine's own."""
    counts, dt = synth.angles(3000, seed=5)
    blf = tmp_path / "c.blf"
    synth.write_can_capture(blf, synth.frames(counts, dt, 1, mask=0xFFFF))
    inp = open_replay_input(str(blf))
    items = [it for _, batch in inp.batches() for it in batch]
    r = replay_file(blf, ReplayOptions(hop=50))
    assert r.summary["frames_read"] == inp.frames_read
    assert (
        sum(len(getattr(it, "angles", ())) for it in items) == r.summary["pipeline"]["samples_in"]
    )


def test_capture_records_read_through_one_reader(tmp_path):
    """read_capture, the scan's record reader and the event payloads decode what the
    writer wrote (the inverse of its packing)."""
    p = tmp_path / "c.artcap"
    cap = SerialCapture(p)
    chunks = [bytes([k]) * (k + 1) for k in range(50)]
    for k, c in enumerate(chunks[:20]):
        cap.put(100.0 + k, c)
    cap.put_event(120.0, LINK_LOST, "port vanished")
    cap.put_event(121.0, LINK_RESTORED)
    cap.put_event(121.5, SKIPPED, (3, 7))
    for k, c in enumerate(chunks[20:]):
        cap.put(122.0 + k, c)
    cap.put_event(200.0, FLUSH, 41)
    cap.close()
    data = p.read_bytes()
    s = scan_capture(data, p.name)
    assert [r for _, r in s.data_records(data)] == chunks
    assert list(read_capture(p)) == list(s.data_records(data))
    stream, ends = s.data_stream(data, 5, 9)
    assert (
        stream == b"".join(chunks[5:9])
        and ends.tolist() == np.cumsum([len(c) for c in chunks[5:9]]).tolist()
    )
    got = [(e.before, e.kind, e.value) for e in s.events]
    assert got == [
        (0, PIECE, (0, "c.artcap")),
        (20, LINK_LOST, "port vanished"),
        (20, LINK_RESTORED, ""),
        (20, SKIPPED, (3, 7)),
        (50, FLUSH, 41),
    ]
    assert event_value(SKIPPED, b"\x00" * 15) is None  # too short for its kind
