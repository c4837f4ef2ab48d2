"""The collect stage's planning and its logs: held-out orders, determinism of the bytes."""

from xskill.config import load_profile
from xskill.io.teleop_log import read_teleop_log
from xskill.stages.collect import Slot, collect_slot, plan_slots


def test_held_out_orders_only_in_the_prompt_set():
    profile = load_profile("tiny", ["collect.train_episodes=300", "collect.prompt_episodes=3",
                                    "collect.held_out_orders=[[microwave, kettle, light_switch, slide_cabinet], [kettle, microwave, top_burner, hinge_cabinet]]"])
    slots = plan_slots(profile)
    held_out = {tuple(o) for o in profile.collect.held_out_orders}
    assert all(s.order not in held_out and len(s.order) == 4 for s in slots if s.split == "train")
    prompts = [s.order for s in slots if s.split == "prompt"]
    assert sorted(prompts) == sorted([o for o in held_out for _ in range(3)])
    assert plan_slots(profile) == slots  # deterministic from the seed
    assert len({s.episode_id for s in slots}) == len(slots)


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
