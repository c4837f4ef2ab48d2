"""The collect stage's planning and its logs: test and validation orders, determinism of the bytes."""

import pytest

from xskill.config import ProfileError, load_profile
from xskill.io.teleop_log import read_teleop_log
from xskill.stages.collect import Slot, collect_slot, plan_slots


def test_test_and_validation_orders_only_in_their_prompt_sets():
    profile = load_profile("kitchen", ["collect.train_episodes=300", "collect.prompt_episodes=3"])
    slots = plan_slots(profile)
    held_out = {tuple(o) for o in profile.collect.held_out_orders}
    validation = {tuple(o) for o in profile.collect.validation_orders}
    assert len(held_out) == 3 and len(validation) == 9 and not held_out & validation
    assert all(s.order not in held_out | validation and len(s.order) == 4 for s in slots if s.split == "train")
    assert sorted(s.order for s in slots if s.split == "prompt") == sorted([o for o in held_out for _ in range(3)])
    assert sorted(s.order for s in slots if s.split == "validation") == sorted([o for o in validation for _ in range(3)])
    assert plan_slots(profile) == slots  # deterministic from the seed
    assert len({s.episode_id for s in slots}) == len(slots)


def test_training_slots_do_not_depend_on_the_prompt_count():
    """The training slots are drawn before the prompts, so a profile with more prompts per order
    demonstrates the same training episodes (the policy lab's demonstration cache relies on it)."""
    def train_slots(count):
        return [s for s in plan_slots(load_profile("kitchen", [f"collect.prompt_episodes={count}"])) if s.split == "train"]

    assert train_slots(1) == train_slots(5) and len(train_slots(1)) == 150


@pytest.mark.parametrize("sampler", ["random", "even_transitions"])
def test_training_orders_never_reserved_and_even_transitions_spread_evenly(sampler):
    """The even-transitions sampler demonstrates every (done, next) pair about equally often: over
    150 orders the least and most demonstrated pair differ by a few, where uniform draws leave some
    pairs with a third of the mean. Neither sampler draws a validation or test order."""
    from collections import Counter

    from xskill.sim.orders import START, transitions

    profile = load_profile("kitchen", [f"collect.order_sampler={sampler}"])
    reserved = {tuple(o) for o in profile.collect.held_out_orders + profile.collect.validation_orders}
    orders = [s.order for s in plan_slots(profile) if s.split == "train"]
    assert len(orders) == 150 and not set(orders) & reserved
    pairs = Counter(p for o in orders for p in transitions(o) if p[0] != START)
    assert len(pairs) == 42  # every ordered pair of the 7 sub-tasks
    spread = max(pairs.values()) - min(pairs.values())
    assert spread <= 3 if sampler == "even_transitions" else spread >= 8
    assert [s.order for s in plan_slots(profile) if s.split == "train"] == orders


def test_an_order_cannot_be_both_validation_and_test():
    with pytest.raises(ProfileError, match="share"):
        load_profile("tiny", ["collect.validation_orders=[[microwave, kettle, light_switch, slide_cabinet]]"])


def test_same_seed_same_log_bytes(tmp_path):
    profile = load_profile("tiny", ["sim.render_size=32", "collect.max_attempts_per_episode=3"])
    slot = Slot("train-0000", ("microwave",), "train", seed=1)
    results = []
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        results.append(collect_slot((slot, profile, tmp_path / folder)))
    assert results[0] == results[1] and results[0]["success"]
    first, second = (tmp_path / f / "train-0000.mcap" for f in ("a", "b"))
    assert first.read_bytes() == second.read_bytes()  # no wall clock anywhere in a log
    log = read_teleop_log(first)
    assert log.completed_tasks()[0] == ["microwave"] and log.sim_state.shape[1] == 59


def test_killed_collect_resumes_without_redoing_finished_episodes(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from rich.console import Console

    from xskill.engine.pipeline import Pipeline

    sets = ["sim.render_size=32", "collect.train_episodes=3", "collect.prompt_episodes=0",
            "collect.tasks_per_episode=1", "engine.workers=1"]
    run = tmp_path / "run"
    script = (f"from xskill.config import load_profile; from xskill.engine.pipeline import Pipeline; from pathlib import Path; "
              f"Pipeline(Path({str(run)!r}), load_profile('tiny', {sets!r})).run(only='collect')")
    proc = subprocess.Popen([sys.executable, "-c", script], env=os.environ.copy(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    logs = run / ".work" / "collect" / "logs"
    deadline = time.time() + 120
    while not list(logs.glob("*.mcap")):
        assert time.time() < deadline and proc.poll() is None
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = {p.name: p.stat().st_mtime_ns for p in logs.glob("*.mcap")}
    assert not (run / "collect").exists()  # nothing committed by the killed run

    console = Console(record=True, width=200)
    Pipeline(run, load_profile("tiny", sets), console=console).run(only="collect")
    assert f"resuming, {len(finished)} of 3 episodes already collected" in console.export_text()
    for name, mtime in finished.items():  # committed by hard link: the very files, not redone
        assert (run / "collect" / "logs" / name).stat().st_mtime_ns == mtime


def test_collected_log_passes_reruns_own_mcap_check(tmp_path):
    """Rerun's MCAP reader (`rerun mcap check --full`, shipped with rerun-sdk) accepts every channel
    of a collected log: the logs are ordinary MCAP that other tools open."""
    import re
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    profile = load_profile("tiny", ["sim.render_size=32", "collect.max_attempts_per_episode=3"])
    assert collect_slot((Slot("train-0000", ("microwave",), "train", seed=1), profile, tmp_path))["success"]
    rerun = shutil.which("rerun", path=str(Path(sys.executable).parent)) or "rerun"
    check = subprocess.run([rerun, "mcap", "check", "--full", str(tmp_path / "train-0000.mcap")],
                           capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stdout + check.stderr
    rows = {topic: status for status, topic in re.findall(r"^(\w+)\s+\d+\s+\d+\s+(/\S+)", check.stdout, flags=re.M)}
    assert rows == dict.fromkeys(["/camera/front/image", "/robot/joint_state", "/robot/action", "/task/events", "/sim/state"], "ok")
