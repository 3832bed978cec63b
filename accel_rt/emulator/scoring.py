"""Scores the streaming runtime's outputs and counters against the emulator's truth.

The host is the real runtime (``accel_rt.stream.Runtime`` — ``accel-rt run`` or the
demo's in-process runtime); all the scoring needs from it is a :class:`HostRecord`: the
Output (and Health) frames it published, serial-encoded, with the host time each one was
published or received, and its counters (``Runtime.summary()`` / ``--summary-json``).

* outputs → truth samples: an Output's ``sample_index`` (the newest sample of its window,
  mod 2**bits: 32 on serial, 16 on CAN) is matched to the next truth slot with that wire
  index after the previous output's slot, so reboots (the index restarts) and 16-bit
  wrap-around need no host-side bookkeeping;
* accuracy per scenario phase: bias, RMS and max |error| of the published acceleration
  against the true acceleration averaged over each output's window, for TRACKING outputs
  whose window lies wholly inside the phase and holds no step or ramp corner
  (degraded outputs — GAP_DEGRADED / FAULT — are scored separately);
* latency from the sample an output belongs to (its window's newest sample, taken at
  ``mono0 + t`` on the shared monotonic clock) to the output frame: p50 / p99 / max;
* fault accounting: every injected fault, by kind, matched to what the host counted
  (samples lost, decoder rejections and discarded bytes, duplicates, resets, NO_DATA and
  output pauses for stalls, link failures and reconnects), plus the number of samples the
  host found missing against the number the device destroyed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from firmware_protocol import Health, HealthState, OutputFlags, SerialDecoder, encode_serial
from firmware_protocol import Output as OutputFrame

from ..interfaces import SinkBase
from .device import LOST
from .truth import TruthData

__all__ = [
    "HostRecord",
    "score",
    "format_report",
    "decode_outputs",
    "account_faults",
    "faults_accounted",
    "map_slots",
    "RecordingSink",
]

_DESTROYED = {
    LOST[k] for k in ("corrupted", "dropped", "disconnected", "stalled", "no_host", "in_flight")
}
_LINK_DOWN = {LOST[k] for k in ("disconnected", "in_flight", "no_host")}


def decode_outputs(wire: bytes) -> list[OutputFrame]:
    """The host's Output frames, decoded with firmware_protocol."""
    dec = SerialDecoder()
    return [f for f in [*dec.feed(wire), *dec.flush()] if isinstance(f, OutputFrame)]


@dataclass
class HostRecord:
    """What the host published and counted.

    ``output_wire``: its Output/Health frames, serial-encoded, in order; ``times``: the
    host monotonic time of each Output frame; ``health``: (time, Health) pairs;
    ``counters``: the runtime summary (flat; ``decoder`` holds the decoder's stats);
    ``index_bits``: 32 (serial source) or 16 (CAN source).
    """

    output_wire: bytes = b""
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    health: list = field(default_factory=list)
    counters: dict = field(default_factory=dict)
    decoder: dict = field(default_factory=dict)
    index_bits: int = 32

    @classmethod
    def from_chunks(cls, chunks, summary: dict, index_bits: int) -> HostRecord:
        """From (host time, bytes) chunks read off the publish port, and the summary."""
        dec = SerialDecoder()
        times, health, wire = [], [], []
        for t, data in chunks:
            wire.append(data)
            for f in dec.feed(data):
                if isinstance(f, OutputFrame):
                    times.append(t)
                elif isinstance(f, Health):
                    health.append((t, f))
        summary = dict(summary)
        decoder = summary.pop("decoder", {}) or {}
        return cls(
            b"".join(wire), np.asarray(times, dtype=float), health, summary, decoder, index_bits
        )

    @property
    def outputs(self) -> list[OutputFrame]:
        return decode_outputs(self.output_wire)


class RecordingSink(SinkBase):
    """A runtime sink that keeps what an in-process runtime publishes (the demo, tests):
    every Output/Health frame serial-encoded with its publish time; ``on_health(frame,
    info, sink)`` is called on every health period (the demo's live line)."""

    def __init__(self, on_health=None) -> None:
        self.chunks: list[tuple[float, bytes]] = []
        self.on_health = on_health
        self.last = None  # the latest batch of estimates

    def publish(self, frames, est, t_host) -> None:
        if frames:
            self.chunks.append((time.monotonic(), b"".join(encode_serial(f) for f in frames)))
            self.last = est

    def health(self, frame, info) -> None:
        self.chunks.append((time.monotonic(), encode_serial(frame)))
        if self.on_health is not None:
            self.on_health(frame, info, self)

    def record(self, summary: dict, index_bits: int) -> HostRecord:
        return HostRecord.from_chunks(self.chunks, summary, index_bits)


