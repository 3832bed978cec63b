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

HIL support (the *host* side, until the streaming runtime of issue 5 replaces it)
    ``run_host(endpoint, config, stop) -> HostResult`` — the one host function of the demo
    and the bench; ``score(truth, host, scenario, window)`` and ``format_report``.

Example::

    import threading
    from accel_rt.emulator import Emulator, SerialPty, load_scenario
    em = Emulator(load_scenario(None), SerialPty())
    print(em.transport.path)        # open it with pyserial
    em.run()
"""

from .device import LOST, Device, Unit
from .host import HostResult, InterimHost, run_host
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
from .scoring import account_faults, decode_outputs, format_report, score
from .transports import CanBusTransport, MemoryCan, MemorySerial, SerialPty, SlcanPty
from .truth import Truth, TruthData, load_truth

__all__ = [
    "LOST", "Device", "Unit", "HostResult", "InterimHost", "run_host", "Physics",
    "PhysicsBlock", "CanLink", "Emulator", "PacingReport", "SerialLink", "FAULT_KINDS",
    "FRAME_FAULTS", "FaultSpec", "Phase", "Scenario", "load_scenario", "scenario_from_dict",
    "account_faults", "decode_outputs", "format_report", "score", "CanBusTransport",
    "MemoryCan", "MemorySerial", "SerialPty", "SlcanPty", "Truth", "TruthData", "load_truth",
]  # fmt: skip
