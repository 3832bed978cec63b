"""accel-rt: real-time ML/GLS identification of a pendulous accelerometer."""

__version__ = "0.1.0"