def map_slots(truth: TruthData, sample_index: np.ndarray, bits: int) -> np.ndarray:
    """Truth slot of each output's newest sample (-1: none): the next slot after the
    previous output's with the same wire index mod 2**bits."""
    a = truth.arrays
    mask = (1 << bits) - 1
    have = np.nonzero(a["index"] >= 0)[0]
    keys = a["index"][have] & mask
    order = np.argsort(keys, kind="stable")
    keys_sorted, slots_sorted = keys[order], have[order]
    lo = np.searchsorted(keys_sorted, sample_index & mask, "left")
    hi = np.searchsorted(keys_sorted, sample_index & mask, "right")
    out = np.full(sample_index.size, -1, dtype=np.int64)
    prev = -1
    for n in range(sample_index.size):
        cand = slots_sorted[lo[n] : hi[n]]
        j = int(np.searchsorted(cand, prev, "right"))
        if j < cand.size:
            prev = out[n] = int(cand[j])
    return out


def _stats(err: np.ndarray) -> dict:
    if err.size == 0:
        return {"n": 0}
    return {
        "n": int(err.size),
        "bias": float(err.mean()),
        "rms": float(np.sqrt(np.mean(err**2))),
        "max": float(np.max(np.abs(err))),
    }


def _pct(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"n": 0}
    return {
        "n": int(x.size),
        "p50": float(np.percentile(x, 50)),
        "p99": float(np.percentile(x, 99)),
        "max": float(x.max()),
    }


_SHOWN = (
    "state",
    "frames_ok",
    "crc_failures",
    "resyncs",
    "samples_in",
    "samples_used",
    "samples_invalid",
    "samples_before_info",
    "samples_behind",
    "gaps",
    "samples_lost",
    "gaps_masked",
    "duplicates",
    "out_of_order",
    "resets",
    "restarts",
    "windows",
    "windows_degraded",
    "windows_mismatch",
    "outputs",
    "outputs_clamped",
    "unsupported_version",
    "link_failures",
    "reconnects",
    "publish_errors",
)


