"""The vector of N sensors: its cost per block, and its fault detection and isolation rates.

python tools/bench_vector.py            # 40 000 epochs per case
python tools/bench_vector.py --quick    # 5 000

Cost: ``VectorCombiner(axes)(accel, sigma)`` over blocks of T epochs (every sensor
present), the minimum and median of interleaved rounds, µs per call and per epoch.

Integrity, at parity_p = 1e-4 with unit σ and a bias of b·σ on one sensor (each sensor in
turn): ``detect`` the fraction of epochs flagged, ``theory`` the noncentral χ² tail
P(χ²(N−3, λ) > threshold), λ = b²(1 − h_ii) (h_ii the sensor's leverage); ``isolated`` the
fraction naming the biased sensor, ``wrong`` naming another; ``clean`` the false-alarm
rate without a bias.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
from scipy.stats import ncx2

from accel_rt.estimation.vector import VectorCombiner

_G = (1 + 5**0.5) / 2
_T = math.acos(1 / math.sqrt(3))


def _cone(n):
    ph = 2 * np.pi * np.arange(n) / n
    return np.c_[math.sin(_T) * np.cos(ph), math.sin(_T) * np.sin(ph), np.full(n, math.cos(_T))]


GEOMETRIES = {
    "triad (3)": np.eye(3),
    "tetrahedron (4)": np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]),
    "triad + skew (4)": np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]]),
    "cone (5)": _cone(5),
    "dodecahedron (6)": np.array(
        [[0, 1, _G], [0, -1, _G], [1, _G, 0], [-1, _G, 0], [_G, 0, 1], [_G, 0, -1]]
    ),
}


def cost(rounds: int) -> None:
    print("cost, every sensor present (min / median of interleaved rounds)")
    print(f"{'geometry':>18} {'T':>6} {'µs/call':>16} {'µs/epoch':>16}")
    rng = np.random.default_rng(0)
    cases = []
    for name in ("triad (3)", "tetrahedron (4)", "dodecahedron (6)"):
        c = VectorCombiner(GEOMETRIES[name])
        for T in (1, 10, 1000):
            a = rng.normal(size=(T, c.n_sensors))
            cases.append((name, T, c, a, np.ones_like(a), []))
    for _ in range(rounds):
        for _, T, c, a, s, times in cases:
            n = max(3, 2000 // T)
            t0 = time.perf_counter()
            for _ in range(n):
                c(a, s)
            times.append((time.perf_counter() - t0) / n)
    for name, T, _, _, _, times in cases:
        lo, med = min(times) * 1e6, float(np.median(times)) * 1e6
        print(f"{name:>18} {T:>6} {lo:>7.1f} / {med:>6.1f} {lo / T:>7.2f} / {med / T:>6.2f}")


def integrity(epochs: int, biases=(8.0, 10.0, 12.0, 15.0), p: float = 1e-4) -> None:
    print(f"\nintegrity, parity_p = {p:g}, {epochs} epochs per sensor and bias")
    print(f"{'geometry':>18} {'bias':>5} {'detect':>7} {'theory':>7} {'isolated':>9} {'wrong':>7}")
    rng = np.random.default_rng(1)
    for name, axes in GEOMETRIES.items():
        c = VectorCombiner(axes, parity_p=p)
        n = c.n_sensors
        if n == 3:
            continue
        H = c.axes
        lev = np.einsum("ni,ij,nj->n", H, np.linalg.inv(H.T @ H), H)
        ones = np.ones((epochs, n))
        clean = c(rng.normal(size=(epochs, n)), ones).fault.mean()
        for b in biases:
            det = iso = wrong = theory = 0.0
            for j in range(n):
                a = rng.normal(size=(epochs, n))
                a[:, j] += b
                r = c(a, ones)
                det += r.fault.mean() / n
                iso += (r.isolated == j).mean() / n
                wrong += ((r.isolated >= 0) & (r.isolated != j)).mean() / n
                theory += ncx2.sf(c.thresholds[n - 3], n - 3, b * b * (1 - lev[j])) / n
            print(f"{name:>18} {b:>4g}σ {det:>7.4f} {theory:>7.4f} {iso:>9.4f} {wrong:>7.4f}")
        print(f"{name:>18} {'clean':>5} {clean:>7.5f} {p:>7.5f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    print(f"load {os.getloadavg()[0]:.2f}, {os.cpu_count()} cores")
    cost(5 if args.quick else 20)
    integrity(5_000 if args.quick else 40_000)


if __name__ == "__main__":
    main()
