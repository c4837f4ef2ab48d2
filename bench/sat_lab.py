"""The SAT lab: the fast inner loop for the Skill Alignment Transformer, on a built run's cached z.

    python bench/sat_lab.py train NAME --run runs/kitchen [--set sat.layout=joint ...] [--rollouts 20]
    python bench/sat_lab.py policy NAME --run runs/kitchen [--set policy.z_jitter=8 ...] [--rollouts 20]
    python bench/sat_lab.py rollouts NAME --run runs/kitchen [--rollouts 20]
    python bench/sat_lab.py points --run runs/kitchen [--split validation]
    python bench/sat_lab.py table

`train` trains SAT as sat-train does (the run's robot training episodes and their z, the profile's
`sat` section with the overrides) and measures it three ways:

- held-out: SAT's own held-out training episodes fed their own skill list (sat-train's metrics:
  MSE, cosine, share of steps whose predicted z has the target's nearest prototype);
- held-out across embodiments: the same episodes fed their sphere twin's skill list, against the
  robot's own z, at 1x and at each faster speed of `eval.speeds` (the twin's frames subsampled and
  embedded again, as evaluate makes a faster prompt). A diagnostic: it needs paired videos, which
  a lab's human videos are not;
- where SAT points, for the own list and each twin list: each step's predicted z read as the
  step of the episode's own z list nearest it (cosine), as `sat_vs_tracked.py` reads a prompt, and
  that step's sub-task against the one the robot is in: the share of steps that point at a sub-task
  still ahead, over all steps and over the first sub-task's (the light switch's failure on the
  test orders: SAT fed the faster sphere list pointed past a short first sub-task). A diagnostic:
  it reads the sub-task labels;
- closed loop on the validation orders: the run's policy prompted by each validation prompt,
  same / cross at each speed / tracked, as evaluate does on the test orders, and for a camera
  policy tracked_state (the tracker on the joints and the objects' state, a diagnostic). The lab
  never reads the test orders.

`policy` trains the other reader of the skill channel instead: the run's z-conditioned policy, as
policy-train does (the run's robot training episodes and their z, the profile's `policy` section
with the overrides), and rolls it out on the validation orders with the run's SAT (or `--sat`), so
a change to how the policy reads z is measured with SAT and the prompts held.

`rollouts` trains nothing: the run's own policy and SAT (or others) on the validation orders, the
baseline row; `--set policy.inference_steps=16` and the like change how the trained policy acts.

`points` trains nothing: it reads where a run's SAT points (as `train` does on the held-out
episodes) on any split's demonstrations, training episodes grouped by their first sub-task.

The run needs skill-embed (and policy-train for the rollouts; `--rollouts 0` skips them). Each
result is one line of `results.jsonl` in the lab folder; `table` prints them as a markdown table.
A second `train` or `policy` with the same NAME and settings reuses the checkpoint.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from xskill.config import PolicyParams, ProfileError, apply_override, load_profile, parse_override  # noqa: E402
from xskill.data.windows import SkillAlignmentSamples  # noqa: E402
from xskill.engine.pipeline import StageContext  # noqa: E402
from xskill.eval.alignment import unit_rows  # noqa: E402
from xskill.eval.metrics import pooled_summary  # noqa: E402
from xskill.io.episode_store import EpisodeStore  # noqa: E402
from xskill.io.tables import subtask_labels  # noqa: E402
from xskill.stages import policy_train  # noqa: E402
from xskill.stages.evaluate import plan_jobs, prompt_skills, run_rollouts  # noqa: E402
from xskill.stages.inputs import (  # noqa: E402
    augmented_stores,
    episodes_by_embodiment,
    human_prompt_z,
    robot_episodes,
    z_at_control_steps,
)
from xskill.stages.sat_train import sat_inputs  # noqa: E402
from xskill.train.policy import load_policy, save_policy  # noqa: E402
from xskill.train.sat import evaluate_sat, load_sat, predict_steps, save_sat, split_episodes, train_sat  # noqa: E402
from xskill.train.skill_discovery import load_skill_model  # noqa: E402

DEFAULT_LAB = Path("runs/sat-lab")


def twin_skill_lists(ctx: StageContext, robot_ids: list[str], speed: float, skill_model) -> list[np.ndarray]:
    """The sphere twin's z list of each robot episode: at 1x on the robot's control clock, faster as
    evaluate gives SAT a faster prompt."""
    humans = {r.id: r for r in episodes_by_embodiment(ctx)["human"]}
    if speed != 1.0:
        return [human_prompt_z(ctx, skill_model, humans[episode_id], speed) for episode_id in robot_ids]
    z_store = EpisodeStore.open(ctx.upstream("skill-embed") / "human.zarr")
    human_store = augmented_stores(ctx)["human"]
    lists = []
    for episode_id in robot_ids:
        twin = humans[episode_id]
        source_index = human_store.get_episode(twin.index, ["source_index"])["source_index"]
        lists.append(z_at_control_steps(z_store.get_episode(twin.index)["z"], source_index, twin.length))
    return lists


def where_sat_points(sat, held: SkillAlignmentSamples, records: list, seed: int) -> dict[str, float]:
    """Per step, the sub-task of the episode's own step whose z is nearest SAT's (fed `held.z_lists`),
    against the one the robot is in: the shares of steps at the same one, a later one ("ahead") and,
    on the first sub-task's steps, a later one ("ahead_first"). Diagnostic: reads the sub-task labels."""
    predicted = predict_steps(sat, held, seed).numpy()
    same, ahead, ahead_first, first_steps = 0, 0, 0, 0
    starts = np.concatenate([[0], np.cumsum(held.lengths)])
    for e, record in enumerate(records):
        rows = slice(starts[e], starts[e + 1])
        order = {task: k for k, task in enumerate(record.tasks)}
        phase = np.array([order.get(t, len(order)) for t in subtask_labels(record, held.lengths[e])])
        pointed = phase[(unit_rows(predicted[rows]) @ unit_rows(held.z[rows]).T).argmax(axis=-1)]
        same += int((pointed == phase).sum())
        ahead += int((pointed > phase).sum())
        ahead_first += int((pointed[phase == 0] > 0).sum())
        first_steps += int((phase == 0).sum())
    steps = int(starts[-1])
    return {"same": round(same / steps, 4), "ahead": round(ahead / steps, 4),
            "ahead_first": round(ahead_first / max(first_steps, 1), 4)}