def score(truth: TruthData, host: HostRecord, scenario, window: int) -> dict:
    """The bench report (a dict of plain numbers and lists)."""
    a = truth.arrays
    nslots = a["t"].size
    frames = host.outputs
    report: dict = {"scenario": scenario.name, "outputs": len(frames)}
    idx = np.array([f.sample_index for f in frames], dtype=np.int64)
    slots = map_slots(truth, idx, host.index_bits)
    t_out = np.asarray(host.times, dtype=float)
    report["output_frames_match"] = bool(
        t_out.size == len(frames) and int(host.counters.get("outputs", len(frames))) == len(frames)
    )
    if t_out.size != len(frames):
        t_out = np.full(len(frames), np.nan)
    flags = np.array([f.flags for f in frames], dtype=int)
    accel = np.array([f.acceleration for f in frames])
    sigma = np.array([f.sigma for f in frames])
    valid = (slots >= window - 1) & (slots < nslots)
    report["outputs_unmatched"] = int(np.sum(slots < 0))
    # estimates: TRACKING, or GAP_DEGRADED (the runtime sends masked-gap windows without
    # TRACKING), never WARMING_UP
    est_flags = int(OutputFlags.TRACKING | OutputFlags.GAP_DEGRADED)
    tracking = valid & ((flags & est_flags) != 0) & ((flags & OutputFlags.WARMING_UP) == 0)
    degraded = tracking & ((flags & (OutputFlags.GAP_DEGRADED | OutputFlags.FAULT)) != 0)
    clean = tracking & ~degraded
    # the estimand: the true acceleration averaged over the window
    csum = np.concatenate([[0.0], np.cumsum(a["acceleration"])])
    s_ok = np.where(valid, slots, window - 1)
    true_win = (csum[s_ok + 1] - csum[s_ok + 1 - window]) / window
    err = accel - true_win
    t_end = a["t"][np.clip(s_ok, 0, nslots - 1)]
    t_start = a["t"][np.clip(s_ok - window + 1, 0, nslots - 1)]
    cuts = sorted(
        {t for t, _ in scenario.profile.steps} | {t for r in scenario.profile.ramps for t in r[:2]}
    )
    straddle = np.zeros(slots.size, dtype=bool)
    for c in cuts:
        straddle |= (t_start < c) & (t_end >= c)
    # a kick inside a window breaks the constant-swing model of that window: scored apart
    kicked = np.zeros(slots.size, dtype=bool)
    for e in truth.events_of("kick"):
        kicked |= (t_start <= e["t"]) & (t_end >= e["t"])
    report["kicked"] = _stats(err[tracking & kicked & ~straddle])
    straddle_or_kick = straddle | kicked
    # a ramp's inside: the level moves within the window (the basis holds it constant)
    ramped = np.zeros(slots.size, dtype=bool)
    for r0, r1, _ in scenario.profile.ramps:
        ramped |= (t_start < r1) & (t_end > r0)
    report["consistency"] = _consistency(flags, tracking, kicked, straddle, ramped)
    phases = []
    for ph in scenario.scoring_phases():
        inside = (t_start >= ph.start) & (t_end < ph.end) & ~straddle_or_kick
        row = {
            "phase": ph.name,
            "start": ph.start,
            "end": ph.end,
            "clean": _stats(err[clean & inside]),
            "degraded": _stats(err[degraded & inside]),
        }
        phases.append(row)
    report["phases"] = phases
    report["all_clean"] = _stats(err[clean & ~straddle_or_kick])
    report["transition_outputs"] = int(np.sum(tracking & straddle))
    report["flags"] = {
        "warming_up": int(np.sum((flags & OutputFlags.WARMING_UP) != 0)),
        "estimates": int(np.sum(tracking)),
        "degraded": int(np.sum(degraded)),
        "gap_degraded": int(np.sum((flags & OutputFlags.GAP_DEGRADED) != 0)),
        "fault": int(np.sum((flags & OutputFlags.FAULT) != 0)),
    }
    sig = sigma[clean]
    report["sigma_reported"] = float(np.median(sig)) if sig.size else None
    # -- latency ---------------------------------------------------------------------------
    mono0 = truth.meta.get("mono0")
    pc = truth.meta.get("pacing", {})
    fast = pc.get("achieved_rate", 0) > 1.5 * pc.get("nominal_rate", np.inf)  # not real time
    if mono0 is not None and valid.any() and not fast and np.isfinite(t_out).all():
        sample_time = mono0 + a["t"][slots[valid]]
        report["latency"] = _pct(t_out[valid] - sample_time)
    report["counters"] = {k: host.counters[k] for k in _SHOWN if k in host.counters}
    report["decoder"] = {k: v for k, v in host.decoder.items() if v}
    report["faults"] = account_faults(truth, host, scenario, slots=slots, times=t_out)
    return report


def _consistency(flags, tracking, kicked, straddle, ramped) -> dict:
    """MODEL_MISMATCH against the truth: the windows holding a kick or a step (or a ramp
    corner) should be flagged (detection), the others not (false alarms); windows inside
    a ramp are counted apart (a slow ramp may be explained by the model within σ)."""
    flagged = tracking & ((flags & int(OutputFlags.MODEL_MISMATCH)) != 0)
    out = {}
    for name, sel in (
        ("kick", tracking & kicked),
        ("step", tracking & straddle & ~kicked),
        ("ramp", tracking & ramped & ~straddle & ~kicked),
    ):
        n = int(np.sum(sel))
        d = int(np.sum(flagged & sel))
        out[name] = {"windows": n, "flagged": d, "rate": d / n if n else None}
    quiet = tracking & ~(kicked | straddle | ramped)
    n = int(np.sum(quiet))
    fa = int(np.sum(flagged & quiet))
    out["clean"] = {"windows": n, "flagged": fa, "rate": fa / n if n else None}
    return out


