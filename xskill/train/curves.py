"""Training curves: one row per logged step, written to Parquet so any tool can plot them."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

# A training loop reports each step: (step, total_steps, the step's curve row).
Progress = Callable[[int, int, dict], None]


class CurveLog:
    """Accumulates {step, metric...} rows; restored from a checkpoint on resume so curves continue."""

    def __init__(self, rows: list[dict[str, float | str]] | None = None):
        self.rows: list[dict[str, float | str]] = list(rows or [])

    def add(self, step: int, **metrics: float | str) -> None:
        row = {k: v if isinstance(v, str) else float(v) for k, v in metrics.items()}
        self.rows.append({"step": int(step), **row})

    def state(self) -> list[dict[str, float | str]]:
        return list(self.rows)

    def write(self, path: Path) -> None:
        keys: list[str] = []
        for row in self.rows:
            keys += [k for k in row if k not in keys]
        table = pa.table({k: [row.get(k) for row in self.rows] for k in keys}) if keys else pa.table({})
        pq.write_table(table, Path(path))
