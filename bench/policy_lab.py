"""The policy lab: the fast inner loop for the low-level policy, without a run folder or rendering.

    python bench/policy_lab.py demos [--profile kitchen-state] [--set collect.action_noise=0.05]
    python bench/policy_lab.py train NAME [--profile kitchen-state] [--set policy.execution=ensemble ...]
    python bench/policy_lab.py doors NAME --task hinge_cabinet [--set ...]
    python bench/policy_lab.py table

`demos` runs the profile's training slots with physics only (the collect stage's scripted
operator and retries, no render) and caches them under the lab folder, keyed by the profile's
sim, collect, seed and the code that collects them. For a camera policy (`--profile kitchen`) it also renders
every step once, as the policy reads it (the augment stage's size, centre-cropped), into the
same cache (keyed by the render settings too); rollouts render only the frames a replanning
reads. `train` trains the project's task-conditioned policy (policy-train's loop
and conditioning; `policy.condition` is set to `task`) on those demonstrations, then rolls it
out on the profile's validation orders and on each sub-task of the first of them alone from the
start pose, with the profile's evaluation noise, seeds and step limit. It never rolls out the test
orders: a tuning tool that reads them makes the report worthless (`xskill evaluate` reads them). For every rollout it records where it stopped:
the first sub-task not done in order, its distance to done, and whether the arm still moved.
Each result is one line of `results.jsonl`; `table` prints them as a markdown table; `transitions` prints,
per transition of each validation order (a done, b next), how many training demonstrations
perform it, how many rollouts reached it and passed it, and how those that failed there ended.
A second `train` with the same NAME and settings resumes or reuses the checkpoint. `doors` rolls
a trained policy out on one sub-task alone and prints, per rollout, how far past the success line
it got the object and whether it let go short of it, beside where the demonstrations leave it (a
diagnostic that reads the simulator state).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import time
from collections import Counter
from multiprocessing import Pool
from pathlib import Path

import numpy as np
import torch

from xskill.config import Profile, load_profile
from xskill.engine.fingerprint import code_hash
from xskill.eval.metrics import summarise_rollouts
from xskill.eval.rollout import (
    ObservationSpec,
    TaskSkill,
    camera_view,
    rollout,
    rollout_env,
    rollouts,
    where_stopped,
)
from xskill.eval.transitions import demonstrated_transitions, transition_outcomes, transitions
from xskill.io.tables import EpisodeRecord
from xskill.sim.ik import N_ARM_JOINTS
from xskill.sim.kitchen import COMPLETION_THRESHOLD, CONTROL_TIMESTEP, INIT_QPOS, task_distance
from xskill.sim.motion import GRIPPER_OPEN
from xskill.stages.collect import camera_renderer, demonstrate_slot, plan_slots
from xskill.stages.inputs import demonstration_episode
from xskill.stages.policy_train import with_condition
from xskill.train.policy import train_policy

DEFAULT_LAB = Path("runs/policy-lab")
DEMO_KEYS = ("qpos", "object_qpos", "action")  # what demonstration_episode reads
STATE_KEYS = ("qpos", "object_qpos")


def demo_key(profile: Profile) -> str:
    """What the demonstrations depend on: the seed, the simulator and the collect settings but the
    prompts' count (the training slots are drawn before the prompts), the code that collects them
    (the scripted operator, the physics), and for a camera policy the frames' size and crop."""
    identity = {"seed": profile.seed, "sim": profile.sim.model_dump(mode="json"),
                "collect": profile.collect.model_dump(mode="json", exclude={"prompt_episodes"}),
                "code": code_hash("xskill.stages.collect")}
    if ObservationSpec.of(profile).camera:
        identity["camera"] = profile.augment.model_dump(mode="json", include={"size", "crop"})
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:12]


def _demonstrate(job) -> dict | None:
    slot, profile = job
    demo, _ = demonstrate_slot(slot, profile)
    if demo is None:
        return None
    out = {"order": list(slot.order), "task_ends": demo.task_ends, **{k: getattr(demo, k) for k in DEMO_KEYS}}
    spec = ObservationSpec.of(profile)
    if spec.camera:
        out["image"] = camera_view(camera_renderer(profile).render_states(demo.sim_state), spec)
    return out


