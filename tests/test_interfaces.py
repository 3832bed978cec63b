"""The declared seams (accel_rt.interfaces): every driver, sink, capture and transport
satisfies its protocol, and the bases' optional parts are what the runtime relies on."""

from __future__ import annotations

from accel_rt.config import DEFAULT
from accel_rt.drivers import (
    CanPublisher,
    CanSource,
    CsvSink,
    JsonLinesSink,
    SerialCapture,
    SerialPublisher,
    SerialSource,
    StatusLine,
)
from accel_rt.emulator import MemoryCan, MemorySerial, SerialPty
from accel_rt.interfaces import (
    Capture,
    Sink,
    SinkBase,
    Source,
    SourceBase,
    Transport,
    TransportBase,
)
from accel_rt.stream import Pipeline
from accel_rt.stream.runtime import Runtime
from firmware_protocol import HealthState


def test_drivers_sinks_captures_and_transports_satisfy_their_protocols(tmp_path):
    serial = SerialSource("loop://")
    can_src = CanSource(lambda: None)
    assert isinstance(serial, Source) and isinstance(can_src, Source)
    sinks = [
        CsvSink(tmp_path / "o.csv"),
        JsonLinesSink(tmp_path / "o.jsonl"),
        StatusLine(),
        SerialPublisher(serial),
        CanPublisher(can_src),
    ]
    try:
        assert all(isinstance(s, Sink) for s in sinks)
        assert SerialPublisher(serial).name == "serial:loop://"
    finally:
        for s in sinks:
            s.close()
    cap = SerialCapture(tmp_path / "c.artcap")
    try:
        assert isinstance(cap, Capture)
    finally:
        cap.close()
    pty = SerialPty()
    try:
        for tr in (MemorySerial(), MemoryCan(fd=True), pty):
            assert isinstance(tr, Transport), type(tr).__name__
    finally:
        pty.close()
    assert MemoryCan(fd=True).fd is True and MemorySerial().layout is None


def test_the_bases_optional_parts_do_nothing():
    src, sink, tr = SourceBase(), SinkBase(), TransportBase()
    assert src.flush_decoder() == [] and src.decoder_buffered() == 0
    assert src.reset_decoder() is None and src.request_info() is None
    assert src.bytes_in is None  # no receive count: no stall is ever said
    assert "the source" in src.stall_text("silent", 5, 5)
    assert sink.stats() is None and sink.errors == 0 and sink.on_error is None
    assert tr.fd is None and tr.layout is None and tr.wire_size(b"abc") == 3
    assert tr.wire_size([1, 2]) == 2 and tr.drain(0.0) is None


def test_a_runtime_of_minimal_parts_ticks_and_reports():
    """A source and a sink that implement only the required parts over the bases: the
    runtime's health tick, DeviceInfo requests and info() need nothing more."""

    class Src(SourceBase):
        index_bits, kind = 32, "serial"
        requests = 0

        def request_info(self):
            self.requests += 1

        def link_stats(self):
            return {"frames_ok": 0}

        def decoder_stats(self):
            return {}

    class Keep(SinkBase):
        def __init__(self):
            self.health_frames = []

        def health(self, frame, info):
            self.health_frames.append(frame)

    src, sink = Src(), Keep()
    rt = Runtime(src, Pipeline(DEFAULT.build_estimator()), [sink], log=lambda m: None)
    rt.health_tick(1.0)
    assert [f.state for f in sink.health_frames] == [int(HealthState.INIT)]
    assert src.requests == 1  # INIT: the DeviceInfo is asked for
    info = rt.info()
    assert "bytes_in" not in info and info["publish_errors"] == 0
    assert info["outputs_written"] == [] and info["stall"] is None
    rt.handle([("restored", 1.0, None)], 1.0)
    assert src.requests == 2 and rt.pipeline.stats.restarts_link == 1