def account_faults(truth: TruthData, host: HostRecord, scenario, *, slots=None, times=None) -> dict:
    """Per fault kind: injected, accounted, and how; plus the lost-sample count check.

    ``slots``/``times``: the outputs' truth slots and host times (from :func:`score`;
    computed here when not given)."""
    a = truth.arrays
    st, ep = a["status"], a["epoch"]
    idx = a["index"]
    c, dec = host.counters, host.decoder
    is_can = host.index_bits == 16
    if slots is None:
        frames = host.outputs
        slots = map_slots(
            truth, np.array([f.sample_index for f in frames], np.int64), host.index_bits
        )
        times = np.asarray(host.times, dtype=float)
    # samples the host can see missing: destroyed on a live link, with a sample of the same
    # epoch delivered before and after (a loss at the very end of an epoch is invisible)
    delivered = (st == LOST["sent"]) & (idx >= 0)
    first_recv = int(np.argmax(delivered)) if delivered.any() else st.size
    last_recv = {}
    for e in np.unique(ep[delivered]) if delivered.any() else []:
        last_recv[int(e)] = int(np.max(np.nonzero(delivered & (ep == e))[0]))
    destroyed = np.isin(st, list(_DESTROYED - _LINK_DOWN)) & (idx >= 0)
    where = np.nonzero(destroyed)[0]
    observable = np.array(
        [
            first_recv <= s < last_recv.get(int(e), -1)
            for s, e in zip(where, ep[where], strict=True)
        ],
        dtype=bool,
    )
    dev_lost = int(np.sum(observable))
    link_down = int(np.sum(np.isin(st, list(_LINK_DOWN)) & (idx >= 0)))
    host_lost = int(c.get("samples_lost", 0))
    lost_ok = host_lost == dev_lost
    out: dict = {
        "lost_samples": {
            "device_destroyed": dev_lost,
            "host_counted": host_lost,
            "while_link_down": link_down,
            "difference": host_lost - dev_lost,
            "ok": bool(lost_ok),
        }
    }
    kinds = {}
    for e in truth.events:
        if e["kind"] == "kick" or e.get("delivered") is False:
            continue
        if e["slot"] < first_recv:
            continue
        kinds.setdefault(e["kind"], []).append(e)
    # serial: every damaged frame's bytes and every garbage byte are discarded by the decoder
    junk = sum(e.get("wire_bytes", 0) for e in kinds.get("garbage", []))
    damaged: dict = {}
    for k2 in ("bit_flip", "dropped_bytes"):
        for e in kinds.get(k2, []):
            damaged[(e["epoch"], e["slot"])] = e  # dropped_bytes comes last
    bad = 0
    for e in damaged.values():
        dmg = _frame_damage(kinds, e)
        if "drop_frame" not in dmg:
            bad += e.get("wire_bytes", 0) * (2 if "duplicate_frame" in dmg else 1)
    disc = dec.get("bytes_discarded", 0)
    bytes_ok = disc == junk + bad
    bytes_how = f"decoder discarded {disc} B = garbage {junk} + damaged frames {bad}"
    for kind, evs in sorted(kinds.items()):
        row = {"injected": len(evs)}
        unobservable = sum(1 for e in evs if e["slot"] >= last_recv.get(e["epoch"], -1))
        if unobservable:
            row["unobservable"] = unobservable
        if kind in ("bit_flip", "dropped_bytes", "drop_frame"):
            ok = lost_ok and (is_can or kind == "drop_frame" or bytes_ok)
            row["accounted"] = len(evs) if ok else 0
            row["how"] = f"samples lost: host {host_lost} = device {dev_lost}"
            if kind != "drop_frame":
                if is_can:
                    key = "bad_crc" if kind == "bit_flip" else "bad_length"
                    row["how"] += f"; decoder {key} {dec.get(key, 0)}"
                else:
                    row["how"] += f"; {bytes_how}"
        elif kind == "duplicate_frame":
            # a duplicated frame that was also damaged or dropped shows no duplicate
            want = sum(1 for e in evs if not (_frame_damage(kinds, e) - {"duplicate_frame"}))
            got = c.get("duplicates", 0)
            row["accounted"] = len(evs) if got == want else 0
            row["how"] = f"host duplicates = {got} (expected {want})"
        elif kind == "garbage":
            if is_can:
                msgs = sum(e.get("messages", 0) for e in evs)
                fid = dec.get("foreign_ids", 0)
                if fid == 0 or fid >= msgs:
                    row["accounted"] = len(evs)
                else:
                    row["accounted"] = 0
                # accel-rt run's CanSource sets id filters (python-can applies them), so
                # foreign ids never reach its decoder; an unfiltered host counts them
                row["how"] = (
                    f"foreign_ids = {fid} ≥ {msgs} messages"
                    if fid
                    else f"{msgs} foreign-id messages dropped by the host's CAN id "
                    f"filters, none reached the decoder"
                )
            else:
                row["accounted"] = len(evs) if bytes_ok else 0
                row["how"] = bytes_how
        elif kind == "reboot":
            row["accounted"] = min(len(evs), c.get("resets", 0))
            row["how"] = f"host resets = {c.get('resets', 0)}"
        elif kind == "stall":
            seen = 0
            order = np.nonzero(slots >= 0)[0]
            s_o, t_o = slots[order], times[order]
            for e in evs:
                k = int(np.searchsorted(s_o, e["slot"]))
                if 0 < k < s_o.size and t_o[k] - t_o[k - 1] >= 0.5 * e.get("duration", 0):
                    seen += 1
            no_data = _no_data_periods(host.health)
            row["accounted"] = seen
            row["how"] = f"output pause ≥ half the stall; NO_DATA in health frames {no_data}"
        elif kind == "disconnect":
            lf, rc = c.get("link_failures", 0), c.get("reconnects", 0)
            row["accounted"] = min(len(evs), lf, rc)
            row["how"] = f"host link failures {lf}, reconnects {rc}"
        else:
            row["accounted"] = 0
            row["how"] = "no host counter for this kind"
        row["ok"] = row["accounted"] == row["injected"]
        out[kind] = row
    return out


