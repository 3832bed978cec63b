"""What N emulated sensors on one link cost the emulator, and how well it keeps time.

1. Generation (physics + framing, no I/O, pacing "fast" into memory): samples per second
   of CPU for 1 and N sensors, in the same run (the machine's speed varies with load).
2. Real time over a serial pty read by a pyserial host thread: N sensors at RATE Hz for
   S seconds: achieved per-sensor rate, the sender's lateness p50/p99/max, the emulator
   process's CPU (user + system, all threads, the host reader included), samples decoded
   per sensor against the truth.

    python tools/bench_emulate_sensors.py [--sensors 3] [--rate 1000] [--seconds 10]
"""

from __future__ import annotations

import argparse
import os
import resource
import threading
import time

import serial

from accel_rt.emulator import Emulator, MemorySerial, SerialPty, Truth, scenario_from_dict
from firmware_protocol import SampleBlock, SerialDecoder


def _scenario(n: int, rate: float, seconds: float):
    per = 10 if rate <= 2000 else 20
    return scenario_from_dict(
        {
            "scenario": {"duration": seconds, "seed": 1},
            "config": {"instrument": {"delta0": 1.0 / rate}, "estimator": {"window": 300}},
            "device": {"samples_per_frame": per},
            "sensors": {"count": n},
        }
    )


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def generation(n: int, rate: float, seconds: float) -> float:
    sc = _scenario(n, rate, seconds)
    c0 = _cpu()
    Emulator(sc, MemorySerial(), pacing="fast", wait_for_host=0).run()
    return n * seconds * rate / (_cpu() - c0)


def realtime(n: int, rate: float, seconds: float) -> dict:
    sc = _scenario(n, rate, seconds)
    tr = SerialPty()
    em = Emulator(sc, tr, truth=Truth(sc))
    box = {}
    th = threading.Thread(target=lambda: box.update(rep=em.run()), daemon=True)
    th.start()
    port = serial.Serial(tr.path, timeout=0.05)
    dec = SerialDecoder()
    got = [0] * n
    c0, w0 = _cpu(), time.monotonic()
    while th.is_alive():
        for f in dec.feed(port.read(65536)):
            if isinstance(f, SampleBlock):
                got[f.sensor] += f.count
    for f in dec.feed(port.read(65536)):
        if isinstance(f, SampleBlock):
            got[f.sensor] += f.count
    cpu, wall = _cpu() - c0, time.monotonic() - w0
    port.close()
    tr.close()
    rep = box["rep"]
    j = rep.jitter()
    return dict(
        rate=rep.achieved_rate,
        p50=j["p50"],
        p99=j["p99"],
        max=j["max"],
        cpu=cpu / wall,
        decoded=got,
        sent=[s["samples_sent"] for s in rep.sensors],
        bad_crc=dec.stats.bad_crc,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sensors", type=int, default=3)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f}, {os.cpu_count()} cores")
    g1 = generation(1, a.rate, a.seconds)
    gn = generation(a.sensors, a.rate, a.seconds)
    print(
        f"generation: 1 sensor {g1:,.0f} samples/s of CPU; {a.sensors} sensors "
        f"{gn:,.0f} samples/s of CPU ({a.sensors} × {a.rate:g} Hz real time needs "
        f"{a.sensors * a.rate / gn * 100:.1f} % of a core)"
    )
    for n in (1, a.sensors):
        r = realtime(n, a.rate, a.seconds)
        print(
            f"real time, {n} sensor(s) × {a.rate:g} Hz over a serial pty for {a.seconds:g} s: "
            f"rate {r['rate']:.3f}/s per sensor, lateness p50 {r['p50'] * 1e6:.0f} µs, "
            f"p99 {r['p99'] * 1e6:.0f} µs, max {r['max'] * 1e3:.1f} ms; process CPU "
            f"{r['cpu'] * 100:.0f} % of a core (emulator + pyserial reader); decoded "
            f"{r['decoded']} of {r['sent']} samples, {r['bad_crc']} CRC errors"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
