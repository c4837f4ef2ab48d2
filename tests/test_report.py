"""`xskill report` over a run and its ablation siblings, on small run folders written here."""

import json

import pyarrow as pa
import pyarrow.parquet as pq
import yaml
from typer.testing import CliRunner

from xskill.cli import app
from xskill.eval.report import score_losses


def _condition(score: float) -> dict:
    return {"rollouts": 50, "score": score, "full_success": score / 2, "per_task": {}}


def _run(root, name: str, results: dict[str, float], **profile) -> None:
    run = root / name
    (run / "evaluate").mkdir(parents=True)
    (run / "xskill.lock.json").write_text(json.dumps({"stages": {"evaluate": {"duration_s": 12.0}}}))
    (run / "profile.yaml").write_text(yaml.safe_dump({"name": "kitchen", "skill": {"prototypes": 128}, **profile}))
    (run / "evaluate" / "results.json").write_text(json.dumps({c: _condition(s) for c, s in results.items()}))


def test_score_losses_name_the_part_between_neighbouring_conditions():
    rows = score_losses({"task": 0.9, "tracked": 0.8, "same": 0.8, "cross_x1": 0.5, "cross_x1.5": 0.6})
    assert [(r["from"], r["to"]) for r in rows] == [
        ("perfect", "task"), ("task", "tracked"), ("tracked", "same"), ("same", "cross_x1"), ("cross_x1", "cross_x1.5")]
    lost = {r["to"]: r["lost"] for r in rows}
    assert lost == {"task": 0.1, "tracked": 0.1, "same": 0.0, "cross_x1": 0.3, "cross_x1.5": -0.1}
    assert "SAT" in rows[2]["part"] and "embodiments" in rows[3]["part"]
    # Without the task sibling the chain starts where both ends were evaluated.
    assert [r["to"] for r in score_losses({"same": 0.5, "tracked": 0.7})] == ["same"]


