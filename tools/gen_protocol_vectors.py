"""Regenerate firmware_protocol/vectors.json and firmware_protocol/accel_rt.dbc.

python tools/gen_protocol_vectors.py          # write both files
python tools/gen_protocol_vectors.py --check  # exit 1 if a committed file is stale
"""

from __future__ import annotations

import argparse
import sys

from firmware_protocol.dbc import DBC_PATH, build_dbc
from firmware_protocol.vectors import VECTORS_FILE, build_vectors, dump_vectors


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare instead of writing")
    args = parser.parse_args(argv)
    outputs = {VECTORS_FILE: dump_vectors(build_vectors()), DBC_PATH: build_dbc()}
    stale = 0
    for path, text in outputs.items():
        if args.check:
            if not path.exists() or path.read_text() != text:
                print(f"stale: {path}")
                stale += 1
        else:
            path.write_text(text)
            print(f"wrote {path} ({len(text)} bytes)")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
