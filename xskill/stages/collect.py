"""collect: demonstrations from the scripted teleoperator in the simulated kitchen, written as MCAP
teleop logs exactly as a lab's rig would write them.

Every episode slot has a task order and a seed derived from the profile seed, so the logs are
deterministic. An attempt that fails (a sub-task not done, or stuck) is discarded and counted,
and the slot retries with the next seed. Physics runs first; only successful attempts are rendered
(from their recorded simulator states, which is exact). Finished logs land in the stage's scratch
folder one by one, so a killed collect resumes without redoing them.
"""

from __future__ import annotations

import itertools
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from xskill.config import Profile
from xskill.engine.pipeline import StageContext, StageFailed
from xskill.io.teleop_log import TeleopLogWriter
from xskill.sim import kitchen
from xskill.sim.motion import TeleopVariation
from xskill.sim.orders import OrderSampler
from xskill.sim.render import SceneRenderer
from xskill.sim.teleop import Demonstration, demonstrate

TASK_NAMES = tuple(kitchen.TASKS)
ROBOT_JOINT_NAMES = [f"panda0_joint{i}" for i in range(1, 8)] + ["panda0_finger_joint1", "panda0_finger_joint2"]


@dataclass(frozen=True)
class Slot:
    """One episode to collect."""

    episode_id: str
    order: tuple[str, ...]
    split: str
    seed: int


# Episode splits: trainers read "train" only; "validation" prompts serve the choice of settings,
# "prompt" (the test orders) serves evaluate and the report.
PROMPT_SPLITS = {"validation": "validation_orders", "prompt": "held_out_orders"}


def plan_slots(profile: Profile) -> list[Slot]:
    """Training orders are draws (`collect.order_sampler`) of `tasks_per_episode` of the seven tasks
    that are neither a validation nor a test order; the validation and prompt sets hold exactly those
    orders."""
    params = profile.collect
    reserved = {tuple(o) for o in params.held_out_orders + params.validation_orders}
    rng = np.random.default_rng(profile.seed)
    orders = OrderSampler(params.order_sampler, TASK_NAMES, params.tasks_per_episode, reserved, rng)
    slots = []
    for i in range(params.train_episodes):
        slots.append(Slot(f"train-{i:04d}", orders.draw(), "train", int(rng.integers(2**31))))
    for split, key in PROMPT_SPLITS.items():
        for k, order in enumerate(getattr(params, key)):
            for j in range(params.prompt_episodes):
                slots.append(Slot(f"{split}-{k}-{j:03d}", tuple(order), split, int(rng.integers(2**31))))
    return slots


_RENDERERS: dict[tuple, SceneRenderer] = {}


def camera_renderer(profile: Profile) -> SceneRenderer:
    """The profile's camera, one renderer per worker process (a GL context is costly to create)."""
    key = (profile.sim.render_size, profile.sim.camera)
    if key not in _RENDERERS:
        _RENDERERS[key] = SceneRenderer(kitchen.load_render_model(), profile.sim.render_size, profile.sim.camera)
    return _RENDERERS[key]


def demonstrate_slot(slot: Slot, profile: Profile) -> tuple[Demonstration | None, list[dict]]:
    """Physics only: the slot's attempts until one succeeds or the attempt budget is spent; returns
    the successful demonstration (None if none) and every attempt's sub-task records."""
    params = profile.collect
    # Prompts are clean: they show the task, the training demonstrations also show recoveries.
    noise = params.action_noise if slot.split == "train" else 0.0
    variation = TeleopVariation(speed_range=(1 - params.speed_variation, 1 + params.speed_variation),
                                action_noise=noise, action_noise_phases=tuple(params.action_noise_phases))
    attempts = []
    for attempt in range(params.max_attempts_per_episode):
        demo = demonstrate(slot.order, seed=slot.seed + attempt, max_steps=profile.sim.max_steps,
                           variation=variation, stuck_steps=params.stuck_steps, init_noise=profile.sim.init_noise)
        attempts += [{"episode_id": slot.episode_id, "attempt": attempt, **asdict(a)} for a in demo.task_attempts]
        if demo.success:
            return demo, attempts
    return None, attempts


def collect_slot(job: tuple[Slot, Profile, Path]) -> dict:
    """Attempts one slot until success or the attempt budget; writes the log; returns the attempts."""
    slot, profile, folder = job
    demo, attempts = demonstrate_slot(slot, profile)
    result = {"attempts": attempts, "success": demo is not None, "steps": 0 if demo is None else len(demo.action)}
    # The attempts first, then the log: a log on disk always has its attempts beside it.
    (folder / f"{slot.episode_id}.attempts.json").write_text(json.dumps(result))
    if demo is not None:
        write_demo_log(folder / f"{slot.episode_id}.mcap", slot, demo, profile)
    return result


