"""Sources and sinks: serial, CAN, DBC-described third-party frames, capture files.

SerialSource(url)                  pyserial serial_for_url, read(in_waiting or 1)
CanSource(bus_factory, layout, fd) python-can, hardware filters for the sensor ids
DbcSource(bus_factory, dbc, message, angle_signal, counter_signal)
SerialPublisher, CanPublisher      Output/Health frames to serial or CAN
CsvSink, JsonLinesSink, StatusLine human sinks
SerialCapture, CanCapture          lossless raw capture with rotation; read_capture
"""

from .can_source import CanSource, protocol_filters
from .capture import CanCapture, SerialCapture, open_capture, read_capture
from .dbc_source import DbcSource
from .serial_source import LinkError, SerialSource
from .sinks import CanPublisher, CsvSink, JsonLinesSink, SerialPublisher, StatusLine

__all__ = [
    "SerialSource",
    "CanSource",
    "DbcSource",
    "LinkError",
    "protocol_filters",
    "SerialPublisher",
    "CanPublisher",
    "CsvSink",
    "JsonLinesSink",
    "StatusLine",
    "SerialCapture",
    "CanCapture",
    "open_capture",
    "read_capture",
]
