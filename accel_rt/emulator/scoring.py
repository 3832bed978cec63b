"""Scores a host's outputs and counters against the emulator's truth.

* accuracy per scenario phase: bias, RMS and max |error| of the published acceleration
  against the true acceleration averaged over each output's window, for TRACKING outputs
  whose window lies wholly inside the phase and holds no step or ramp corner
  (degraded outputs — GAP_DEGRADED / FAULT — are scored separately);
* latency from the sample an output belongs to (its window's newest sample, taken at
  ``mono0 + t`` on the shared monotonic clock) to the output frame: p50 / p99 / max;
* fault accounting: every injected fault, by kind, matched to what the host counted
  (lost samples, decoder rejections, duplicates, resets, stalls, link losses), plus an
  exact comparison of the set of samples the host found missing with the set the device
  destroyed.
"""

from __future__ import annotations

import numpy as np

from firmware_protocol import Output as OutputFrame
from firmware_protocol import OutputFlags, SerialDecoder

from .device import LOST
from .truth import TruthData

__all__ = ["score", "format_report", "decode_outputs"]

_DESTROYED = {LOST[k] for k in ("corrupted", "dropped", "disconnected", "stalled", "no_host",
                                "in_flight")}


def decode_outputs(wire: bytes) -> list[OutputFrame]:
    """The host's Output frames, decoded with firmware_protocol."""
    dec = SerialDecoder()
    return [f for f in [*dec.feed(wire), *dec.flush()] if isinstance(f, OutputFrame)]


def _stats(err: np.ndarray) -> dict:
    if err.size == 0:
        return {"n": 0}
    return {"n": int(err.size), "bias": float(err.mean()), "rms": float(np.sqrt(np.mean(err**2))),
            "max": float(np.max(np.abs(err)))}


