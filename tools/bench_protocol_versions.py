"""Per-frame decode cost of this firmware_protocol against an earlier version, interleaved.

The earlier package is taken from git (default: the last 1.1 commit) into a temporary
directory and imported under another name, so both run in one process, alternately, and
machine load affects them alike; each figure is the minimum over ``--repeat`` rounds.

python tools/bench_protocol_versions.py              # 1.2 (this tree) against 1.1
python tools/bench_protocol_versions.py --commit X   # against the package of commit X
"""

from __future__ import annotations

import argparse
import importlib
import random
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import firmware_protocol as new  # noqa: E402
from firmware_protocol.serial_codec import parse_payload as new_parse  # noqa: E402

#: The last commit of protocol 1.1.
PROTOCOL_1_1_COMMIT = "fec6bb9"


def load_old(commit: str, dest: Path):
    names = subprocess.run(
        ["git", "-C", str(ROOT), "ls-tree", "--name-only", commit, "firmware_protocol/"],
        capture_output=True, text=True, check=True,
    ).stdout.split()  # fmt: skip
    pkg = dest / "firmware_protocol_old"
    pkg.mkdir()
    for name in names:
        if name.endswith(".py"):
            text = subprocess.run(
                ["git", "-C", str(ROOT), "show", f"{commit}:{name}"],
                capture_output=True, text=True, check=True,
            ).stdout  # fmt: skip
            (pkg / Path(name).name).write_text(text)
    sys.path.insert(0, str(dest))
    try:
        sys.modules.pop("firmware_protocol_old", None)
        return importlib.import_module("firmware_protocol_old")
    finally:
        sys.path.remove(str(dest))


def best(fn, number: int, repeat: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--commit", default=PROTOCOL_1_1_COMMIT)
    parser.add_argument("--repeat", type=int, default=7, help="interleaved rounds")
    parser.add_argument("--quick", action="store_true", help="few iterations (tests)")
    args = parser.parse_args(argv)
    number = 2_000 if args.quick else 20_000
    with tempfile.TemporaryDirectory() as tmp:
        old = load_old(args.commit, Path(tmp))
        from firmware_protocol_old.serial_codec import parse_payload as old_parse

        rng = random.Random(0)
        cases = []
        for n in (10, 256):
            block = new.SampleBlock(
                1, tuple(rng.randrange(-(2**31), 2**31) for _ in range(n)), 1, 5
            )
            buf = bytearray(new.encode_serial(block))
            cases.append((f"parse_payload, Samples of {n}", old_parse, new_parse, buf))
        got: dict[str, list[float]] = {}
        for _ in range(args.repeat):
            for name, po, pn, buf in cases:
                length = len(buf) - 12
                for tag, f in (("old", po), ("new", pn)):
                    t = best(lambda f=f, b=buf, n=length: f(2, b, 8, n), number, 3)
                    got.setdefault(f"{name}|{tag}", []).append(t)
            for tag, m in (("old", old), ("new", new)):
                t = best(lambda m=m: m.SampleBlock(1, (1, 2, 3), 1, None), number, 3)
                got.setdefault(f"SampleBlock(...)|{tag}", []).append(t)
        print(
            f"python {sys.version.split()[0]}; {args.commit} ({old.PROTOCOL_MAJOR}."
            f"{old.PROTOCOL_MINOR}) against this tree ({new.PROTOCOL_MAJOR}."
            f"{new.PROTOCOL_MINOR}); min of {args.repeat} interleaved rounds\n"
        )
        print("| case | before, µs | after, µs | after − before, µs |")
        print("| --- | ---: | ---: | ---: |")
        for key in dict.fromkeys(k.split("|")[0] for k in got):
            a, b = min(got[f"{key}|old"]) * 1e6, min(got[f"{key}|new"]) * 1e6
            print(f"| {key} | {a:.3f} | {b:.3f} | {b - a:+.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
