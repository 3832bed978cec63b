"""The device side: an emulated pendulous accelerometer on real transports, with faults.

Physics from :mod:`accel_rt.sim` (the exact nonlinear damped pendulum about a moving
equilibrium), frames from :mod:`firmware_protocol`, sent over a pseudo-terminal (serial),
slcan on a pseudo-terminal (a Lawicel USB-CAN adapter) or any python-can bus, paced in
real time against absolute deadlines or as fast as the transport accepts, with the faults
a real line has. Alongside, the :class:`Truth` of every sample and fault, for scoring.

API
    ``load_scenario(path, config) -> Scenario`` (TOML; format in :mod:`.scenario`);
    ``Physics(scenario).block(n) -> PhysicsBlock`` (truth + measured angle, vectorized);
    ``Device(scenario, max_per_unit).units()`` (frames + faults, no I/O);
    transports ``SerialPty(link=)``, ``SlcanPty(link=, fd=)``, ``CanBusTransport(bus)``,
    ``MemorySerial()``, ``MemoryCan()``;
    ``Emulator(scenario, transport, pacing="realtime"|"fast", truth=).run(stop) ->
    PacingReport`` (achieved rate, lateness percentiles);
    ``Truth`` / ``load_truth(path) -> TruthData`` (NPZ or CSV).

Scoring (the host is the streaming runtime, ``accel_rt.stream``)
    ``HostRecord`` (the runtime's published frames, their times, its summary);
    ``score(truth, record, scenario, window)``, ``format_report``, ``faults_accounted``;
    the demo (``accel-rt demo``) and the HIL bench (``tools/hil_bench.py``) use them.

Example::

    import threading
    from accel_rt.emulator import Emulator, SerialPty, load_scenario
    em = Emulator(load_scenario(None), SerialPty())
    print(em.transport.path)        # open it with pyserial
    em.run()
"""

from .device import LOST, Device, Unit
from .physics import Physics, PhysicsBlock
from .runner import CanLink, Emulator, PacingReport, SerialLink
from .scenario import (
    FAULT_KINDS,
    FRAME_FAULTS,
    FaultSpec,
    Phase,
    Scenario,
    load_scenario,
    scenario_from_dict,
)
from .scoring import (
    HostRecord,
    RecordingSink,
    account_faults,
    decode_outputs,
    faults_accounted,
    format_report,
    map_slots,
    score,
)
from .transports import CanBusTransport, MemoryCan, MemorySerial, SerialPty, SlcanPty, raw_pty
from .truth import Truth, TruthData, load_truth

__all__ = [
    "LOST", "Device", "Unit", "HostRecord", "RecordingSink", "faults_accounted", "map_slots",
    "Physics",
    "PhysicsBlock", "CanLink", "Emulator", "PacingReport", "SerialLink", "FAULT_KINDS",
    "FRAME_FAULTS", "FaultSpec", "Phase", "Scenario", "load_scenario", "scenario_from_dict",
    "account_faults", "decode_outputs", "format_report", "score", "CanBusTransport",
    "MemoryCan", "MemorySerial", "SerialPty", "SlcanPty", "Truth", "TruthData", "load_truth",
    "raw_pty",
]  # fmt: skip
