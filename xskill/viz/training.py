"""Training curves of every stage that trained a model, as time series on the `step` timeline: one
entity per stage and metric (`training/<stage>/<metric>`), split per value of a text column such as
the embodiment of each skill-embed batch (`training/skill-embed/loss/robot`).

A time series view plots against the time panel's timeline, and a view cannot pick its own (Rerun
issue 6828); the panel opens on `frame` for the episodes, so the curves are on `frame` too (frame =
step), and the Training tab shows them whichever of the two is selected."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import rerun as rr

from xskill.viz.colors import EMBODIMENT_COLORS
from xskill.viz.columns import FRAME

ROOT = "training"
STEP = "step"
COUNTERS = ("iteration", "epoch")  # other clocks of the same rows: extra timelines, not curves


def metric_entity(stage: str, metric: str) -> str:
    return f"{ROOT}/{stage}/{rr.escape_entity_path_part(metric)}"


def curve_metrics(table: pa.Table) -> list[str]:
    """The numeric columns that are curves (not one of the clocks)."""
    return [f.name for f in table.schema if (pa.types.is_integer(f.type) or pa.types.is_floating(f.type))
            and f.name not in (STEP, *COUNTERS)]


def log_curves(rec: rr.RecordingStream, stage: str, table: pa.Table) -> None:
    """Every curve of one stage, one batch per metric (and text-column value)."""
    text = [f.name for f in table.schema if pa.types.is_string(f.type) or pa.types.is_large_string(f.type)]
    steps = table[STEP].to_numpy()
    counters = {c: _as_float(table[c]) for c in COUNTERS if c in table.column_names}
    row_groups = [tuple(v for v in row if v is not None) for row in zip(*(table[c].to_pylist() for c in text), strict=True)] \
        if text else [()] * len(steps)
    for metric in curve_metrics(table):
        values = _as_float(table[metric])
        # Split by group only where the metric has values in two or more (skill-embed's losses per
        # embodiment, not its alignment checks, which land on whichever batch's row is next).
        split = len({g for g, v in zip(row_groups, values, strict=True) if g and np.isfinite(v)}) > 1
        groups = row_groups if split else [()] * len(steps)
        for group in dict.fromkeys(groups):
            keep = np.array([g == group for g in groups]) & np.isfinite(values)
            if not keep.any():
                continue
            entity = "/".join([metric_entity(stage, metric), *map(rr.escape_entity_path_part, map(str, group))])
            color = EMBODIMENT_COLORS.get(group[0]) if group else None
            rec.log(entity, rr.SeriesLines(names=" ".join(map(str, group)) or metric, colors=color), static=True)
            indexes = [rr.TimeColumn(STEP, sequence=steps[keep]), rr.TimeColumn(FRAME, sequence=steps[keep])]
            indexes += [rr.TimeColumn(c, sequence=v[keep].astype(np.int64)) for c, v in counters.items()
                        if np.all(np.isfinite(v[keep])) and np.all(v[keep] % 1 == 0)]
            rec.send_columns(entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values[keep]))


def _as_float(column: pa.ChunkedArray) -> np.ndarray:
    """Missing values (a metric logged only on some steps) become NaN."""
    return np.array([np.nan if v is None else float(v) for v in column.to_pylist()])
