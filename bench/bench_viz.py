"""Size and write time of a run's Rerun recording: all views together, then each view alone.

    python bench/bench_viz.py --run latest [--runs-dir runs] [--repeats 3]
    python bench/bench_viz.py --synthetic 50     # a kitchen-sized run made up on the spot

--synthetic writes a run folder with the outputs of every stage the viewer reads (50 episodes per
embodiment of 280 frames, 256-d z, 128 prototypes, 150 rollouts, 10k-step curves), so the cost of
a full-size run can be measured before one exists. Recordings go to a temporary folder; the run's
own viz.rrd is left alone.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from rich.console import Console
from rich.table import Table

from xskill.engine.runs import RunError, default_runs_root, resolve_run
from xskill.io.episode_store import EpisodeStore
from xskill.io.tables import EpisodeRecord, write_episodes
from xskill.viz.recording import VIEWS, write_recording

STEPS, SIZE, WIDTH, PROTOTYPES, TASKS = 280, 128, 256, 128, ["microwave", "kettle", "light_switch", "slide_cabinet"]


def frames(steps: int, size: int, seed: int) -> np.ndarray:
    """A gradient with a moving block: compresses like a rendered scene, cheap to make."""
    base = np.broadcast_to(np.linspace(0, 200, size, dtype=np.uint8)[None, :, None], (size, size, 3))
    out = np.repeat(base[None], steps, 0).copy()
    for t in range(steps):
        x = (seed * 7 + t) % (size - 16)
        out[t, size // 3 : size // 3 + 16, x : x + 16] = (220, 40, 40)
    return out


def synthetic_run(run: Path, episodes: int) -> None:
    rng = np.random.default_rng(0)
    records, assignments = [], {k: [] for k in ("embodiment", "episode_id", "frame", "split", "prototype")}
    for stage in ("ingest", "skill-embed", "prototype-cluster", "evaluate", "policy-train"):
        (run / stage).mkdir(parents=True)
    centres = rng.normal(size=(len(TASKS), WIDTH))
    for embodiment in ("robot", "human"):
        images = {"image": ((SIZE, SIZE, 3), "uint8"), "timestamp": ((), "float64")}
        with (EpisodeStore.create(run / f"ingest/{embodiment}.zarr", images, 12.5) as ingest,
              EpisodeStore.create(run / f"skill-embed/{embodiment}.zarr", {"z": ((WIDTH,), "float32")}, 12.5) as embed):
            for e in range(episodes):
                ingest.add_episode({"image": frames(STEPS, SIZE, e), "timestamp": np.arange(STEPS) / 12.5})
                task = np.minimum(np.arange(STEPS) * len(TASKS) // STEPS, len(TASKS) - 1)
                embed.add_episode({"z": (centres[task] + 0.3 * rng.normal(size=(STEPS, WIDTH))).astype(np.float32)})
                split = "prompt" if e == episodes - 1 else "train"
                ends = [(k + 1) * STEPS // len(TASKS) - 1 for k in range(len(TASKS))]
                records.append(EpisodeRecord(f"ep{e:03d}", embodiment, e, "synthetic", "", 12.5, STEPS, TASKS, ends, split))
                for key, value in (("embodiment", embodiment), ("episode_id", f"ep{e:03d}"), ("split", split)):
                    assignments[key] += [value] * STEPS
                assignments["frame"] += list(range(STEPS))
                assignments["prototype"] += (task * 17 % PROTOTYPES).tolist()
    write_episodes(run / "ingest/episodes.parquet", records)
    pq.write_table(pa.table(assignments), run / "prototype-cluster/assignments.parquet")
    (run / "prototype-cluster/usage.json").write_text(json.dumps({"robot": [0] * PROTOTYPES, "human": [0] * PROTOTYPES}))

    steps = np.arange(10_000)
    pq.write_table(pa.table({"step": steps, "iteration": steps // 100, "embodiment": np.where(steps % 2, "human", "robot"),
                             "loss": np.exp(-steps / 3000), "swav": np.exp(-steps / 2000), "tcn": np.exp(-steps / 4000)}),
                   run / "skill-embed/curves.parquet")
    pq.write_table(pa.table({"step": steps, "epoch": steps // 100, "loss": np.exp(-steps / 2000), "lr": np.full(len(steps), 1e-4)}),
                   run / "policy-train/curves.parquet")
    features = {"image": ((112, 112, 3), "uint8"), "qpos": ((9,), "float64"), "action": ((9,), "float64"),
                "z_pred": ((WIDTH,), "float32"), "z_prompt": ((WIDTH,), "float32")}
    rows = []
    with EpisodeStore.create(run / "evaluate/rollouts.zarr", features, 12.5) as store:
        for i, condition in enumerate(["same"] * 50 + ["cross"] * 50 + ["cross-1.5x"] * 50):
            z = rng.normal(size=(STEPS, WIDTH)).astype(np.float32)
            store.add_episode({"image": frames(STEPS, 112, i), "qpos": rng.normal(size=(STEPS, 9)), "action": rng.normal(size=(STEPS, 9)),
                               "z_pred": z, "z_prompt": z + 0.1})
            rows.append({"rollout_id": f"{condition}-{i}", "index": i, "condition": condition, "prompt_id": f"ep{episodes - 1:03d}",
                         "prompt_embodiment": "robot" if condition == "same" else "human", "seed": i, "score": 0.75,
                         "full_success": False, "prompted": TASKS, "completed": TASKS[:3], "completion_steps": [60, 130, 200]})
    pq.write_table(pa.Table.from_pylist(rows), run / "evaluate/rollouts.parquet")


def measure(run_dir: Path, out: Path, views: list[str], repeats: int) -> tuple[float, int]:
    """Best wall time of `repeats` writes (the machine is shared), and the file size."""
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        write_recording(run_dir, out, views, show_progress=False)
        best = min(best, time.perf_counter() - started)
    return best, out.stat().st_size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", default="latest")
    parser.add_argument("--runs-dir", type=Path, default=None)
    parser.add_argument("--synthetic", type=int, metavar="EPISODES", help="measure a made-up run of this many episodes per embodiment")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        if args.synthetic:
            run_dir = Path(tmp) / "synthetic"
            synthetic_run(run_dir, args.synthetic)
        else:
            run_dir = resolve_run(args.runs_dir or default_runs_root(), args.run, args.run)
        table = Table(title=f"viz recording of {run_dir if not args.synthetic else f'a synthetic run, {args.synthetic} episodes per embodiment'}")
        for col in ("views", "write s (best)", "size MB"):
            table.add_column(col)
        for views in [list(VIEWS), *([v] for v in VIEWS)]:
            try:
                seconds, size = measure(run_dir, Path(tmp) / "viz.rrd", views, args.repeats)
            except RunError:
                table.add_row(",".join(views), "-", "no outputs for it")
                continue
            table.add_row(",".join(views), f"{seconds:.2f}", f"{size / 1e6:.2f}")
    Console().print(table)


if __name__ == "__main__":
    main()
