"""`xskill report`: one run's result as JSON and Markdown, beside the paper's numbers.

Gathers what the stages wrote: Table 1 (evaluate), the skill-space metrics of the trained and the
untrained encoder (prototype-cluster), SAT's held-out error (sat-train), the last closed-loop
check of the policy (policy-train), each stage's wall time and the commit of the code that ran it
(lock file), and the profile. Sibling runs of `xskill ablate policy.condition ...` add the
decomposition rows (task / none); any other ablation's siblings become one table over their values.
Scores are pooled over the test orders with 95 % bootstrap intervals (eval/metrics.py); where a
condition scores below the one that differs from it by one part, the report names that part and
says whether the paired interval of the difference includes 0. It warns when stages of the run
and its siblings come from different code.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import yaml

from xskill.engine.provenance import code_version, describe_version
from xskill.engine.stages import load_stages
from xskill.eval.metrics import bootstrap_over_seeds, bootstrap_pooled, interval, scores_by_order
from xskill.eval.results import PAPER_TABLE_1, per_order_rows, score_with_interval

SKILL_METRICS = ("nmi", "distribution_similarity", "retrieval/human_to_robot", "retrieval/robot_to_human",
                 "retrieval_other_episodes/human_to_robot", "retrieval_other_episodes/robot_to_human",
                 "retrieval_chance/human_to_robot", "twin_rank/human_to_robot", "twin_top1/human_to_robot",
                 "shared_prototypes")
CONDITION_ROWS = ("same", "cross_x1", "cross_x1.5", "tracked", "tracked_cross", "tracked_state", "task", "none")
# Conditions in the order the skill channel loses information, each differing from the one before
# by one part of XSkill: that part is where a drop between them is lost.
LOSS_CHAIN = (
    (None, "task", "the policy: the true sub-task given, it still fails"),
    ("task", "tracked", "the skill space: the prompt's own z in place of the true sub-task"),
    ("tracked", "same", "SAT: z read by SAT from the robot prompt's skill list in place of the tracked z"),
    ("same", "cross_x1", "the skill space across embodiments: the human prompt's z in place of the robot's"),
    ("cross_x1", "cross_x1.5", "speed: the human prompt played 1.5x faster"),
    # the split of the cross-embodiment loss, where the diagnostic ran (it needs paired videos)
    ("tracked", "tracked_cross", "the skill space across embodiments, without SAT: the human prompt's own z at the "
     "frame the robot tracker picks (diagnostic: paired videos)"),
    ("tracked_cross", "cross_x1", "SAT across embodiments: z read by SAT from the human prompt's list in place of its "
     "tracked z"),
    # a camera policy's tracker sees the joints alone; the diagnostic's also sees the objects' state
    ("tracked_state", "tracked", "the tracker on the joints alone in place of the joints and the objects' state "
     "(diagnostic: simulator state)"),
)


def _json(path: Path) -> Any:
    return json.loads(path.read_text()) if path.is_file() else None


def _last_check(curves: Path) -> dict[str, float] | None:
    if not curves.is_file():
        return None
    rows = [r for r in pq.read_table(curves).to_pylist() if r.get("closed_loop_score") is not None]
    if not rows:
        return None
    return {"step": rows[-1]["step"], "train_s": rows[-1].get("train_s"), "score": rows[-1]["closed_loop_score"],
            "full_success": rows[-1]["closed_loop_full_success"]}


def run_summary(run_dir: Path) -> dict[str, Any]:
    """Everything the report says about one run folder."""
    lock = _json(run_dir / "xskill.lock.json") or {"stages": {}}
    profile = yaml.safe_load((run_dir / "profile.yaml").read_text()) if (run_dir / "profile.yaml").is_file() else {}
    skill = _json(run_dir / "prototype-cluster" / "metrics.json") or {}
    order = list(load_stages())  # the DAG's order, not the lock file's
    stages = dict(sorted(lock["stages"].items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order)))
    return {
        "run": run_dir.name,
        "profile": profile.get("name"),
        "profile_values": profile,
        "condition": (profile.get("policy") or {}).get("condition", "z"),
        "prototypes": (profile.get("skill") or {}).get("prototypes"),
        "results": _json(run_dir / "evaluate" / "results.json"),
        "skill_space": {space: {k: skill[space][k] for k in SKILL_METRICS if k in skill.get(space, {})}
                        for space in ("trained", "untrained") if space in skill},
        "sat_heldout": _json(run_dir / "sat-train" / "metrics.json"),
        "policy_last_check": _last_check(run_dir / "policy-train" / "curves.parquet"),
        "stage_seconds": {name: round(entry["duration_s"], 1) for name, entry in stages.items()
                          if "duration_s" in entry and "adopted_from" not in entry},
        "stage_commits": {name: describe_version(entry.get("code_version")) for name, entry in stages.items()},
        "stage_code": {name: entry.get("code_modules") or {"(stage)": (entry.get("components") or {}).get("code")}
                       for name, entry in stages.items()},
        "adopted": {name: Path(entry["adopted_from"]).name for name, entry in lock["stages"].items()
                    if "adopted_from" in entry},
    }


def _rollout_rows(run_dir: Path) -> list[dict]:
    path = run_dir / "evaluate" / "rollouts.parquet"
    columns = ["condition", "prompt_id", "prompted", "seed", "score"]
    return pq.read_table(path, columns=columns).to_pylist() if path.is_file() else []


def score_losses(scores: dict[str, float], replicates: dict[str, np.ndarray] | None = None) -> list[dict[str, Any]]:
    """Per step of LOSS_CHAIN whose conditions were both evaluated: the score before and after and
    the part that differs (the first step starts from a perfect score, 1.0). With bootstrap
    replicates of the conditions, each step's paired 95 % interval of the loss, and whether it
    includes 0 (the step is within noise)."""
    rows = []
    for before, after, part in LOSS_CHAIN:
        if after in scores and (before is None or before in scores):
            start = 1.0 if before is None else scores[before]
            row = {"from": before or "perfect", "to": after, "score_from": start, "score_to": scores[after],
                   "lost": round(start - scores[after], 4), "part": part}
            if replicates and after in replicates and (before is None or before in replicates):
                lost = (1.0 if before is None else replicates[before]) - replicates[after]
                row["lost_ci"] = interval(lost)
                row["within_noise"] = row["lost_ci"][0] <= 0.0 <= row["lost_ci"][1]
            rows.append(row)
    return rows


def version_warnings(report: dict[str, Any]) -> list[str]:
    """A warning when the stages of the run and its siblings ran different code: a module that two
    of them read with different source (uncommitted edits included), or, for entries recorded
    before per-module hashes, one stage whose code hash differs between the run and a sibling.
    Commits are not compared: a docs-only commit between two stages changes no code."""
    seen: dict[str, dict[str, list[str]]] = {}  # module -> its source hash -> the stages that ran it
    for summary in [report, *(s for values in report["siblings"].values() for s in values.values())]:
        for stage, modules in summary.get("stage_code", {}).items():
            for module, digest in modules.items():
                key = f"{stage} code" if module == "(stage)" else module
                if digest is not None:
                    seen.setdefault(key, {}).setdefault(digest, []).append(f"{summary['run']}/{stage}")
    differing = {module: versions for module, versions in seen.items() if len(versions) > 1}
    if not differing:
        return []
    parts = [f"{module} ({' vs '.join(', '.join(where) for where in versions.values())})"
             for module, versions in sorted(differing.items())]
    return ["stages ran different code: " + "; ".join(parts)]


def _conditions_of(run_dir: Path, summary: dict, condition_runs: list[Path]) -> tuple[dict[str, float], list[dict]]:
    """A trained pipeline's scores and rollout rows: the run's conditions and those of its
    `policy.condition` siblings (task / none)."""
    scores, rows = {c: r["score"] for c, r in (summary["results"] or {}).items()}, _rollout_rows(run_dir)
    for folder in condition_runs:
        scores |= {c: r["score"] for c, r in (_json(folder / "evaluate" / "results.json") or {}).items()}
        rows += _rollout_rows(folder)
    return scores, rows


def over_seeds(pipelines: list[tuple[str, dict[str, float], list[dict]]], losses: list[dict]) -> dict[str, Any]:
    """Pipelines trained with different seeds, as (seed, scores, rollout rows): per condition every
    seed's score, their mean and an interval that resamples seeds, then prompts and rollouts
    (`bootstrap_over_seeds`). Marks each loss of `losses` (the first seed's) as noise unless every
    seed's own paired interval shows it, and adds the loss's interval over seeds."""
    conditions = [c for c in CONDITION_ROWS if all(c in scores for _, scores, _ in pipelines)]
    replicates = bootstrap_over_seeds([scores_by_order([r for r in rows if r["condition"] in conditions])
                                       for _, _, rows in pipelines])
    table = {c: {"score": float(np.mean([scores[c] for _, scores, _ in pipelines])), "ci": interval(replicates[c]),
                 "per_seed": {seed: scores[c] for seed, scores, _ in pipelines}} for c in conditions}
    per_seed_losses = [{(r["from"], r["to"]): r for r in score_losses(scores, bootstrap_pooled(scores_by_order(rows)))}
                       for _, scores, rows in pipelines]
    for row in losses:
        key = (row["from"], row["to"])
        mine = [seed_losses.get(key) for seed_losses in per_seed_losses]
        if any(m is None or "lost_ci" not in m for m in mine):
            row["seeds_with_it"] = sum(m is not None for m in mine)
            continue
        row["lost_by_seed"] = {seed: m["lost"] for (seed, _, _), m in zip(pipelines, mine, strict=True)}
        row["every_seed_shows_it"] = (all(m["lost_ci"][0] > 0 for m in mine) or all(m["lost_ci"][1] < 0 for m in mine))
        row["within_noise"] = not row["every_seed_shows_it"]
        before, after = row["from"], row["to"]
        if after in replicates and (before == "perfect" or before in replicates):
            row["lost_ci_over_seeds"] = interval((1.0 if before == "perfect" else replicates[before]) - replicates[after])
    return {"seeds": [seed for seed, _, _ in pipelines], "conditions": table}


def build_report(run_dir: Path, siblings: list[tuple[str, str, Path]]) -> dict[str, Any]:
    """The run and the sibling runs of its ablations, as (param, value, run folder). Siblings over
    `seed` are whole pipelines trained again; their own `policy.condition` siblings join them."""
    report = run_summary(run_dir) | {"commit": describe_version(code_version())}
    report["siblings"] = {}
    for param, value, sibling in siblings:
        report["siblings"].setdefault(param, {})[value] = run_summary(sibling)
    condition_runs = [sibling for param, _, sibling in siblings if param == "policy.condition"]
    scores, rows = _conditions_of(run_dir, report, condition_runs)
    report["losses"] = score_losses(scores, bootstrap_pooled(scores_by_order(rows)) if rows else None)
    seed_runs = [(value, sibling) for param, value, sibling in siblings if param == "seed"]
    if seed_runs and rows:
        pipelines = [(str(report["profile_values"].get("seed", 0)), scores, rows)]
        for value, sibling in seed_runs:
            theirs = sorted(sibling.parent.glob(f"{sibling.name}-policy.condition-*"))
            pipelines.append((value, *_conditions_of(sibling, report["siblings"]["seed"][value], theirs)))
            report["siblings"]["seed"][value]["condition_runs"] = [p.name for p in theirs]
        report["over_seeds"] = over_seeds(pipelines, report["losses"])
    report["warnings"] = version_warnings(report)
    return report


def _profile_value(profile: dict, key: str) -> Any:
    """A dotted profile key's value in a run's profile.yaml (None where it is not set)."""
    for part in key.split("."):
        profile = profile.get(part) if isinstance(profile, dict) else None
    return profile


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def _conditions_table(rows: list[tuple[str, dict | None]]) -> list[str]:
    lines = ["| run | condition | score [95 % interval] | full-sequence success | rollouts |", "|---|---|---|---|---|"]
    for name, results in rows:
        for condition in CONDITION_ROWS:
            if results and condition in results:
                r = results[condition]
                lines.append(f"| {name} | {condition} | {score_with_interval(r)} | {_pct(r['full_success'])} | {r['rollouts']} |")
    return lines


def _loss_cell(row: dict) -> str:
    text = _pct(row["lost"])
    if "lost_ci" in row:
        text += " [" + ", ".join(_pct(v) for v in row["lost_ci"]) + "]" + (" within noise" if row["within_noise"] else "")
    return text


def report_markdown(report: dict[str, Any]) -> str:
    k = report["prototypes"]
    paper = PAPER_TABLE_1.get(k, PAPER_TABLE_1[128])
    lines = [f"# Run {report['run']}", "",
             f"Profile `{report['profile']}` (every value in summary.json), policy.condition `{report['condition']}`, K = {k}; "
             f"report written at commit `{report['commit']}`.", ""]
    lines += [f"**Warning:** {w}." for w in report.get("warnings", [])]
    results = report["results"]
    lines += ["## Table 1", "", "% of prompted sub-tasks completed in the prompted order: the mean over the test orders "
              "[95 % bootstrap interval: prompts, then rollouts within each prompt, resampled within each order].", "",
              "| | Same x1 | Cross x1 | Cross x1.5 |", "|---|---|---|---|",
              f"| XSkill, paper (K = {k if k in PAPER_TABLE_1 else 128}) | {paper['same']} | {paper['cross_x1']} | {paper['cross_x1.5']} |"]
    decomposition = [(report["run"], results)]
    decomposition += [(s["run"], s["results"]) for s in report["siblings"].get("policy.condition", {}).values()]
    seeds = report.get("over_seeds")
    if results and "same" in results and seeds:
        table = seeds["conditions"]
        for seed in seeds["seeds"]:
            name = "this run" if seed == seeds["seeds"][0] else report["siblings"]["seed"][seed]["run"]
            seed_results = results if seed == seeds["seeds"][0] else report["siblings"]["seed"][seed]["results"]
            lines.append(f"| seed {seed} ({name}) | " + " | ".join(score_with_interval(seed_results.get(c))
                                                              for c in ("same", "cross_x1", "cross_x1.5")) + " |")
        lines.append(f"| **mean over seeds {', '.join(seeds['seeds'])}** | " + " | ".join(
            f"**{score_with_interval(table.get(c))}**" for c in ("same", "cross_x1", "cross_x1.5")) + " |")
        lines += ["", "Each seed is the whole pipeline trained again (other training draws and initialisations). "
                  "The mean's interval resamples the seeds (with replacement, as many as there are), then for each "
                  "drawn seed the prompts within each order and the rollouts within each prompt; a seed's own interval "
                  "resamples its prompts and rollouts only. With two seeds the interval over seeds is wide by "
                  "construction: half of its draws hold one seed twice.", "",
                  "| condition | " + " | ".join(f"seed {seed}" for seed in seeds["seeds"]) + " | mean [interval over seeds] |",
                  "|---|" + "---|" * (len(seeds["seeds"]) + 1)]
        lines += [f"| {c} | " + " | ".join(_pct(r["per_seed"][seed]) for seed in seeds["seeds"]) + f" | {score_with_interval(r)} |"
                  for c, r in table.items()]
    elif results and "same" in results:
        lines.append("| this run | " + " | ".join(score_with_interval(results.get(c)) for c in ("same", "cross_x1", "cross_x1.5")) + " |")
        every = {c: r for _, rs in decomposition for c, r in (rs or {}).items()}  # with the task / none siblings
        if any(r.get("orders") for r in every.values()):
            columns = [c for c in CONDITION_ROWS if c in every]
            lines += ["", "Per test order:", "", "| order | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns),
                      *per_order_rows(every, columns)]
    else:
        lines.append("| this run | not evaluated with skills | | |")
    if any(results for _, results in decomposition):
        lines += ["", "## Every condition (decomposition)", "", *_conditions_table(decomposition)]
    if report["losses"]:
        lines += ["", "## Where the score is lost", "",
                  "Each condition differs from the one before it by one part of XSkill. The interval of a loss is paired "
                  "(the same prompts and seeds resampled for both conditions); 'within noise' marks one that includes 0"
                  + (", or, with several seeds, one that not every seed's own interval shows." if seeds else "."), ""]
        if seeds:
            lines += ["| from | to | score | lost [95 % interval] | lost per seed | over seeds [interval] | part that differs |",
                      "|---|---|---|---|---|---|---|"]
            lines += [f"| {r['from']} | {r['to']} | {_pct(r['score_from'])} -> {_pct(r['score_to'])} | {_loss_cell(r)} | "
                      + (" / ".join(_pct(v) for v in r["lost_by_seed"].values()) if "lost_by_seed" in r
                         else f"seed {seeds['seeds'][0]} only")
                      + " | " + ("[" + ", ".join(_pct(v) for v in r["lost_ci_over_seeds"]) + "]" if "lost_ci_over_seeds" in r else "-")
                      + f" | {r['part'] if r['lost'] > 0 else 'nothing lost'} |" for r in report["losses"]]
        else:
            lines += ["| from | to | score | lost [95 % interval] | part that differs |", "|---|---|---|---|---|"]
            lines += [f"| {r['from']} | {r['to']} | {_pct(r['score_from'])} -> {_pct(r['score_to'])} | {_loss_cell(r)} | "
                      f"{r['part'] if r['lost'] > 0 else 'nothing lost'} |" for r in report["losses"]]
    for param, values in report["siblings"].items():
        if param in ("policy.condition", "seed") and (param != "seed" or seeds):
            continue
        columns = ("same", "cross_x1", "cross_x1.5", "tracked")
        lines += ["", f"## Ablation over {param}", "", "| value | Same x1 | Cross x1 | Cross x1.5 | tracked |",
                  "|---|---|---|---|---|"]
        rows = [(f"{_profile_value(report['profile_values'], param)} (this run)", report)] + list(values.items())
        for value, sibling in rows:
            r = sibling["results"] or {}
            lines.append(f"| {value} | " + " | ".join(score_with_interval(r.get(c)) for c in columns) + " |")
    space = report["skill_space"]
    if space:
        lines += ["", "## Skill space", "", "| metric | trained | untrained encoder |", "|---|---|---|"]
        for metric in SKILL_METRICS:
            if metric in space.get("trained", {}):
                lines.append(f"| {metric} | {space['trained'][metric]:.3f} | {space.get('untrained', {}).get(metric, float('nan')):.3f} |")
    if report["sat_heldout"]:
        sat = report["sat_heldout"]
        lines += ["", "## SAT on held-out demonstrations", "",
                  f"MSE {sat.get('mse', float('nan')):.4f} (predicting the mean: {sat.get('mean_baseline_mse', float('nan')):.4f}), "
                  f"cosine {sat.get('cosine', float('nan')):.3f}"
                  + (f", same nearest prototype {sat['prototype_match']:.3f}" if "prototype_match" in sat else "") + "."]
    if report["policy_last_check"]:
        check = report["policy_last_check"]
        lines += ["", f"Policy's last closed-loop check during training (step {check['step']}): score "
                      f"{_pct(check['score'])}, full success {_pct(check['full_success'])}."]
    lines += ["", "## Wall time per stage", "", "| stage | seconds |", "|---|---|"]
    lines += [f"| {name} | {seconds} |" for name, seconds in report["stage_seconds"].items()]
    lines += [f"| {name} | shared with {other} |" for name, other in report["adopted"].items()]
    lines += ["", "## Code that produced each stage", "", "Commit per stage (`+changes`: the checkout had uncommitted "
              "changes to the package, the profiles or the pins; `unknown`: not recorded).", ""]
    runs = [(report["run"], report)] + [(s["run"], s) for values in report["siblings"].values() for s in values.values()]
    stages = list(dict.fromkeys(stage for _, r in runs for stage in r["stage_commits"]))
    lines += ["| run | " + " | ".join(stages) + " |", "|---|" + "---|" * len(stages)]
    lines += [f"| {name} | " + " | ".join(r["stage_commits"].get(stage, "-") for stage in stages) + " |" for name, r in runs]
    return "\n".join(lines) + "\n"


def write_report(report: dict[str, Any], out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(report, indent=1, default=str))
    (out / "summary.md").write_text(report_markdown(report))
    return out / "summary.json", out / "summary.md"