def make_demos(profile: Profile, lab: Path) -> Path:
    """The profile's training demonstrations (physics only), cached as one npz (no pickle)."""
    path = lab / "demos" / f"{profile.name}-{demo_key(profile)}.npz"
    if path.exists():
        return path
    slots = [s for s in plan_slots(profile) if s.split == "train"]
    started = time.perf_counter()
    demos = []
    with Pool(max(1, profile.engine.workers)) as pool:
        for i, demo in enumerate(pool.imap(_demonstrate, [(s, profile) for s in slots], chunksize=2), 1):
            demos.append(demo)
            print(f"\rdemos: {i}/{len(slots)}", end="", flush=True)
    demos = [d for d in demos if d is not None]
    seconds = time.perf_counter() - started
    print(f"\n{len(demos)} of {len(slots)} slots demonstrated, {sum(len(d['action']) for d in demos)} steps, {seconds:.0f} s")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".partial.npz")
    np.savez_compressed(
        tmp, lengths=np.array([len(d["action"]) for d in demos]),
        meta=np.array(json.dumps({"orders": [d["order"] for d in demos], "task_ends": [d["task_ends"] for d in demos],
                                  "seconds": seconds})),
        **{k: np.concatenate([d[k] for d in demos]).astype(np.float32) for k in DEMO_KEYS},
        **({"image": np.concatenate([d["image"] for d in demos])} if "image" in demos[0] else {}))
    os.replace(tmp, path)
    return path


def load_demos(path: Path, fps: float) -> tuple[list[EpisodeRecord], list[dict]]:
    """The cached demonstrations as policy-train's inputs: episode records and episodes (with the
    camera frames as obs "image" when the cache has them)."""
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        bounds = np.concatenate([[0], np.cumsum(data["lengths"])])
        arrays = {k: data[k] for k in DEMO_KEYS}
        images = data["image"] if "image" in data else None
    records, episodes = [], []
    for i, (order, ends) in enumerate(zip(meta["orders"], meta["task_ends"], strict=True)):
        part = slice(bounds[i], bounds[i + 1])
        record, episode = demonstration_episode(i, order, ends, {k: v[part] for k, v in arrays.items()}, fps)
        if images is not None:
            episode["obs"]["image"] = images[part]
        records.append(record)
        episodes.append(episode)
    return records, episodes


def transition_rows(order: list[str], done: list[list[str]], stops: list[dict], demos: dict) -> dict:
    """Per transition of an order (a done, b next): the training demonstrations that perform it,
    the rollouts that reached it and passed it, and how the ones that failed there ended (the
    arm still moving, or still; and how many of them had done a sub-task out of order)."""
    outcomes = transition_outcomes([order] * len(done), done)
    failed_at = Counter()
    for stop in stops:
        if stop["task"] is not None:
            pair = transitions(order)[order.index(stop["task"])]
            failed_at[(pair, "moving" if stop["arm_moving"] else "still")] += 1
    return {f"{a}>{b}": {"demos": demos.get((a, b), 0), **outcomes.get((a, b), {"reached": 0, "passed": 0, "out_of_order": 0}),
                         "failed_moving": failed_at[((a, b), "moving")], "failed_still": failed_at[((a, b), "still")]}
            for a, b in transitions(order)}