def test_report_joins_the_decomposition_and_a_second_seed(tmp_path):
    z = {"same": 0.7, "cross_x1": 0.6, "cross_x1.5": 0.4, "tracked": 0.8}
    _run(tmp_path, "kitchen", z, eval={"seed": 0}, policy={"condition": "z"})
    _run(tmp_path, "kitchen-policy.condition-task", {"task": 0.9}, eval={"seed": 0}, policy={"condition": "task"})
    _run(tmp_path, "kitchen-eval.seed-1000", {**z, "same": 0.75}, eval={"seed": 1000}, policy={"condition": "z"})
    _run(tmp_path, "kitchenette", {"same": 0.1}, eval={"seed": 0})  # not a sibling: another run's name
    out = tmp_path / "report"
    result = CliRunner().invoke(app, ["report", "--run", "kitchen", "--runs-dir", str(tmp_path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["siblings"]) == {"policy.condition", "eval.seed"}
    assert [(r["to"], round(r["lost"], 3)) for r in summary["losses"]] == [
        ("task", 0.1), ("tracked", 0.1), ("same", 0.1), ("cross_x1", 0.1), ("cross_x1.5", 0.2)]
    markdown = (out / "summary.md").read_text()
    assert "| this run | 70.0 | 60.0 | 40.0 |" in markdown
    assert "| kitchen-policy.condition-task | task | 90.0 | 45.0 | 50 |" in markdown
    assert "| tracked | same | 80.0 -> 70.0 | 10.0 | SAT:" in markdown
    assert "| 0 (this run) | 70.0 | 60.0 | 40.0 | 80.0 |" in markdown
    assert "| 1000 | 75.0 | 60.0 | 40.0 | 80.0 |" in markdown


def test_report_of_a_run_not_yet_evaluated_has_no_condition_tables(tmp_path):
    run = tmp_path / "kitchen"
    run.mkdir()
    (run / "xskill.lock.json").write_text(json.dumps({"stages": {}}))
    (run / "profile.yaml").write_text(yaml.safe_dump({"name": "kitchen", "skill": {"prototypes": 128}}))
    result = CliRunner().invoke(app, ["report", "--run", "kitchen", "--runs-dir", str(tmp_path)])
    assert result.exit_code == 0, result.output
    markdown = (run / "summary.md").read_text()
    assert "| this run | not evaluated with skills | | |" in markdown
    assert "decomposition" not in markdown and "Where the score is lost" not in markdown


def _rollout_rows(condition: str, scores_by_order: dict[str, list[float]]) -> list[dict]:
    return [{"condition": condition, "prompt_id": f"prompt-{k}-000", "prompted": order.split(">"), "seed": seed, "score": score}
            for k, (order, scores) in enumerate(scores_by_order.items()) for seed, score in enumerate(scores)]


def test_report_marks_a_loss_within_noise_and_warns_of_mixed_code(tmp_path):
    orders = ["microwave>kettle", "kettle>microwave"]
    tracked = {o: [1.0, 0.5] * 25 for o in orders}
    same = {o: [1.0, 0.0] * 25 for o in orders}  # every other rollout fails: a paired loss of 0.25
    _run(tmp_path, "kitchen", {"tracked": 0.75, "same": 0.5, "cross_x1": 0.5}, policy={"condition": "z"})
    same_rows = _rollout_rows("same", same)
    rows = _rollout_rows("tracked", tracked) + same_rows + [r | {"condition": "cross_x1"} for r in same_rows]
    pq.write_table(pa.Table.from_pylist(rows), tmp_path / "kitchen" / "evaluate" / "rollouts.parquet")
    lock = {"stages": {"evaluate": {"duration_s": 1.0, "code_version": {"commit": "aaaaaaa", "dirty": False},
                                    "code_modules": {"xskill.models.sat": "1111", "xskill.stages.evaluate": "3333"}},
                       "sat-train": {"duration_s": 1.0, "code_version": {"commit": "bbbbbbb", "dirty": True},
                                     "code_modules": {"xskill.models.sat": "2222", "xskill.stages.sat_train": "4444"}}}}
    (tmp_path / "kitchen" / "xskill.lock.json").write_text(json.dumps(lock))
    out = tmp_path / "report"
    result = CliRunner().invoke(app, ["report", "--run", "kitchen", "--runs-dir", str(tmp_path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    losses = {r["to"]: r for r in summary["losses"]}
    assert losses["same"]["lost"] == 0.25 and not losses["same"]["within_noise"] and losses["same"]["lost_ci"][0] > 0
    assert losses["cross_x1"]["lost_ci"] == [0.0, 0.0] and losses["cross_x1"]["within_noise"]
    assert summary["stage_commits"] == {"evaluate": "aaaaaaa", "sat-train": "bbbbbbb+changes"}
    assert summary["warnings"] == ["stages ran different code: xskill.models.sat (kitchen/sat-train vs kitchen/evaluate)"]
    markdown = (out / "summary.md").read_text()
    assert "**Warning:** stages ran different code" in markdown
    assert "| run | sat-train | evaluate |" in markdown and "| kitchen | bbbbbbb+changes | aaaaaaa |" in markdown  # DAG order
    assert "within noise" in markdown


def test_a_commit_that_changes_no_code_raises_no_warning(tmp_path):
    _run(tmp_path, "kitchen", {"same": 0.5}, policy={"condition": "z"})
    same_code = {"xskill.models.sat": "1111"}
    lock = {"stages": {"sat-train": {"duration_s": 1.0, "code_version": {"commit": "aaaaaaa", "dirty": False},
                                     "code_modules": same_code},
                       "evaluate": {"duration_s": 1.0, "code_version": {"commit": "bbbbbbb", "dirty": False},
                                    "code_modules": same_code}}}
    (tmp_path / "kitchen" / "xskill.lock.json").write_text(json.dumps(lock))
    result = CliRunner().invoke(app, ["report", "--run", "kitchen", "--runs-dir", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "kitchen" / "summary.json").read_text())["warnings"] == []


def test_report_over_two_seeds_pools_them_and_keeps_a_loss_only_both_show(tmp_path):
    """A run and its seed=1 sibling: each seed's Table 1, the mean with an interval over seeds, and
    a loss counted only when both seeds' own intervals show it."""
    orders = ["microwave>kettle", "kettle>microwave"]
    seed_scores = {  # per seed: tracked, same, cross_x1 (every rollout of a condition alike)
        "0": {"tracked": 1.0, "same": 0.5, "cross_x1": 0.25},
        "1": {"tracked": 1.0, "same": 0.5, "cross_x1": 0.5},  # across embodiments: lost by seed 0 only
    }
    for seed, name in (("0", "kitchen"), ("1", "kitchen-seed-1")):
        _run(tmp_path, name, seed_scores[seed], seed=int(seed), policy={"condition": "z"})
        rows = [r for c, v in seed_scores[seed].items() for r in _rollout_rows(c, {o: [v] * 10 for o in orders})]
        pq.write_table(pa.Table.from_pylist(rows), tmp_path / name / "evaluate" / "rollouts.parquet")
    out = tmp_path / "report"
    result = CliRunner().invoke(app, ["report", "--run", "kitchen", "--runs-dir", str(tmp_path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    seeds = summary["over_seeds"]
    assert seeds["seeds"] == ["0", "1"]
    assert seeds["conditions"]["cross_x1"]["score"] == 0.375
    assert seeds["conditions"]["cross_x1"]["ci"] == [0.25, 0.5]  # the spread is the seeds'
    assert seeds["conditions"]["same"]["ci"] == [0.5, 0.5]
    losses = {r["to"]: r for r in summary["losses"]}
    assert losses["same"]["every_seed_shows_it"] and not losses["same"]["within_noise"]
    assert losses["cross_x1"]["lost_by_seed"] == {"0": 0.25, "1": 0.0}
    assert losses["cross_x1"]["within_noise"] and not losses["cross_x1"]["every_seed_shows_it"]
    markdown = (out / "summary.md").read_text()
    assert "| seed 0 (this run) | 50.0 | 25.0 | - |" in markdown
    assert "| seed 1 (kitchen-seed-1) | 50.0 | 50.0 | - |" in markdown
    assert "| **mean over seeds 0, 1** | **50.0 [50.0, 50.0]** | **37.5 [25.0, 50.0]** | **-** |" in markdown
    assert "Ablation over seed" not in markdown


def test_the_camera_trackers_split_is_a_row_of_the_decomposition(tmp_path):
    """tracked_state (the tracker on the simulator state, fewer rollouts) against tracked (on the
    joints): the report pairs them on the seeds both ran and names the part that differs."""
    orders = ["microwave>kettle", "kettle>microwave"]
    scores = {"tracked_state": 1.0, "tracked": 0.75, "same": 0.5, "cross_x1": 0.5}
    _run(tmp_path, "kitchen", scores, policy={"condition": "z", "obs": "image+proprio"})
    rows = [r for c, v in scores.items()
            for r in _rollout_rows(c, {o: [v] * (4 if c == "tracked_state" else 10) for o in orders})]
    pq.write_table(pa.Table.from_pylist(rows), tmp_path / "kitchen" / "evaluate" / "rollouts.parquet")
    result = CliRunner().invoke(app, ["report", "--run", "kitchen", "--runs-dir", str(tmp_path)])
    assert result.exit_code == 0, result.output
    losses = {(r["from"], r["to"]): r for r in json.loads((tmp_path / "kitchen" / "summary.json").read_text())["losses"]}
    assert losses["tracked_state", "tracked"]["lost"] == 0.25
    markdown = (tmp_path / "kitchen" / "summary.md").read_text()
    assert "the tracker on the joints alone in place of the joints and the objects' state" in markdown
    assert "| kitchen | tracked_state | 100.0" in markdown
