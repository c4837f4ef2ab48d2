"""The default profile end to end: collect -> ingest -> augment -> skill-embed -> prototype-cluster
-> sat-train -> policy-train -> evaluate, then a second run that skips everything."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from rich.console import Console
from typer.testing import CliRunner

from xskill.cli import app
from xskill.config import REPO_ROOT, load_profile
from xskill.engine.pipeline import Pipeline, StageContext
from xskill.engine.runs import read_lock
from xskill.engine.stages import load_stages
from xskill.io.episode_store import EpisodeStore
from xskill.io.tables import read_episodes
from xskill.stages.policy_train import closed_loop_check
from xskill.train.policy import load_policy

runner = CliRunner()


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One run of the whole tiny profile for this module's tests."""
    runs = tmp_path_factory.mktemp("runs")
    result = runner.invoke(app, ["run", "--profile", "tiny", "--runs-dir", str(runs)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return runs / "tiny", result


def test_tiny_profile_end_to_end(tiny_run):
    run, result = tiny_run
    tmp_path = run.parent
    args = ["run", "--profile", "tiny", "--runs-dir", str(tmp_path)]
    lock = read_lock(run)
    assert set(lock["stages"]) == set(load_stages())  # every stage ran and committed

    table = read_episodes(run / "ingest" / "episodes.parquet")
    prompts = {r.id for r in table if r.split == "prompt"}
    held_out = ("microwave", "kettle", "light_switch", "slide_cabinet")
    assert all(tuple(r.tasks) != held_out for r in table if r.split == "train")  # never in training
    assert prompts and all(tuple(r.tasks) == held_out for r in table if r.split == "prompt")
    assert {r.split for r in table} == {"train", "validation", "prompt"}
    robot = {r.id for r in table if r.embodiment == "robot"}
    assert robot == {r.id for r in table if r.embodiment == "human"}  # every log re-rendered as the sphere
    human = EpisodeStore.open(run / "ingest" / "human.zarr")
    assert human.n_episodes == len(robot)

    metrics = json.loads((run / "prototype-cluster" / "metrics.json").read_text())
    assert 0.0 <= metrics["trained"]["nmi"] <= 1.0 and "untrained" in metrics
    for space in ("trained", "untrained"):  # every sphere frame has its robot twin
        assert 0.0 <= metrics[space]["twin_rank/human_to_robot"] <= 1.0
        assert 0.0 <= metrics[space]["retrieval_other_episodes/human_to_robot"] <= 1.0
    results = json.loads((run / "evaluate" / "results.json").read_text())
    assert set(results) == {"same", "cross_x1", "cross_x1.5", "tracked", "tracked_cross"}
    assert all(0.0 <= c["score"] <= 1.0 for c in results.values())
    table_md = (run / "evaluate" / "results.md").read_text()
    assert "| XSkill, paper (K = 128) | 95.8 | 89.4 | 70.2 |" in table_md and "xskill, this run" in table_md
    # the skill-embed and policy-train curves carry their checks: alignment and closed-loop rollouts
    skill_curves = pq.read_table(run / "skill-embed" / "curves.parquet").to_pylist()
    assert any(r.get("align_retrieval_other_episodes/human_to_robot") is not None for r in skill_curves)
    assert any(r.get("align_twin_rank/human_to_robot") is not None for r in skill_curves)
    assert all(r["swav_chance"] > 4.8 for r in skill_curves if r.get("swav") is not None)
    policy_curves = pq.read_table(run / "policy-train" / "curves.parquet").to_pylist()
    assert 0.0 <= policy_curves[-1]["closed_loop_score"] <= 1.0

    report = runner.invoke(app, ["report", "--run", "tiny", "--runs-dir", str(tmp_path), "--out", str(tmp_path / "report")])
    assert report.exit_code == 0, report.output
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert summary["results"] == results and set(summary["stage_seconds"]) == set(load_stages())
    # every stage records the code that ran it; one run of one checkout: one version, no warning
    assert all(entry["code_version"]["commit"] for entry in read_lock(run)["stages"].values())
    assert len(set(summary["stage_commits"].values())) == 1 and summary["warnings"] == []
    assert "## Code that produced each stage" in (tmp_path / "report" / "summary.md").read_text()
    for key in ("nmi", "retrieval_other_episodes/human_to_robot", "twin_rank/human_to_robot"):
        assert summary["skill_space"]["trained"][key] == metrics["trained"][key]
    report_md = (tmp_path / "report" / "summary.md").read_text()
    assert "| XSkill, paper (K = 128) | 95.8 | 89.4 | 70.2 |" in report_md
    assert "| microwave > kettle > light_switch > slide_cabinet |" in report_md  # the per-order rows
    assert all(len(r["ci"]) == 2 and r["ci"][0] <= r["score"] <= r["ci"][1] for r in results.values())

    viz = runner.invoke(app, ["viz", "--run", "tiny", "--runs-dir", str(tmp_path)], catch_exceptions=False)
    assert viz.exit_code == 0, viz.output  # every view, on real stage outputs
    assert (run / "viz.rrd").stat().st_size > 0 and "not shown" not in viz.output

    before = read_lock(run)["stages"]
    again = runner.invoke(app, args, catch_exceptions=False)
    assert again.exit_code == 0 and again.output.count("skipped, up to date") == len(load_stages())
    assert read_lock(run)["stages"] == before  # nothing reran, nothing recommitted


def test_no_validation_or_test_episode_reaches_a_trainer(tiny_run):
    """What each trainer learned from (its trained_on.json, written from the very list it trained
    on) is training episodes only: no validation or test order, no prompt of either."""
    run, _ = tiny_run
    profile = load_profile("tiny")
    reserved = {tuple(o) for o in profile.collect.held_out_orders + profile.collect.validation_orders}
    table = read_episodes(run / "ingest" / "episodes.parquet")
    train_ids = {(r.embodiment, r.id) for r in table if r.split == "train"}
    for stage, embodiments in (("skill-embed", {"robot", "human"}), ("sat-train", {"robot", "human"}), ("policy-train", {"robot"})):
        trained_on = json.loads((run / stage / "trained_on.json").read_text())
        assert set(trained_on) == embodiments, stage
        for embodiment, episodes in trained_on.items():
            assert episodes and {(embodiment, e["id"]) for e in episodes} <= train_ids, stage
            assert not [e for e in episodes if e["split"] != "train" or tuple(e["tasks"]) in reserved], stage


# Short trainings, checks off (they roll out the validation orders by design), and a preview setting
# that keeps augment from being shared, so both copies derive their training frames from ingest.
SHORT_TRAINING = ["skill.iterations=2", "skill.eval_every=0", "sat.epochs=1", "policy.epochs=1",
                  "policy.eval_every=0", "augment.preview_clips=3"]
TRAINED_WEIGHTS = {"skill-embed": "model.pt", "sat-train": "sat.pt", "policy-train": "policy.pt"}


def poison_reserved_episodes(store_path: Path, reserved: set[int]) -> None:
    """Rewrite an episode store with noise in every image and float array of the `reserved` episodes."""
    original = store_path.with_name(store_path.name + ".clean")
    store_path.rename(original)
    clean = EpisodeStore.open(original)
    rng = np.random.default_rng(0)
    features = {k: (tuple(f["shape"]), f["dtype"]) for k, f in clean.features.items()}
    with EpisodeStore.create(store_path, features, clean.fps) as poisoned:
        for episode in range(clean.n_episodes):
            arrays = clean.get_episode(episode)
            if episode in reserved:
                arrays = {k: rng.integers(0, 256, v.shape, dtype=np.uint8) if v.dtype == np.uint8
                          else rng.normal(0, 5, v.shape).astype(v.dtype) if v.dtype.kind == "f" else v
                          for k, v in arrays.items()}
            poisoned.add_episode(arrays)
    shutil.rmtree(original)


def train_from_ingest(base: Path, run_dir: Path, poison: bool) -> dict[str, dict]:
    """A run that shares the tiny run's collect and ingest (hard links), with the validation and test
    episodes poisoned if asked, trained through policy-train; its trained weights per stage."""
    profile = load_profile("tiny", SHORT_TRAINING)
    pipeline = Pipeline(run_dir, profile, console=Console(quiet=True))
    assert pipeline.adopt(base) == ["collect", "ingest"]
    if poison:
        table = read_episodes(run_dir / "ingest" / "episodes.parquet")
        for embodiment in ("robot", "human"):
            reserved = {r.index for r in table if r.embodiment == embodiment and r.split != "train"}
            assert reserved
            poison_reserved_episodes(run_dir / "ingest" / f"{embodiment}.zarr", reserved)
    # One thread and deterministic kernels: summed gradients of gathered rows (SAT's demo index)
    # are otherwise added in a thread-dependent order, and the bits would differ without a leak.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    try:
        pipeline.run(until="policy-train")
    finally:
        torch.use_deterministic_algorithms(False)
        torch.set_num_threads(threads)
    return {stage: torch.load(run_dir / stage / name, weights_only=True) for stage, name in TRAINED_WEIGHTS.items()}


def test_poisoned_validation_and_test_episodes_leave_every_trained_weight_unchanged(tiny_run, tmp_path):
    """The validation and test episodes (frames, actions, joints: every image and float array)
    replaced by noise: skill-embed, SAT and the policy train to the same bits as on the clean data."""
    run, _ = tiny_run
    clean = train_from_ingest(run, tmp_path / "clean", poison=False)
    poisoned = train_from_ingest(run, tmp_path / "poisoned", poison=True)

    def tensors(state, prefix=""):
        for key, value in state.items():
            if isinstance(value, dict):
                yield from tensors(value, f"{prefix}{key}/")
            elif isinstance(value, torch.Tensor):
                yield f"{prefix}{key}", value

    for stage in TRAINED_WEIGHTS:
        ours, theirs = dict(tensors(clean[stage])), dict(tensors(poisoned[stage]))
        assert ours.keys() == theirs.keys() and ours, stage
        changed = [k for k in ours if not torch.equal(ours[k], theirs[k])]
        assert not changed, f"{stage}: {changed[:5]}"


def test_the_closed_loop_check_rolls_out_the_validation_orders(tiny_run):
    run, _ = tiny_run
    profile = load_profile("tiny")
    ctx = StageContext("policy-train", profile, run, run / ".tmp", run / ".work", executor=None, console=None)
    check = closed_loop_check(ctx)
    assert sorted({tuple(order) for order, _ in check.prompts}) == sorted(tuple(o) for o in profile.collect.validation_orders)
    lab = subprocess.run([sys.executable, str(REPO_ROOT / "bench" / "policy_lab.py"), "train", "--help"],
                         capture_output=True, text=True, timeout=120)
    assert lab.returncode == 0 and "--orders" not in lab.stdout  # no lab rolls out the test orders
    assert "never rolls out the test orders" in " ".join(lab.stdout.split())


def test_the_sat_lab_trains_a_variant_and_rolls_out_the_validation_orders(tiny_run, tmp_path):
    run, _ = tiny_run
    lab = subprocess.run([sys.executable, str(REPO_ROOT / "bench" / "sat_lab.py"), "--lab", str(tmp_path), "train", "joint",
                          "--run", str(run), "--set", "sat.layout=joint", "--set", "sat.epochs=1", "--rollouts", "1"],
                         capture_output=True, text=True, timeout=600)
    assert lab.returncode == 0, lab.stderr[-3000:]
    row = json.loads((tmp_path / "results.jsonl").read_text())
    assert row["layout"] == "joint" and 0.0 <= row["heldout_across"]["prototype_match"] <= 1.0
    assert 0.0 <= row["heldout_across_x1.5"]["prototype_match"] <= 1.0  # the twin's list re-embedded at 1.5x
    assert set(row["points"]) == {"own", "x1", "x1.5"}
    assert all(0.0 <= p["ahead"] <= 1.0 - p["same"] + 1e-6 and 0.0 <= p["ahead_first"] <= 1.0 for p in row["points"].values())
    profile = load_profile("tiny")
    validation = {">".join(o) for o in profile.collect.validation_orders}
    assert set(row["validation"]) == {"same", "cross_x1", "cross_x1.5", "tracked", "tracked_cross"}
    assert all(set(c["orders"]) == validation for c in row["validation"].values())  # never a test order
    points = subprocess.run([sys.executable, str(REPO_ROOT / "bench" / "sat_lab.py"), "--lab", str(tmp_path), "points",
                             "--run", str(run), "--split", "validation"], capture_output=True, text=True, timeout=600)
    assert points.returncode == 0, points.stderr[-3000:]
    listed = [line.split(" | ")[2] for line in points.stdout.splitlines()[2:]]
    assert listed == ["own", "x1", "x1.5"] * len(validation)  # each validation prompt, its three lists
    baseline = subprocess.run([sys.executable, str(REPO_ROOT / "bench" / "sat_lab.py"), "--lab", str(tmp_path), "rollouts",
                               "own", "--run", str(run), "--rollouts", "1", "--set", "policy.inference_steps=2"],
                              capture_output=True, text=True, timeout=600)
    assert baseline.returncode == 0, baseline.stderr[-3000:]
    own = json.loads((tmp_path / "results.jsonl").read_text().splitlines()[-1])
    assert own["reader"] == "run" and set(own["validation"]) == set(row["validation"])
    assert own["set"] == ["policy.inference_steps=2"] and load_policy(tmp_path / "tmp" / "own-policy.pt").params.inference_steps == 2
    too_long = subprocess.run([sys.executable, str(REPO_ROOT / "bench" / "sat_lab.py"), "--lab", str(tmp_path), "rollouts",
                               "long", "--run", str(run), "--set", "policy.action_horizon=99"],
                              capture_output=True, text=True, timeout=600)
    assert too_long.returncode != 0 and "action_horizon" in too_long.stderr  # the chunk cannot hold it: refused at once
    assert not (tmp_path / "tmp" / "long-policy.pt").exists()
    assert all(set(c["orders"]) == validation for c in own["validation"].values())
    listed = subprocess.run([sys.executable, str(REPO_ROOT / "bench" / "sat_lab.py"), "--lab", str(tmp_path), "table"],
                            capture_output=True, text=True, timeout=60)
    assert listed.returncode == 0 and "| own (run) |" in listed.stdout


def test_z_transitions_reads_the_fed_z_at_each_transition_and_what_the_failures_did(tiny_run, tmp_path):
    """On a copy of the run whose first two `same` rollouts are rewritten: both did the first
    prompted sub-task at step 5, one went on to the second, the other did another sub-task."""
    run, _ = tiny_run
    copy = tmp_path / "tiny"
    shutil.copytree(run, copy, copy_function=os.link)
    rows = pq.read_table(run / "evaluate" / "rollouts.parquet").to_pylist()
    same = [r for r in rows if r["condition"] == "same"]
    first, second = same[0], next(r for r in same[1:] if r["prompted"][:2] == same[0]["prompted"][:2])
    prompted = first["prompted"]
    other = prompted[2]
    for row in rows:
        row["completed"], row["completion_steps"] = [], []  # no other rollout passes a transition
    first["completed"], first["completion_steps"] = prompted[:2], [5, 9]
    second["completed"], second["completion_steps"] = [prompted[0], other], [5, 9]
    (copy / "evaluate" / "rollouts.parquet").unlink()
    pq.write_table(pa.Table.from_pylist(rows), copy / "evaluate" / "rollouts.parquet")
    out = subprocess.run([sys.executable, str(REPO_ROOT / "bench" / "z_transitions.py"), "--run", str(copy)],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    trained = {t for r in read_episodes(run / "ingest" / "episodes.parquet") if r.split == "train" for t in r.tasks}
    centroid_rows = [line.split(" | ")[0].strip("| ") for line in out.stdout.split("\n\n")[0].splitlines()[2:]]
    assert centroid_rows == sorted(trained)
    listed = [line.strip("| ").split(" | ") for line in out.stdout.splitlines() if line.startswith("| same |")]
    by_transition = {cells[1]: (cells[2], cells[3], cells[6]) for cells in listed}
    assert by_transition == {f"{prompted[0]} > {prompted[1]}": ("2", "1", f"{other} 1.00"),  # one went on, one did `other`
                             f"{prompted[1]} > {prompted[2]}": ("1", "0", "nothing 1.00")}  # the first stopped there


def test_evaluate_on_ray_gives_the_same_rollouts(tiny_run):
    """The evaluate stage on a local Ray instance (engine.executor=ray): rollout for rollout what
    the local process pool gave, with the same seeds. Same settings, so the same rollouts share a
    batch of policy calls: another batch size is another float path, and a rollout's completion
    step can move by one."""
    ray = pytest.importorskip("ray", reason="the Ray executor is an optional extra: pip install -e '.[ray]'")
    run, _ = tiny_run
    local = pq.read_table(run / "evaluate" / "rollouts.parquet").to_pylist()
    result = runner.invoke(app, ["evaluate", "--run", "tiny", "--runs-dir", str(run.parent), "--set", "engine.executor=ray",
                                 "--force"], catch_exceptions=False)
    ray.shutdown()
    assert result.exit_code == 0, result.output
    on_ray = pq.read_table(run / "evaluate" / "rollouts.parquet").to_pylist()
    keys = ("condition", "prompt_id", "seed", "completed", "completion_steps", "score")
    expected = [{k: row[k] for k in keys} for row in local]
    assert [{k: row[k] for k in keys} for row in on_ray] == expected and expected


def test_torchrun_ranks_train_a_stage_as_one_process(tiny_run, tmp_path):
    """sat-train under torchrun on 2 gloo ranks (a copy of the run): rank 0 runs and commits the
    stage, rank 1 only joins its training, and the curve is the one-process run's."""
    run, _ = tiny_run
    copy = tmp_path / "runs" / "tiny"
    shutil.copytree(run, copy)
    one = pq.read_table(run / "sat-train" / "curves.parquet").to_pylist()
    bin_dir = Path(sys.executable).parent
    command = [str(bin_dir / "torchrun"), "--standalone", "--nproc-per-node", "2", "--no-python", "--",
               str(bin_dir / "xskill"), "run", "--run", "tiny", "--runs-dir", str(copy.parent), "--only", "sat-train",
               "--force"]
    # The ranks get this process's thread count (torchrun would give each one thread), so the
    # two runs differ only by the split of the batch, not by the kernels' thread partition.
    env = os.environ | {"OMP_NUM_THREADS": str(torch.get_num_threads())}
    result = subprocess.run(command, capture_output=True, text=True, timeout=1200, env=env)
    assert result.returncode == 0, result.stderr[-4000:]
    assert result.stderr.count("sat-train: done") == 1  # rank 0 reports; rank 1 is silent
    two = pq.read_table(copy / "sat-train" / "curves.parquet").to_pylist()
    assert [r["step"] for r in two] == [r["step"] for r in one]
    # float summation order differs between one and two ranks; over these 232 steps that stayed
    # at 2e-7 relative, far below what a wrong share or a missing all-reduce gives
    np.testing.assert_allclose([r["loss"] for r in two], [r["loss"] for r in one], rtol=1e-4)
    assert read_lock(copy)["stages"]["sat-train"]["started"] != read_lock(run)["stages"]["sat-train"]["started"]
    assert not list((copy / ".tmp").glob("*"))  # nothing left behind by either rank