def closed_loop(ctx: StageContext, policy_path: Path, sat_path: Path, rollouts: int,
                conditions: list[str] | None = None) -> dict:
    """Per condition (all of them, or those named): the validation orders' pooled score with its
    interval and per order."""
    # a camera policy also gets the tracker on the simulator state, as many rollouts as tracked
    profile = ctx.profile.model_copy(update={"eval": ctx.profile.eval.model_copy(
        update={"rollouts": rollouts, "record_frames": 0, "tracked_state_rollouts": rollouts})})
    jobs = plan_jobs(profile, prompt_skills(ctx, split="validation"), (policy_path, sat_path))
    unknown = set(conditions or ()) - {job.condition for job in jobs}
    if unknown:
        raise SystemExit(f"sat_lab: no condition {sorted(unknown)} for this run; it has "
                         f"{sorted({job.condition for job in jobs})}")
    jobs = [job for job in jobs if not conditions or job.condition in conditions]
    rows = [result["row"] for job in jobs for result in run_rollouts(job)]
    out = {}
    for condition in dict.fromkeys(r["condition"] for r in rows):
        summary = pooled_summary([r for r in rows if r["condition"] == condition])
        out[condition] = {"score": round(summary["score"], 4), "ci": summary["ci"],
                          "orders": {o: round(v["score"], 4) for o, v in summary["orders"].items()}}
    return out