def _pct(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"n": 0}
    return {"n": int(x.size), "p50": float(np.percentile(x, 50)),
            "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def score(truth: TruthData, host, scenario, window: int) -> dict:
    """The bench report (a dict of plain numbers and lists)."""
    o = host.outputs
    a = truth.arrays
    nslots = a["t"].size
    frames = decode_outputs(host.output_wire)
    report: dict = {"scenario": scenario.name, "outputs": len(frames)}
    # -- outputs → slots --------------------------------------------------------------------
    slots = np.full(o["seq"].size, -1, dtype=np.int64)
    for ep in np.unique(o["epoch"]) if o["seq"].size else []:
        sel = o["epoch"] == ep
        slots[sel] = truth.slot_of(int(ep), o["index"][sel])
    ok_frames = len(frames) == o["seq"].size and all(
        f.sequence == int(s) & 0xFFFF_FFFF and f.sample_index == int(i) & 0xFFFF_FFFF
        for f, s, i in zip(frames, o["seq"], o["index"], strict=False))
    report["output_frames_match"] = bool(ok_frames)
    flags = np.array([f.flags for f in frames], dtype=int) if ok_frames else o["flags"]
    accel = np.array([f.acceleration for f in frames]) if ok_frames else o["accel"]
    valid = (slots >= window - 1) & (slots < nslots)
    tracking = valid & ((flags & OutputFlags.TRACKING) != 0)
    degraded = tracking & ((flags & (OutputFlags.GAP_DEGRADED | OutputFlags.FAULT)) != 0)
    clean = tracking & ~degraded
    # the estimand: the true acceleration averaged over the window
    csum = np.concatenate([[0.0], np.cumsum(a["acceleration"])])
    s_ok = np.where(valid, slots, window - 1)
    true_win = (csum[s_ok + 1] - csum[s_ok + 1 - window]) / window
    err = accel - true_win
    t_end = a["t"][np.clip(s_ok, 0, nslots - 1)]
    t_start = a["t"][np.clip(s_ok - window + 1, 0, nslots - 1)]
    cuts = sorted({t for t, _ in scenario.profile.steps}
                  | {t for r in scenario.profile.ramps for t in r[:2]})
    straddle = np.zeros(slots.size, dtype=bool)
    for c in cuts:
        straddle |= (t_start < c) & (t_end >= c)
    # a kick inside a window breaks the constant-swing model of that window: scored apart
    kicked = np.zeros(slots.size, dtype=bool)
    for e in truth.events_of("kick"):
        kicked |= (t_start <= e["t"]) & (t_end >= e["t"])
    report["kicked"] = _stats(err[tracking & kicked & ~straddle])
    straddle_or_kick = straddle | kicked
    phases = []
    for ph in scenario.scoring_phases():
        inside = (t_start >= ph.start) & (t_end < ph.end) & ~straddle_or_kick
        row = {"phase": ph.name, "start": ph.start, "end": ph.end,
               "clean": _stats(err[clean & inside]), "degraded": _stats(err[degraded & inside])}
        phases.append(row)
    report["phases"] = phases
    report["all_clean"] = _stats(err[clean & ~straddle_or_kick])
    report["transition_outputs"] = int(np.sum(tracking & straddle))
    report["flags"] = {"warming_up": int(np.sum((flags & OutputFlags.WARMING_UP) != 0)),
                       "tracking": int(np.sum(tracking)), "degraded": int(np.sum(degraded)),
                       "gap_degraded": int(np.sum((flags & OutputFlags.GAP_DEGRADED) != 0)),
                       "fault": int(np.sum((flags & OutputFlags.FAULT) != 0))}
    sig = o["sigma"][clean] if o["sigma"].size else np.zeros(0)
    report["sigma_reported"] = float(np.median(sig)) if sig.size else None
    # -- latency ---------------------------------------------------------------------------
    mono0 = truth.meta.get("mono0")
    if mono0 is not None and valid.any():
        sample_time = mono0 + a["t"][slots[valid]]
        report["latency"] = _pct(o["t"][valid] - sample_time)
    report["counters"] = dict(host.counters)
    report["decoder"] = dict(host.decoder)
    report["faults"] = account_faults(truth, host, scenario)
    return report


def _host_lost_slots(truth: TruthData, host) -> np.ndarray:
    out = []
    for ep, first, n in host.lost:
        out.append(truth.slot_of(int(ep), np.arange(first, first + n)))
    return np.unique(np.concatenate(out)) if out else np.zeros(0, dtype=np.int64)


def account_faults(truth: TruthData, host, scenario) -> dict:
    """Per fault kind: injected, accounted, and how; plus the lost-sample set check."""
    a = truth.arrays
    st, ep = a["status"], a["epoch"]
    idx = a["index"]
    received = np.zeros(st.size, dtype=bool)
    for e, first, n, _ in host.arrivals:
        s = truth.slot_of(int(e), np.arange(int(first), int(first + n)))
        received[s[(s >= 0) & (s < st.size)]] = True
    # a loss is observable when a later sample of the same epoch reached the host
    last_recv = {}
    for e in np.unique(ep[received]) if received.any() else []:
        last_recv[int(e)] = int(np.max(np.nonzero(received & (ep == e))[0]))
    first_recv = int(np.argmax(received)) if received.any() else st.size
    destroyed = np.isin(st, list(_DESTROYED)) & (idx >= 0)
    observable = np.array([s >= first_recv and s < last_recv.get(int(e), -1)
                           for s, e in zip(np.nonzero(destroyed)[0], ep[destroyed],
                                           strict=False)], dtype=bool)
    dev_lost = np.nonzero(destroyed)[0][observable] if observable.size else np.zeros(0, int)
    host_lost = _host_lost_slots(truth, host)
    missing = np.setdiff1d(dev_lost, host_lost)  # destroyed but never counted
    extra = np.setdiff1d(host_lost, dev_lost)  # counted lost but the device sent them
    in_flight = np.nonzero(st == LOST["in_flight"])[0]
    out: dict = {"lost_samples": {"device_destroyed": int(dev_lost.size),
                                  "host_counted": int(host_lost.size),
                                  "in_flight_at_disconnect": int(in_flight.size),
                                  "unaccounted": int(missing.size), "unexplained": int(extra.size),
                                  "ok": bool(missing.size == 0 and extra.size == 0)}}
    host_lost_set = set(host_lost.tolist())
    dec, c = host.decoder, host.counters
    is_can = "messages_in" in dec
    kinds = {}
    for e in truth.events:
        if e["kind"] == "kick" or e.get("delivered") is False:
            continue
        if e["slot"] < first_recv:
            continue
        kinds.setdefault(e["kind"], []).append(e)
    for kind, evs in sorted(kinds.items()):
        row = {"injected": len(evs)}
        if kind in ("bit_flip", "dropped_bytes", "drop_frame"):
            seen = 0
            for e in evs:
                s = np.arange(e["slot"], e["slot"] + e["n"])
                if all(int(x) in host_lost_set for x in s):
                    seen += 1
                elif e["slot"] >= last_recv.get(e["epoch"], -1):
                    row["unobservable"] = row.get("unobservable", 0) + 1
                    seen += 1
            row["accounted"] = seen
            row["how"] = "its samples counted lost by the host"
            if is_can and kind == "bit_flip":
                row["host_counter"] = {"bad_crc": dec.get("bad_crc", 0)}
            if is_can and kind == "dropped_bytes":
                row["host_counter"] = {"bad_length": dec.get("bad_length", 0)}
        elif kind == "duplicate_frame":
            # a duplicated frame that was also damaged or dropped shows no duplicate
            want = sum(1 for e in evs if not (_frame_damage(kinds, e) - {"duplicate_frame"}))
            row["accounted"] = len(evs) if c.get("duplicates", 0) == want else 0
            row["how"] = f"host duplicates = {c.get('duplicates', 0)} (expected {want})"
        elif kind == "garbage":
            if is_can:
                msgs = sum(e.get("messages", 0) for e in evs)
                row["accounted"] = len(evs) if dec.get("foreign_ids", 0) >= msgs else 0
                row["how"] = f"foreign_ids = {dec.get('foreign_ids', 0)} ≥ {msgs} messages"
            else:
                junk = sum(e.get("wire_bytes", 0) for e in evs)
                frames: dict = {}
                for k2 in ("bit_flip", "dropped_bytes"):
                    for e in kinds.get(k2, []):
                        frames[(e["epoch"], e["slot"])] = e  # dropped_bytes comes last
                bad = 0
                for e in frames.values():
                    dmg = _frame_damage(kinds, e)
                    if "drop_frame" not in dmg:
                        bad += e.get("wire_bytes", 0) * (2 if "duplicate_frame" in dmg else 1)
                disc = dec.get("bytes_discarded", 0)
                row["accounted"] = len(evs) if disc == junk + bad else 0
                row["how"] = (f"bytes discarded {disc} = garbage {junk} + damaged frames {bad}")
        elif kind == "reboot":
            row["accounted"] = min(len(evs), c.get("resets", 0))
            row["how"] = f"host resets = {c.get('resets', 0)}"
        elif kind == "stall":
            arr = host.arrivals
            seen = 0
            for e in evs:
                if arr.shape[0] < 2:
                    break
                rows = arr[arr[:, 0] == e["epoch"]]
                s = truth.slot_of(int(e["epoch"]), rows[:, 1].astype(np.int64))
                k = int(np.searchsorted(s, e["slot"]))
                if 0 < k < rows.shape[0]:
                    pause = rows[k, 3] - rows[k - 1, 3]
                    if pause >= 0.5 * e.get("duration", 0):
                        seen += 1
            row["accounted"] = seen
            row["how"] = f"arrival pause ≥ half the stall; NO_DATA events {c.get('no_data', 0)}"
        elif kind == "disconnect":
            row["accounted"] = min(len(evs), c.get("link_losses", 0))
            row["how"] = f"host link losses = {c.get('link_losses', 0)} (port reopened)"
        else:
            row["accounted"] = 0
        row["ok"] = row["accounted"] == row["injected"]
        out[kind] = row
    return out


def _frame_damage(kinds: dict, e: dict) -> set:
    """The frame-fault kinds that hit the same frame as event e."""
    key = (e["epoch"], e["slot"])
    return {k for k in ("bit_flip", "dropped_bytes", "drop_frame", "duplicate_frame")
            for x in kinds.get(k, []) if (x["epoch"], x["slot"]) == key}


def format_report(r: dict, unit: str = "m/s²") -> str:
    """The report as text lines."""
    lines = [f"scenario {r['scenario']}: {r['outputs']} output frames "
             f"(decoded with firmware_protocol{'' if r['output_frames_match'] else ', MISMATCH'})"]

    def fmt(s):
        if not s.get("n"):
            return "—"
        return (f"n {s['n']:5d}  bias {s['bias']:+.2e}  RMS {s['rms']:.2e}  "
                f"max {s['max']:.2e} {unit}")

    lines.append("  accuracy (estimate − true window mean), TRACKING outputs:")
    for ph in r["phases"]:
        lines.append(f"    {ph['phase']:<22} clean    {fmt(ph['clean'])}")
        if ph["degraded"].get("n"):
            lines.append(f"    {'':<22} degraded {fmt(ph['degraded'])}")
    lines.append(f"    {'all phases':<22} clean    {fmt(r['all_clean'])}")
    if r["kicked"].get("n"):
        lines.append(f"    {'windows with a kick':<22} any      {fmt(r['kicked'])}")
    f = r["flags"]
    lines.append(f"  flags: tracking {f['tracking']}, degraded {f['degraded']} "
                 f"(gap {f['gap_degraded']}, fault {f['fault']}), warming up {f['warming_up']}, "
                 f"transition windows {r['transition_outputs']}")
    if "latency" in r and r["latency"].get("n"):
        L = r["latency"]
        lines.append(f"  latency sample → output frame: p50 {L['p50'] * 1e3:.2f} ms, "
                     f"p99 {L['p99'] * 1e3:.2f} ms, max {L['max'] * 1e3:.2f} ms")
    lines.append("  host counters: " + ", ".join(f"{k} {v}" for k, v in r["counters"].items()))
    lines.append("  decoder: " + ", ".join(f"{k} {v}" for k, v in r["decoder"].items()))
    fa = r["faults"]
    ls = fa["lost_samples"]
    lines.append(f"  lost samples: device destroyed {ls['device_destroyed']}, host counted "
                 f"{ls['host_counted']} (in flight at a disconnect "
                 f"{ls['in_flight_at_disconnect']}), unaccounted {ls['unaccounted']}, unexplained "
                 f"{ls['unexplained']} → {'OK' if ls['ok'] else 'MISMATCH'}")
    for kind, row in fa.items():
        if kind == "lost_samples":
            continue
        lines.append(f"  fault {kind:<16} injected {row['injected']:4d}  accounted "
                     f"{row['accounted']:4d}  {'OK' if row['ok'] else 'MISSING'}  ({row['how']})")
    return "\n".join(lines)
