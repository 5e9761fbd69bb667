"""The atheris fuzz target (fuzz/fuzz_gcs_messages.py) runs briefly in the suite; `make fuzz` runs it longer."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
RUNS = 3000  # about 5 s after the ~5 s import of the autopilot (numba cache loads)

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("atheris") is None, reason="atheris has wheels for Linux x86_64 only (the dev extra)"
)


def test_fuzz_target_runs_without_a_finding(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(REPO / "fuzz" / "fuzz_gcs_messages.py"), f"-atheris_runs={RUNS}", "-seed=1"],
        cwd=tmp_path,  # a finding writes its crash-* file here, not into the checkout
        capture_output=True,
        text=True,
        timeout=120,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    assert f"Done {RUNS} " in out  # libFuzzer's own completion line: every input ran
    assert not list(tmp_path.glob("crash-*"))
