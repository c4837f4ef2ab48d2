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
    lock = {"stages": {"evaluate": {"duration_s": 1.0, "code_version": {"commit": "aaaaaaa", "dirty": False}},
                       "sat-train": {"duration_s": 1.0, "code_version": {"commit": "bbbbbbb", "dirty": True}}}}
    (tmp_path / "kitchen" / "xskill.lock.json").write_text(json.dumps(lock))
    out = tmp_path / "report"
    result = CliRunner().invoke(app, ["report", "--run", "kitchen", "--runs-dir", str(tmp_path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    losses = {r["to"]: r for r in summary["losses"]}
    assert losses["same"]["lost"] == 0.25 and not losses["same"]["within_noise"] and losses["same"]["lost_ci"][0] > 0
    assert losses["cross_x1"]["lost_ci"] == [0.0, 0.0] and losses["cross_x1"]["within_noise"]
    assert summary["stage_commits"] == {"evaluate": "aaaaaaa", "sat-train": "bbbbbbb+changes"}
    assert len(summary["warnings"]) == 1 and "different code" in summary["warnings"][0]
    markdown = (out / "summary.md").read_text()
    assert "**Warning:** stages come from different code" in markdown
    assert "| run | sat-train | evaluate |" in markdown and "| kitchen | bbbbbbb+changes | aaaaaaa |" in markdown  # DAG order
    assert "within noise" in markdown
