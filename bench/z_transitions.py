"""What the z the policy was fed names at each transition of a run's test rollouts, and what the
rollouts that failed there did instead.

    python bench/z_transitions.py --run runs/kitchen [--conditions same tracked] [--after 40]

Each sub-task's centroid is the mean unit z of the robot training steps labelled with it. The
script prints the centroids' cosines, how often a step's z is nearest its own sub-task's centroid
(training and validation demonstrations, over all steps and over a segment's first 24), and then,
per condition and transition (sub-task a done in order, b prompted next), for the rollouts that
went on to do b and for those that did not: the share of the `after` steps after a's completion
whose fed z is nearest each centroid, and the sub-task the failures completed instead. It tells a
z that still names the finished sub-task (it lags) from a policy that misreads a z naming the right
one. A diagnostic: it reads the sub-task labels, which no training loss or choice may.
"""

from __future__ import annotations

import argparse
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from xskill.config import load_profile
from xskill.engine.pipeline import StageContext
from xskill.eval.alignment import unit_rows
from xskill.io.episode_store import EpisodeStore
from xskill.io.tables import NO_TASK, subtask_labels
from xskill.stages.inputs import robot_episodes

SEGMENT_START = 24  # steps: the start of a segment, where the clip still sees the previous sub-task


def labelled_z(ctx: StageContext, split: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A split's robot steps: z, sub-task label, steps since the segment began."""
    records, episodes = robot_episodes(ctx, "state", split)
    z, labels, since = [], [], []
    for record, episode in zip(records, episodes, strict=True):
        length = len(episode["z"])
        labels.append(subtask_labels(record, length))
        starts = np.concatenate([[0], np.asarray(record.task_ends) + 1])
        segment = np.searchsorted(starts, np.arange(length), side="right") - 1
        since.append(np.arange(length) - starts[segment])
        z.append(episode["z"])
    return np.concatenate(z), np.concatenate(labels), np.concatenate(since)


def shares(names: list[str]) -> str:
    """The three most common names and their shares."""
    counts = Counter(names)
    return ", ".join(f"{name} {n / len(names):.2f}" for name, n in counts.most_common(3))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=Path, required=True, help="a run built through evaluate (z policy)")
    parser.add_argument("--conditions", nargs="+", default=["same", "tracked", "cross_x1", "cross_x1.5"])
    parser.add_argument("--after", type=int, default=40, help="steps after a completion whose fed z is read")
    args = parser.parse_args()
    profile = load_profile(args.run / "profile.yaml", [])
    ctx = StageContext("z-transitions", profile, args.run, args.run / ".tmp", args.run / ".work", executor=None, console=None)
    splits = {split: labelled_z(ctx, split) for split in ("train", "validation")}
    z, labels, _ = splits["train"]
    tasks = sorted(set(labels) - {NO_TASK})
    centroids = unit_rows(np.stack([unit_rows(z[labels == t]).mean(0) for t in tasks]))
    nearest = lambda zs: np.asarray(tasks)[(unit_rows(zs) @ centroids.T).argmax(-1)]  # noqa: E731

    print("| centroid cosine | " + " | ".join(tasks) + " |\n|---|" + "---|" * len(tasks))
    for t, row in zip(tasks, centroids @ centroids.T, strict=True):
        print(f"| {t} | " + " | ".join(f"{c:.2f}" for c in row) + " |")
    print("\n| demonstrations | z nearest its own sub-task's centroid | in a segment's first 24 steps |\n|---|---|---|")
    for split, (zs, ls, since) in splits.items():
        labelled = ls != NO_TASK
        hit = nearest(zs) == ls
        print(f"| {split} | {hit[labelled].mean():.3f} | {hit[labelled & (since < SEGMENT_START)].mean():.3f} |")

    store = EpisodeStore.open(args.run / "evaluate" / "rollouts.zarr")
    rows = pq.read_table(args.run / "evaluate" / "rollouts.parquet").to_pylist()
    print(f"\n| condition | done > prompted | rollouts | went on | fed z over the next {args.after} steps nearest "
          "(went on) | (failed) | the failures did instead |\n|---|---|---|---|---|---|---|")
    for condition in args.conditions:
        fed = "z_prompt" if condition == "tracked" else "z_pred"
        seen: dict[tuple[str, str], dict[str, list]] = defaultdict(lambda: {"ok": [], "failed": [], "instead": [], "went_on": 0})
        for row in (r for r in rows if r["condition"] == condition):
            prompted, completed, steps = row["prompted"], row["completed"], row["completion_steps"]
            z_fed = store.get_episode(row["index"], [fed])[fed]
            for k in range(len(prompted) - 1):
                if k >= len(completed) or completed[k] != prompted[k]:
                    break
                went_on = k + 1 < len(completed) and completed[k + 1] == prompted[k + 1]
                cell = seen[(prompted[k], prompted[k + 1])]
                cell["ok" if went_on else "failed"] += nearest(z_fed[steps[k] : steps[k] + args.after]).tolist()
                cell["went_on"] += went_on
                if not went_on:
                    cell["instead"].append(completed[k + 1] if k + 1 < len(completed) else "nothing")
        for (done, nxt), cell in sorted(seen.items()):
            total = cell["went_on"] + len(cell["instead"])
            print(f"| {condition} | {done} > {nxt} | {total} | {cell['went_on']} | {shares(cell['ok']) or '-'} | "
                  f"{shares(cell['failed']) or '-'} | {shares(cell['instead']) or '-'} |")


if __name__ == "__main__":
    main()
