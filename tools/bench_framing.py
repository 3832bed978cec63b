"""Cost of the Output framing with and without the χ² verdict (MODEL_MISMATCH).

python tools/bench_framing.py            # 200 000 estimates, 40 interleaved rounds
python tools/bench_framing.py --quick    # 20 000 estimates, 10 rounds

``OutputFraming.flags`` is the replay's bulk path (vectorized); ``OutputFraming.frames``
builds the Output frames one by one (the live path: a Python loop the frames need anyway).
Each case runs interleaved with the others, so a change of machine load hits all alike;
the table gives the minimum and the median per estimate.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from accel_rt.stream.framing import OutputFraming
from accel_rt.stream.sliding import Estimates


class _WithVerdict:
    """A batch of estimates with a ``mismatch`` field (as the χ² estimator adds it)."""

    def __init__(self, base: Estimates, mismatch: np.ndarray) -> None:
        for f in dataclasses.fields(base):
            setattr(self, f.name, getattr(base, f.name))
        self.mismatch = mismatch

    def __len__(self) -> int:
        return int(self.index.size)


def batch(n: int, seed: int = 0) -> tuple[Estimates, _WithVerdict]:
    rng = np.random.default_rng(seed)
    fields = {f.name: rng.normal(9.8, 1e-3, n) for f in dataclasses.fields(Estimates)}
    fields["index"] = np.arange(n, dtype=np.int64)
    fields["missing"] = rng.integers(0, 2, n)
    fields["fault"] = rng.random(n) < 0.1
    plain = Estimates(**fields)
    return plain, _WithVerdict(plain, rng.random(n) < 0.01)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small batch, few rounds")
    args = parser.parse_args(argv)
    n, rounds = (20_000, 10) if args.quick else (200_000, 40)
    plain, flagged = batch(n)
    a, b = OutputFraming().flags(plain)[0], OutputFraming().flags(flagged)[0]
    assert ((a ^ b) != 0).sum() == int(flagged.mismatch.sum())  # only the verdict differs
    cases = {
        "flags (bulk), no verdict": lambda: OutputFraming().flags(plain),
        "flags (bulk), with verdict": lambda: OutputFraming().flags(flagged),
        "frames (live), no verdict": lambda: OutputFraming().frames(plain),
        "frames (live), with verdict": lambda: OutputFraming().frames(flagged),
    }
    times: dict[str, list[float]] = {k: [] for k in cases}
    for r in range(rounds):
        for name, fn in cases.items():
            if name.startswith("frames") and r % 4:
                continue  # the live path is ~1000x slower: a quarter of the rounds
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    print(f"{n} estimates, {rounds} interleaved rounds")
    print("| case | min ns/estimate | median ns/estimate |")
    print("| --- | ---: | ---: |")
    for name, t in times.items():
        print(f"| {name} | {min(t) / n * 1e9:.1f} | {np.median(t) / n * 1e9:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
