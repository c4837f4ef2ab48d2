"""SAT's z against the tracked z along the evaluate stage's own rollouts, offline.

For every rollout of a SAT condition (same, cross_x1, ...) in `runs/<run>/evaluate`, at every step:
SAT's z (recorded by evaluate) beside the z the `tracked` control would have given in that state
(the rollout's robot prompt's z at its frame nearest the state, searched forward, as in evaluate; the
tracker matches the joints and the simulator's object state, whatever the policy reads). Each z is
read as the prompt frame whose z is nearest it (cosine), and that frame's sub-task: does SAT point
at the sub-task the robot is in, one already done, or one still ahead?

    python bench/sat_vs_tracked.py --run runs/kitchen [--out docs/results/kitchen/sat-vs-tracked.json]

Prints one row per condition, test order and prompted sub-task phase (the tracker's sub-task).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from xskill.eval.alignment import unit_rows  # noqa: E402
from xskill.eval.rollout import TrackedPromptSkill  # noqa: E402
from xskill.io.episode_store import EpisodeStore  # noqa: E402
from xskill.io.tables import read_episodes, subtask_labels  # noqa: E402
from xskill.sim.kitchen import N_ROBOT_JOINTS  # noqa: E402
from xskill.stages.inputs import robot_observations, z_at_control_steps  # noqa: E402
from xskill.train.policy import load_policy  # noqa: E402


def robot_prompts(run: Path) -> dict[str, tuple[dict, np.ndarray, np.ndarray, list[str]]]:
    """Per robot prompt of a test order: its observations, z on the control clock, per-step sub-task
    and task order."""
    prompts = {}
    for record in read_episodes(run / "ingest" / "episodes.parquet"):
        if record.embodiment != "robot" or record.split != "prompt":
            continue
        raw = EpisodeStore.open(run / "ingest" / "robot.zarr").get_episode(record.index, ["qpos", "sim_state"])
        source_index = EpisodeStore.open(run / "augment" / "robot.zarr").get_episode(record.index, ["source_index"])["source_index"]
        z = EpisodeStore.open(run / "skill-embed" / "robot.zarr").get_episode(record.index)["z"]
        prompts[record.id] = (robot_observations(raw, "state", None), z_at_control_steps(z, source_index, record.length),
                              subtask_labels(record, record.length), list(record.tasks))
    return prompts


def compare(run: Path) -> list[dict]:
    """Per SAT rollout and step: the prompted phase the tracker and SAT's z point at, their cosine
    and SAT's lag in prompt frames, each against the rollout's own robot prompt."""
    policy = load_policy(run / "policy-train" / "policy.pt")
    prompts = robot_prompts(run)
    rows = [r for r in pq.read_table(run / "evaluate" / "rollouts.parquet").to_pylist()
            if r["condition"] != "tracked"]
    store = EpisodeStore.open(run / "evaluate" / "rollouts.zarr")
    out = []
    for row in rows:
        prompt_obs, prompt_z, prompt_task, prompted = prompts[row["prompt_id"]]
        unit_prompt = unit_rows(prompt_z)
        arrays = store.get_episode(row["index"], ["z_pred", "sim_state"])
        states = robot_observations({"qpos": arrays["sim_state"][:, :N_ROBOT_JOINTS], "sim_state": arrays["sim_state"]}, "state", None)
        tracker = TrackedPromptSkill(policy, prompt_obs, prompt_z, on_sim_state=True)
        tracker.start(np.random.default_rng(0))
        tracked_index = np.zeros(len(arrays["z_pred"]), np.int64)
        for t in range(len(tracked_index)):
            tracker({k: torch.from_numpy(v[t : t + 1]) for k, v in states.items()}, [])
            tracked_index[t] = tracker.index
        sat_index = (unit_rows(arrays["z_pred"]) @ unit_prompt.T).argmax(-1)
        cosine = (unit_rows(arrays["z_pred"]) * unit_prompt[tracked_index]).sum(-1)
        order = {t: k for k, t in enumerate(prompted)}
        tracked_phase = np.array([order.get(t, -1) for t in prompt_task[tracked_index]])
        sat_phase = np.array([order.get(t, -1) for t in prompt_task[sat_index]])
        out.append({"condition": row["condition"], "prompted": prompted, "seed": row["seed"], "score": row["score"],
                    "tracked_phase": tracked_phase, "sat_phase": sat_phase, "cosine": cosine,
                    "frame_lag": sat_index - tracked_index})
    return out


def summarise(rollouts: list[dict]) -> list[dict]:
    """Per condition and prompted order, over all steps and per sub-task phase (the tracker's)."""
    rows = []
    groups = sorted({(r["condition"], tuple(r["prompted"])) for r in rollouts})
    for condition, prompted in groups:
        mine = [r for r in rollouts if r["condition"] == condition and tuple(r["prompted"]) == prompted]
        for phase in [None, *range(len(prompted))]:
            masks = [np.ones(len(r["cosine"]), bool) if phase is None else r["tracked_phase"] == phase for r in mine]
            if not sum(int(m.sum()) for m in masks):
                continue

            def cat(key: str, masks=masks, mine=mine) -> np.ndarray:
                return np.concatenate([r[key][m] for r, m in zip(mine, masks, strict=True)])

            tracked, sat = cat("tracked_phase"), cat("sat_phase")
            rows.append({
                "condition": condition, "order": ">".join(prompted), "phase": "all" if phase is None else prompted[phase],
                "steps": len(tracked),
                "cosine_to_tracked": round(float(cat("cosine").mean()), 3),
                "same_subtask": round(float((sat == tracked).mean()), 3),
                "subtask_done": round(float((sat < tracked).mean()), 3),
                "subtask_ahead": round(float((sat > tracked).mean()), 3),
                "median_frame_lag": float(np.median(cat("frame_lag"))),
                "mean_score": round(float(np.mean([r["score"] for r in mine])), 3),
            })
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=Path, required=True, help="a run whose evaluate stage ran with policy.condition z")
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = parser.parse_args()
    if not (args.run / "evaluate" / "rollouts.parquet").is_file():
        raise SystemExit(f"{args.run}: no evaluate/rollouts.parquet (run `xskill run --run {args.run.name}` first)")
    rollouts = compare(args.run)
    if not rollouts:
        raise SystemExit(f"{args.run}: no SAT rollouts (policy.condition is not z)")
    rows = summarise(rollouts)
    keys = list(rows[0])
    print("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    for row in rows:
        print("| " + " | ".join(str(row[k]) for k in keys) + " |")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
