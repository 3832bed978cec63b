"""The code base keeps one style: ``ruff format`` (and ``ruff check``'s rules) on every
package, test and tool, so a diff shows changes, not reformatting."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TREES = ["accel_rt", "firmware_protocol", "tests", "tools"]


def _ruff() -> list[str]:
    exe = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    if exe is None:  # pragma: no cover - ruff is in the test extra
        pytest.skip("ruff is not installed (pip install -e '.[test]')")
    return [exe]


def test_ruff_format_is_applied():
    r = subprocess.run(
        [*_ruff(), "format", "--check", *TREES], cwd=ROOT, capture_output=True, text=True
    )
    assert r.returncode == 0, f"run `ruff format {' '.join(TREES)}`:\n{r.stdout}{r.stderr}"


def test_ruff_check_passes():
    r = subprocess.run([*_ruff(), "check", *TREES], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