def evaluate(policy, profile: Profile, orders: list[list[str]], rollouts: int, demos: dict) -> dict:
    """Rollouts of each prompted order: the summary, where every failed rollout stopped, and per
    transition (demos: how many training demonstrations perform each) how often it was passed."""
    env = rollout_env(profile)
    spec = ObservationSpec.of(profile)
    results = {}
    for order in orders:
        started, done, stops = time.perf_counter(), [], []
        for r in range(rollouts):
            completed, record = rollout(env, policy, TaskSkill(policy, order), spec, profile.eval.seed + r,
                                        profile.eval.max_steps, prompted=order)
            done.append(completed)
            stops.append(where_stopped(env, order, completed, record))
        summary = summarise_rollouts([order] * rollouts, done)
        failed = [s for s in stops if s["task"] is not None]
        results[">".join(order)] = {
            "score": round(summary["score"], 3), "full_success": round(summary["full_success"], 3),
            "per_task": {t: round(v, 2) for t, v in summary["per_task"].items()},
            "stopped_at": dict(Counter(f"{s['task']}:{'moving' if s['arm_moving'] else 'still'}" for s in failed)),
            "median_distance": round(float(np.median([s["distance"] for s in failed])), 3) if failed else None,
            "transitions": transition_rows(order, done, stops, demos),
            "eval_s": round(time.perf_counter() - started)}
    return results


def trained_policy(args):
    """The profile, its demonstrations' records and episodes, and the task policy NAME trained on
    them (trained now, resumed, or reused when its checkpoint is complete) with its curve."""
    profile = load_profile(args.profile, [*args.set, "policy.condition=task"])
    records, episodes = load_demos(make_demos(profile, args.lab), 1.0 / CONTROL_TIMESTEP)
    episodes, tasks = with_condition(records, episodes, "task")
    # What the policy sees: its encoder reads only the keys it was trained on (rollouts offer all)
    keys = ["image", "qpos"] if ObservationSpec.of(profile).camera else args.obs_keys
    episodes = [ep | {"obs": {k: ep["obs"][k] for k in keys}} for ep in episodes]

    def progress(step, total, row):
        if step % 500 == 0 or step == total:
            print(f"{args.name}: step {step}/{total} loss {row['loss']:.4f} ({row['train_s']:.0f} s)", flush=True)

    policy, curve = train_policy(episodes, profile.policy, args.lab / "train" / args.name, "cpu", seed=profile.seed,
                                 progress=progress, tasks=tasks)
    return profile, records, episodes, policy, curve


