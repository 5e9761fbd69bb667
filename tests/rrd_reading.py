"""Reading .rrd recordings back with Rerun's own reader (rerun.chunk.RrdReader), for the GCS tests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pyarrow as pa
from rerun.chunk import RrdReader


def temporal_chunks(path: Path) -> dict[str, list[pa.RecordBatch]]:
    """Temporal chunks per entity path."""
    chunks: dict[str, list[pa.RecordBatch]] = {}
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            chunks.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return chunks


def component_rows(batches: list[pa.RecordBatch], name: str) -> list:
    """One component's rows, in sim-time order, from every chunk that has it."""
    rows = []
    for b in batches:
        if name in b.schema.names:
            sim = (
                b.column("sim_time").cast(pa.int64()).to_pylist() if "sim_time" in b.schema.names else [0] * b.num_rows
            )
            rows.extend(zip(sim, b.column(name).to_pylist(), strict=True))
    return [v for _, v in sorted(rows, key=lambda r: r[0])]


def rerun_cli() -> list[str]:
    """The venv's `rerun` executable, else `python -m rerun`."""
    beside = Path(sys.executable).with_name("rerun")
    return [str(beside)] if beside.exists() else [sys.executable, "-m", "rerun"]


def verify_rrd(path: Path) -> None:
    """`rerun rrd verify` passes on the file."""
    result = subprocess.run([*rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