def append_row(lab: Path, row: dict) -> None:
    with open(lab / "results.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
    print(json.dumps(row, indent=1), flush=True)


def train(args) -> None:
    profile = load_profile(args.run / "profile.yaml", args.set)
    ctx = StageContext("sat-lab", profile, args.run, args.lab / "tmp", args.lab / "work", executor=None, console=None)
    records, episodes = robot_episodes(ctx, profile.sat.obs)
    skill_model = load_skill_model(args.run / "skill-embed" / "model.pt", torch.device("cpu"))
    workdir = args.lab / "train" / args.name
    workdir.mkdir(parents=True, exist_ok=True)

    def progress(step, total, row):
        if step % 200 == 0 or step == total:
            print(f"{args.name}: step {step}/{total} loss {row['loss']:.4f}", flush=True)

    started = time.perf_counter()
    _, inputs = sat_inputs(ctx, skill_model)
    sat, curve, heldout = train_sat(episodes, profile.sat, workdir, "cpu", profile.seed, progress, **inputs)
    prototypes = inputs["prototypes"]
    train_s = time.perf_counter() - started
    save_sat(workdir / "sat.pt", sat)
    train_ids, held_ids = split_episodes(len(episodes), profile.sat.holdout_fraction, profile.seed)
    held = SkillAlignmentSamples.for_sat([episodes[i] for i in held_ids], sat.params, sat.clip_steps)
    held_records = [records[i] for i in held_ids]
    row = {"name": args.name, "run": args.run.name, "set": args.set, "layout": profile.sat.layout,
           "steps": int(curve.rows[-1]["step"]), "train_s": round(train_s), "threads": torch.get_num_threads(),
           "heldout": {k: round(v, 4) for k, v in heldout.items()},
           "points": {"own": where_sat_points(sat, held, held_records, profile.seed)}}
    train_mean = np.concatenate([episodes[i]["z"] for i in train_ids]).mean(axis=0)
    for speed in dict.fromkeys([1.0, *profile.eval.speeds]):
        held.z_lists = twin_skill_lists(ctx, [r.id for r in held_records], speed, skill_model)  # the sphere twin's tokens
        across = evaluate_sat(sat, held, train_mean, profile.seed, prototypes)
        row["heldout_across" + ("" if speed == 1.0 else f"_x{speed:g}")] = {k: round(v, 4) for k, v in across.items()}
        row["points"][f"x{speed:g}"] = where_sat_points(sat, held, held_records, profile.seed)
    if args.rollouts:
        started = time.perf_counter()
        row["validation"] = closed_loop(ctx, args.run / "policy-train" / "policy.pt", workdir / "sat.pt", args.rollouts,
                                        args.conditions)
        row["rollouts"], row["rollout_s"] = args.rollouts, round(time.perf_counter() - started)
    append_row(args.lab, row)


def points(args) -> None:
    """Where a trained SAT points on a split's robot episodes, fed each one's own list and its
    sphere twin's at each speed; grouped by first sub-task (train) or per episode (other splits)."""
    profile = load_profile(args.run / "profile.yaml", [])
    ctx = StageContext("sat-lab", profile, args.run, args.lab / "tmp", args.lab / "work", executor=None, console=None)
    records, episodes = robot_episodes(ctx, profile.sat.obs, args.split)
    sat = load_sat(args.sat or args.run / "sat-train" / "sat.pt")
    skill_model = load_skill_model(args.run / "skill-embed" / "model.pt", torch.device("cpu"))
    groups: dict[str, list[int]] = {}
    for i, record in enumerate(records):
        groups.setdefault(record.tasks[0] if args.split == "train" else ">".join(record.tasks), []).append(i)
    print("| episodes | count | list | at the robot's sub-task | ahead | ahead, first sub-task |\n|---|---|---|---|---|---|")
    for name, indices in sorted(groups.items()):
        samples = SkillAlignmentSamples.for_sat([episodes[i] for i in indices], sat.params, sat.clip_steps)
        group = [records[i] for i in indices]
        lists = {"own": None} | {f"x{speed:g}": speed for speed in dict.fromkeys([1.0, *profile.eval.speeds])}
        for label, speed in lists.items():
            if speed is not None:
                samples.z_lists = twin_skill_lists(ctx, [r.id for r in group], speed, skill_model)
            reading = where_sat_points(sat, samples, group, profile.seed)
            print(f"| {name} | {len(indices)} | {label} | {reading['same']:.3f} | {reading['ahead']:.3f} | "
                  f"{reading['ahead_first']:.3f} |", flush=True)


def train_z_policy(args) -> None:
    profile = load_profile(args.run / "profile.yaml", args.set)
    if profile.policy.condition != "z":
        raise SystemExit(f"sat_lab policy: trains the z-conditioned policy, not policy.condition={profile.policy.condition}")
    workdir = args.lab / "train" / args.name
    ctx = StageContext("policy-train", profile, args.run, workdir, workdir / "work", executor=None, console=None)
    workdir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    summary = policy_train.run(ctx)
    row = {"name": args.name, "run": args.run.name, "set": args.set, "reader": "policy", **summary,
           "train_s": round(time.perf_counter() - started), "threads": torch.get_num_threads()}
    if args.rollouts:
        started = time.perf_counter()
        row["validation"] = closed_loop(ctx, workdir / "policy.pt", args.sat or args.run / "sat-train" / "sat.pt",
                                        args.rollouts, args.conditions)
        row["rollouts"], row["rollout_s"] = args.rollouts, round(time.perf_counter() - started)
    append_row(args.lab, row)


def baseline_rollouts(args) -> None:
    """The run's own policy and SAT (or --policy / --sat) on the validation orders, nothing trained:
    the row `train` and `policy` variants are read against. `--set policy.KEY=VALUE` changes how the
    trained policy acts (DDIM steps, execution), written to a copy of its checkpoint."""
    profile = load_profile(args.run / "profile.yaml", [])
    ctx = StageContext("sat-lab", profile, args.run, args.lab / "tmp", args.lab / "work", executor=None, console=None)
    policy_path = args.policy or args.run / "policy-train" / "policy.pt"
    if args.set:
        policy = load_policy(policy_path)
        raw = {"policy": policy.params.model_dump()}
        try:  # the profile's own --set parsing: YAML values, unknown keys named
            for key, value in map(parse_override, args.set):
                if not key.startswith("policy."):
                    raise ProfileError(f"--set takes the trained policy's settings (policy.KEY=VALUE), not '{key}'")
                raw = apply_override(raw, key, value)
            policy.params = PolicyParams.model_validate(raw["policy"])
        except ValueError as error:  # ProfileError and pydantic's ValidationError among them
            raise SystemExit(f"sat_lab rollouts: {error}") from None
        policy_path = args.lab / "tmp" / f"{args.name}-policy.pt"
        policy_path.parent.mkdir(parents=True, exist_ok=True)
        save_policy(policy_path, policy)
        try:  # rebuilt from its settings: one the trained weights cannot take fails here, before any rollout
            load_policy(policy_path)
        except ValueError as error:
            policy_path.unlink()
            raise SystemExit(f"sat_lab rollouts: {policy_path}: {error}") from None
    started = time.perf_counter()
    validation = closed_loop(ctx, policy_path, args.sat or args.run / "sat-train" / "sat.pt", args.rollouts,
                             args.conditions)
    append_row(args.lab, {"name": args.name, "run": args.run.name, "set": args.set, "reader": "run",
                          "policy": str(args.policy or "the run's"), "validation": validation, "rollouts": args.rollouts,
                          "rollout_s": round(time.perf_counter() - started), "threads": torch.get_num_threads()})


def table(args) -> None:
    rows = [json.loads(line) for line in (args.lab / "results.jsonl").read_text().splitlines() if line.strip()]
    conditions = ("same", "cross_x1", "cross_x1.5", "tracked")
    print("| name | run | settings (--set) | steps | train s | held-out cosine / prototype match | "
          "across (sphere list): cosine / prototype match | across x1.5 | points ahead, all / first sub-task: own, "
          "x1, x1.5 | " + " | ".join(f"validation {c}" for c in conditions) + " |")
    print("|---|---|---|---|---|---|---|---|---|" + "---|" * len(conditions))
    def offline(metrics: dict | None) -> str:  # a policy row has no SAT held-out metrics
        return "-" if metrics is None else f"{metrics['cosine']:.3f} / {metrics.get('prototype_match', float('nan')):.3f}"

    def ahead(points: dict | None) -> str:  # rows before the reading was measured have none
        if points is None:
            return "-"
        return ", ".join(f"{points[k]['ahead']:.2f} / {points[k]['ahead_first']:.2f}" for k in ("own", "x1", "x1.5") if k in points)

    for row in rows:
        closed = row.get("validation", {})
        cells = [f"{100 * closed[c]['score']:.1f}" if c in closed else "-" for c in conditions]
        name = f"{row['name']} ({row['reader']})" if row.get("reader") in ("policy", "run") else row["name"]
        print(f"| {name} | {row['run']} | {' '.join(row['set']) or '-'} | {row.get('steps', '-')} | {row.get('train_s', '-')} | "
              f"{offline(row.get('heldout'))} | {offline(row.get('heldout_across'))} | {offline(row.get('heldout_across_x1.5'))} | "
              f"{ahead(row.get('points'))} | " + " | ".join(cells) + " |")


def add_training_arguments(command: argparse.ArgumentParser, run_help: str) -> None:
    command.add_argument("name", help="names the checkpoint folder and the results row")
    command.add_argument("--run", type=Path, required=True, help=run_help)
    command.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a profile override (repeatable)")
    command.add_argument("--rollouts", type=int, default=20, help="rollouts per validation prompt and condition (0: none)")
    command.add_argument("--threads", type=int, default=1, help="torch threads")
    add_conditions_argument(command)


def add_conditions_argument(command: argparse.ArgumentParser) -> None:
    command.add_argument("--conditions", nargs="+", metavar="CONDITION",
                         help="roll out only these conditions (e.g. same cross_x1 cross_x1.5); default: all")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--lab", type=Path, default=DEFAULT_LAB, help="the lab's folder (checkpoints, results)")
    commands = parser.add_subparsers(dest="command", required=True)
    trainer = commands.add_parser("train", help="train a SAT variant on a run's z and measure it",
                                  description="Train a SAT variant on a built run's z; measure it on held-out training "
                                  "episodes and in closed loop on the validation orders. The lab never rolls out the "
                                  "test orders: `xskill evaluate` does.")
    add_training_arguments(trainer, "a run folder built through skill-embed (and policy-train)")
    reader = commands.add_parser("policy", help="train the run's z policy with overrides and roll it out with SAT",
                                 description="Train the run's z-conditioned policy as policy-train does, with profile "
                                 "overrides, and roll it out on the validation orders with the run's SAT (or --sat). "
                                 "The lab never rolls out the test orders.")
    add_training_arguments(reader, "a run folder built through sat-train")
    reader.add_argument("--sat", type=Path, help="the SAT checkpoint to roll out with (default: the run's sat-train)")
    pointer = commands.add_parser("points", help="where a run's SAT points on a split's demonstrations (diagnostic)",
                                  description="Where a trained SAT points on the robot episodes of a split (their own "
                                  "states), fed each episode's own z list and its sphere twin's at each eval speed: "
                                  "a diagnostic that reads the sub-task labels and the pairing. Training episodes are "
                                  "grouped by their first sub-task, other splits listed one by one.")
    pointer.add_argument("--run", type=Path, required=True, help="a run folder built through sat-train")
    pointer.add_argument("--sat", type=Path, help="the SAT checkpoint (default: the run's sat-train)")
    pointer.add_argument("--split", default="train", choices=("train", "validation", "prompt"),
                         help="whose demonstrations ('prompt': the test orders' prompts)")
    rollouts = commands.add_parser("rollouts", help="roll out a run's own policy and SAT on the validation orders",
                                   description="Roll out a built run's policy and SAT (or --policy / --sat) on the "
                                   "validation orders as `train` and `policy` roll out their variants, training "
                                   "nothing: their baseline row.")
    rollouts.add_argument("name", help="names the results row")
    rollouts.add_argument("--run", type=Path, required=True, help="a run folder built through policy-train")
    rollouts.add_argument("--policy", type=Path, help="the policy checkpoint (default: the run's policy-train)")
    rollouts.add_argument("--sat", type=Path, help="the SAT checkpoint (default: the run's sat-train)")
    rollouts.add_argument("--set", action="append", default=[], metavar="policy.KEY=VALUE",
                          help="how the trained policy acts, e.g. policy.inference_steps=16 (repeatable)")
    rollouts.add_argument("--rollouts", type=int, default=20, help="rollouts per validation prompt and condition")
    rollouts.add_argument("--threads", type=int, default=1, help="torch threads")
    add_conditions_argument(rollouts)
    commands.add_parser("table", help="print results.jsonl as a markdown table")
    args = parser.parse_args()
    args.lab.mkdir(parents=True, exist_ok=True)
    if args.command == "table":
        table(args)
        return
    torch.set_num_threads(getattr(args, "threads", 1))
    {"train": train, "policy": train_z_policy, "points": points, "rollouts": baseline_rollouts}[args.command](args)


if __name__ == "__main__":
    main()