def train(args) -> None:
    started = time.perf_counter()
    profile, records, episodes, policy, curve = trained_policy(args)
    last = curve.rows[-1]
    prompted = [list(o) for o in profile.collect.validation_orders]
    if not prompted:
        raise SystemExit(f"profile {profile.name}: no collect.validation_orders to roll out")
    orders = prompted + ([[t] for t in prompted[0]] if args.subtasks else [])
    for execution in args.execute or [execution_name(profile.policy)]:
        policy.params = profile.policy.model_copy(update=execution_update(execution))  # the weights stay
        row = {"name": args.name, "execution": execution_name(policy.params), "profile": profile.name,
               "set": args.set + ([f"obs={'+'.join(args.obs_keys)}"] if args.obs_keys != list(STATE_KEYS) else []),
               "demos": len(episodes), "steps": int(last["step"]), "train_s": round(float(last["train_s"])),
               "final_loss": round(float(last["loss"]), 5), "threads": torch.get_num_threads(),
               "rollouts": args.rollouts, "order_role": "validation", "obs_noise": profile.eval.obs_noise, "max_steps": profile.eval.max_steps,
               "orders": evaluate(policy, profile, orders, args.rollouts, demonstrated_transitions([r.tasks for r in records])),
               "seconds_so_far": round(time.perf_counter() - started)}
        with open(args.lab / "results.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row, indent=1), flush=True)


def door_margin(task: str, qpos: np.ndarray) -> float:
    """How far past the success line a sub-task's objects are (negative: short of it)."""
    return COMPLETION_THRESHOLD - task_distance(task, qpos)


def doors(args) -> None:
    """Where the trained policy NAME leaves one sub-task's object, rolled out alone from the start
    pose, against where the demonstrations leave it. A diagnostic: it reads the simulator state."""
    if not (args.lab / "train" / args.name).exists():
        raise SystemExit(f"no policy {args.name} under {args.lab / 'train'}: run `train {args.name}` with these settings first")
    profile, records, episodes, policy, _ = trained_policy(args)
    # The demonstrations: the margin when the next sub-task is done (a last sub-task's
    # demonstration ends as soon as it is done, before the operator lets go).
    left = [door_margin(args.task, np.concatenate([ep["obs"]["qpos"][r.task_ends[i + 1] - 1],
                                                   ep["obs"]["object_qpos"][r.task_ends[i + 1] - 1]]))
            for r, ep in zip(records, episodes, strict=True) for i, t in enumerate(r.tasks[:-1]) if t == args.task]
    print(f"{len(left)} demonstrations leave {args.task} {np.median(left):+.3f} past the line "
          f"(median; 10-90 %: {np.quantile(left, 0.1):+.3f} .. {np.quantile(left, 0.9):+.3f})")
    envs = [rollout_env(profile) for _ in range(args.rollouts)]
    seeds = [profile.eval.seed + r for r in range(args.rollouts)]
    order = [args.task]
    results = rollouts(envs, policy, [TaskSkill(policy, order) for _ in envs], ObservationSpec.of(profile), seeds,
                       profile.eval.max_steps, [order] * len(envs))
    print("| rollout | outcome | best margin | margin at the end | steps |\n|---|---|---|---|---|")
    for seed, env, (completed, record) in zip(seeds, envs, results, strict=True):
        # The state before each action, then the state after the last one.
        qpos = [*np.array(record.sim_state)[:, : len(INIT_QPOS)], env.data.qpos[: len(INIT_QPOS)]]
        margins = np.array([door_margin(args.task, q) for q in qpos])
        done = args.task in completed
        # Let go: the gripper command (the finger targets) half open or more after the object moved;
        # while pulling if the object still moved in the 5 steps before, else after it had stopped.
        moved = np.flatnonzero(margins > margins[0] + 0.1)
        opened = np.flatnonzero(np.array(record.action)[:, N_ARM_JOINTS] > GRIPPER_OPEN / 2)
        opened = opened[opened > moved[0]] if moved.size else opened[:0]
        pulling = opened.size and margins[opened[0]] - margins[max(0, opened[0] - 5)] > 0.01
        outcome = ("done" if done else "held short of the line" if not opened.size
                   else "let go while pulling" if pulling else "let go after the object stopped")
        print(f"| {seed} | {outcome} | {margins.max():+.3f} | {margins[-1]:+.3f} | {len(record.action)} |")


def execution_update(execution: str) -> dict:
    """`ensemble[:DECAY]` or `chunks:H`, optionally `/ddim:N` (DDIM steps per chunk), as policy settings."""
    how, _, ddim = execution.partition("/ddim:")
    kind, _, value = how.partition(":")
    if kind not in ("ensemble", "chunks") or (kind == "chunks" and not value):
        raise SystemExit(f"--execute {execution}: expected ensemble[:DECAY] or chunks:H, optionally /ddim:N")
    update = {"execution": kind} | ({} if not value else {"ensemble_decay": float(value)} if kind == "ensemble"
                                    else {"action_horizon": int(value)})
    return update | ({"inference_steps": int(ddim)} if ddim else {})


def execution_name(params) -> str:
    how = f"ensemble:{params.ensemble_decay:g}" if params.execution == "ensemble" else f"chunks:{params.action_horizon}"
    # The DDIM steps are named only where they differ from the default, so earlier rows keep their names.
    default = type(params).model_fields["inference_steps"].default
    return how + (f"/ddim:{params.inference_steps}" if params.inference_steps != default else "")


def table(args) -> None:
    rows = [json.loads(line) for line in (args.lab / "results.jsonl").read_text().splitlines() if line.strip()]
    print("| name | settings (--set) | execution | demos | steps | train s | orders | first order: score / full | "
          "per sub-task | each sub-task alone | failed rollouts stopped at |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        first, *rest = row["orders"].items()
        name, result = first
        alone = [(k, r) for k, r in rest if ">" not in k]
        role = row.get("order_role", "test")  # rows before the validation orders existed: the paper's test order
        per_task = ", ".join(f"{t} {result['per_task'][t]:.0%}" for t in name.split(">"))
        alone_text = " / ".join(f"{r['score']:.0%}" for _, r in alone) or "-"
        stops = ", ".join(f"{k} {v}" for k, v in sorted(result["stopped_at"].items(), key=lambda kv: -kv[1]))
        print(f"| {row['name']} | {' '.join(row['set']) or '-'} | {row['execution']} | {row['demos']} | {row['steps']} | {row['train_s']} | "
              f"{role} | {result['score']:.3f} / {result['full_success']:.2f} | {per_task} | {alone_text} | {stops or '-'} |")


def transitions_table(args) -> None:
    """Per row and validation order, each transition: demonstrations in the training draw, rollouts
    that reached it, the share that passed it, and how the failures there ended (rows from before
    the out-of-order count show '-' there)."""
    rows = [json.loads(line) for line in (args.lab / "results.jsonl").read_text().splitlines() if line.strip()]
    print("| name | order | transition (done > next) | demos | reached | passed | failed there: arm moving / still "
          "| of them, did a sub-task out of order |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        for order, result in row["orders"].items():
            for pair, t in result.get("transitions", {}).items():
                passed = f"{t['passed'] / t['reached']:.0%}" if t["reached"] else "-"
                print(f"| {row['name']} | {order.replace('>', ' > ')} | {pair.replace('>', ' > ')} | {t['demos']} | "
                      f"{t['reached']} | {passed} | {t['failed_moving']} / {t['failed_still']} | {t.get('out_of_order', '-')} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--lab", type=Path, default=DEFAULT_LAB, help="the lab's folder (demos, checkpoints, results)")
    commands = parser.add_subparsers(dest="command", required=True)
    demos = commands.add_parser("demos", help="generate and cache a profile's physics-only demonstrations")
    trainer = commands.add_parser("train", help="train a task-conditioned policy and roll it out",
                                  description="Train a task-conditioned policy and roll it out on the profile's "
                                  "validation orders. The lab never rolls out the test orders: `xskill evaluate` does.")
    trainer.add_argument("name", help="names the checkpoint folder and the results row")
    door = commands.add_parser("doors", help="where a trained policy leaves one sub-task's object, against the "
                               "demonstrations (a diagnostic: reads the simulator state)", description=doors.__doc__)
    door.add_argument("name", help="a policy trained by `train NAME` with the same --profile, --set and --obs-keys")
    door.add_argument("--task", default="hinge_cabinet", help="the sub-task, rolled out alone from the start pose")
    door.add_argument("--rollouts", type=int, default=20)
    for sub in (demos, trainer, door):
        sub.add_argument("--profile", default="kitchen-state", help="kitchen-state: physics only; kitchen: the camera")
        sub.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a profile override (repeatable)")
    for sub in (trainer, door):
        sub.add_argument("--threads", type=int, default=1, help="torch threads (one core per configuration)")
        sub.add_argument("--obs-keys", nargs="+", default=list(STATE_KEYS), choices=STATE_KEYS,
                         help="the state observations the policy sees (default: both)")
    trainer.add_argument("--rollouts", type=int, default=20, help="rollouts per prompted order")
    trainer.add_argument("--no-subtasks", dest="subtasks", action="store_false",
                         help="roll out the orders only, not each sub-task of the first order alone")
    trainer.add_argument("--execute", nargs="+", metavar="EXECUTION",
                         help="evaluate the trained policy with each: ensemble[:DECAY], chunks:H (H actions per chunk), "
                              "optionally /ddim:N (N DDIM steps per chunk); default: the profile's policy.execution")
    commands.add_parser("table", help="print results.jsonl as a markdown table")
    commands.add_parser("transitions", help="print each row's per-transition failure analysis as a markdown table")
    args = parser.parse_args()
    if args.command == "demos":
        make_demos(load_profile(args.profile, args.set), args.lab)
    elif args.command == "train":
        torch.set_num_threads(args.threads)
        train(args)
    elif args.command == "doors":
        torch.set_num_threads(args.threads)
        doors(args)
    elif args.command == "transitions":
        transitions_table(args)
    else:
        table(args)


if __name__ == "__main__":
    main()