def write_demo_log(path: Path, slot: Slot, demo: Demonstration, profile: Profile) -> None:
    frames = camera_renderer(profile).render_states(demo.sim_state)
    quality = [cv2.IMWRITE_JPEG_QUALITY, profile.collect.jpeg_quality]
    meta = {"episode_id": slot.episode_id, "embodiment": "robot", "fps": 1.0 / kitchen.CONTROL_TIMESTEP,
            "split": slot.split, "tasks": list(slot.order), "seed": demo.seed, "robot": "franka-kitchen-sim"}
    tmp = path.with_suffix(".partial")
    writer = TeleopLogWriter(tmp, meta, ROBOT_JOINT_NAMES)
    period = round(kitchen.CONTROL_TIMESTEP * 1e9)
    events = {}
    for step, task, kind in demo.events:
        events.setdefault(step, []).append((task, kind))
    for t, frame in enumerate(frames):
        jpeg = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), quality)[1].tobytes()
        writer.add_step(t * period, jpeg, demo.qpos[t], demo.qvel[t], demo.action[t], demo.sim_state[t])
        for task, kind in events.get(t, []):
            writer.add_event(t * period, task, kind)
    writer.close()
    os.replace(tmp, path)  # a log is either complete or absent


def run(ctx: StageContext) -> dict:
    slots = plan_slots(ctx.profile)
    logs = ctx.work / "logs"
    logs.mkdir(exist_ok=True)
    done = {p.stem for p in logs.glob("*.mcap")}
    todo = [s for s in slots if s.episode_id not in done]
    if done:
        ctx.console.print(f"collect: resuming, {len(done)} of {len(slots)} episodes already collected")

    for (slot, _, _), result in ctx.executor.map(collect_slot, [(s, ctx.profile, logs) for s in todo], desc="collect episodes"):
        if isinstance(result, BaseException):
            raise StageFailed(f"collect: episode {slot.episode_id} crashed: {result!r}") from result

    results = {s.episode_id: json.loads((logs / f"{s.episode_id}.attempts.json").read_text()) for s in slots}
    attempts = list(itertools.chain.from_iterable(r["attempts"] for r in results.values()))
    pq.write_table(pa.Table.from_pylist(attempts), ctx.out / "attempts.parquet")
    (ctx.out / "report.md").write_text(collect_report(slots, results, attempts))
    (ctx.out / "logs").mkdir()
    for slot in slots:  # hard links: the scratch copy stays until the commit succeeds
        if results[slot.episode_id]["success"]:
            os.link(logs / f"{slot.episode_id}.mcap", ctx.out / "logs" / f"{slot.episode_id}.mcap")
    failed = [s.episode_id for s in slots if not results[s.episode_id]["success"]]
    collected = len(slots) - len(failed)
    if collected == 0:
        raise StageFailed("collect: no episode succeeded; see the attempts in the stage log")
    return {"episodes": collected, "failed_slots": len(failed), "attempts": len(attempts)}


def collect_report(slots: list[Slot], results: dict, attempts: list[dict]) -> str:
    lines = ["# Collect report", "", "Per sub-task attempt (failed attempts are discarded and retried with a new seed).", "",
             "| task | attempts | successes | success rate | mean steps |", "|---|---|---|---|---|"]
    for task in TASK_NAMES:
        rows = [a for a in attempts if a["task"] == task]
        if not rows:
            continue
        ok = [a for a in rows if a["success"]]
        steps = np.mean([a["steps"] for a in ok]) if ok else float("nan")
        lines.append(f"| {task} | {len(rows)} | {len(ok)} | {100 * len(ok) / len(rows):.1f} % | {steps:.0f} |")
    ok_slots = [s for s in slots if results[s.episode_id]["success"]]
    lengths = [results[s.episode_id]["steps"] for s in ok_slots]
    lines += ["", f"Episodes: {len(ok_slots)} of {len(slots)} slots collected "
              f"({', '.join(f'{sum(s.split == split for s in ok_slots)} {split}' for split in ('train', *PROMPT_SPLITS))}); "
              f"mean length {np.mean(lengths) if lengths else 0:.0f} steps."]
    failures = [a for a in attempts if not a["success"]]
    if failures:
        lines += ["", "## Failed attempts", ""]
        lines += [f"- {a['episode_id']} attempt {a['attempt']}: {a['task']}: {a.get('reason', '')}" for a in failures]
    return "\n".join(lines) + "\n"
