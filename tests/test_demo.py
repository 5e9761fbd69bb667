"""`make demo`'s program, `python -m gcs.demo`, headless: the SITL, the GCS maneuver, the records it names."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_demo_flies_the_cobra_headless_and_says_where_the_records_are(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.demo", "--speed", "max", "--out", str(out)],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "cobra under ndi-do (full-scale): completed" in proc.stdout
    assert "rmse_q_deg_s" in proc.stdout and "saturated fraction of time" in proc.stdout
    for path in (out / "flight.rrd", out / "gcs.tlog", out / "sitl"):
        assert path.exists(), path
        assert str(path) in proc.stderr  # the demo says where each record is
    assert "rerun " + str(out / "flight.rrd") in proc.stderr  # and how to open it
    assert "no display" in proc.stderr  # headless: saved, and the user is told why


def test_demo_refuses_an_unknown_maneuver(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.demo", "--maneuver", "loop-the-loop"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2 and "unknown scenario 'loop-the-loop'" in proc.stderr
    assert not (tmp_path / "runs").exists()  # nothing started, nothing written