def _no_data_periods(health) -> int:
    n, prev = 0, None
    for _, h in health:
        now = h.state == HealthState.NO_DATA
        if now and not prev:
            n += 1
        prev = now
    return n


def faults_accounted(report: dict) -> bool:
    """Every injected fault of the report accounted for (and the lost-sample count)."""
    fa = report["faults"]
    return bool(
        fa["lost_samples"]["ok"] and all(row["ok"] for k, row in fa.items() if k != "lost_samples")
    )


def _frame_damage(kinds: dict, e: dict) -> set:
    """The frame-fault kinds that hit the same frame as event e."""
    key = (e["epoch"], e["slot"])
    return {
        k
        for k in ("bit_flip", "dropped_bytes", "drop_frame", "duplicate_frame")
        for x in kinds.get(k, [])
        if (x["epoch"], x["slot"]) == key
    }


def format_report(r: dict, unit: str = "m/s²") -> str:
    """The report as text lines."""
    lines = [
        f"scenario {r['scenario']}: {r['outputs']} output frames "
        f"(decoded with firmware_protocol{'' if r['output_frames_match'] else ', MISMATCH'})"
    ]

    def fmt(s):
        if not s.get("n"):
            return "—"
        return (
            f"n {s['n']:5d}  bias {s['bias']:+.2e}  RMS {s['rms']:.2e}  max {s['max']:.2e} {unit}"
        )

    lines.append("  accuracy (estimate − true window mean), TRACKING/GAP_DEGRADED outputs:")
    for ph in r["phases"]:
        lines.append(f"    {ph['phase']:<22} clean    {fmt(ph['clean'])}")
        if ph["degraded"].get("n"):
            lines.append(f"    {'':<22} degraded {fmt(ph['degraded'])}")
    lines.append(f"    {'all phases':<22} clean    {fmt(r['all_clean'])}")
    if r["kicked"].get("n"):
        lines.append(f"    {'windows with a kick':<22} any      {fmt(r['kicked'])}")
    f = r["flags"]
    lines.append(
        f"  flags: estimates {f['estimates']}, degraded {f['degraded']} "
        f"(gap {f['gap_degraded']}, fault {f['fault']}), warming up {f['warming_up']}, "
        f"transition windows {r['transition_outputs']}"
    )
    c = r.get("consistency")
    if c:
        parts = [
            f"{k} {v['flagged']}/{v['windows']} ({100 * v['rate']:.1f} %)"
            for k, v in c.items()
            if k != "clean" and v["windows"]
        ]
        cl = c["clean"]
        fa = f"{100 * cl['rate']:.3f} %" if cl["windows"] else "—"
        lines.append(
            "  model mismatch (χ²) flagged: "
            + (", ".join(parts) + "; " if parts else "")
            + f"false alarms {cl['flagged']}/{cl['windows']} clean windows ({fa})"
        )
    if "latency" in r and r["latency"].get("n"):
        L = r["latency"]
        lines.append(
            f"  latency sample → output frame: p50 {L['p50'] * 1e3:.2f} ms, "
            f"p99 {L['p99'] * 1e3:.2f} ms, max {L['max'] * 1e3:.2f} ms"
        )
    lines.append("  host counters: " + ", ".join(f"{k} {v}" for k, v in r["counters"].items()))
    lines.append("  decoder: " + ", ".join(f"{k} {v}" for k, v in r["decoder"].items()))
    fa = r["faults"]
    ls = fa["lost_samples"]
    lines.append(
        f"  lost samples: device destroyed {ls['device_destroyed']}, host counted "
        f"{ls['host_counted']} (besides {ls['while_link_down']} sent while the link "
        f"was down) → {'OK' if ls['ok'] else 'MISMATCH'}"
    )
    for kind, row in fa.items():
        if kind == "lost_samples":
            continue
        lines.append(
            f"  fault {kind:<16} injected {row['injected']:4d}  accounted "
            f"{row['accounted']:4d}  {'OK' if row['ok'] else 'MISSING'}  ({row['how']})"
        )
    return "\n".join(lines)
