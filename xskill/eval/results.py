"""The results table, laid out as the paper's Table 1 with the paper's numbers beside ours."""

from __future__ import annotations

from xskill.config import Profile

# XSkill, Franka kitchen, % of prompted sub-tasks done in order (paper Table 1 and the K ablation).
PAPER_TABLE_1 = {
    32: {"same": 91.6, "cross_x1": 67.5, "cross_x1.5": 48.7},
    128: {"same": 95.8, "cross_x1": 89.4, "cross_x1.5": 70.2},
    256: {"same": 98.3, "cross_x1": 86.6, "cross_x1.5": 76.7},
    512: {"same": 97.5, "cross_x1": 90.7, "cross_x1.5": 71.8},
}


def _cell(summary: dict, condition: str, key: str = "score") -> str:
    return f"{100 * summary[condition][key]:.1f}" if condition in summary else "-"


def score_with_interval(result: dict | None) -> str:
    """'75.0 [67.5, 82.0]': the score and its 95 % interval in %, where it has one."""
    if not result:
        return "-"
    text = f"{100 * result['score']:.1f}"
    if result.get("ci"):
        text += " [" + ", ".join(f"{100 * v:.1f}" for v in result["ci"]) + "]"
    return text


def per_order_rows(summary: dict, columns: list[str]) -> list[str]:
    """One table row per order: its score and interval under each column."""
    orders = sorted({o for c in columns if c in summary for o in summary[c].get("orders", {})})
    return [f"| {order.replace('>', ' > ')} | " + " | ".join(
        score_with_interval(summary.get(c, {}).get("orders", {}).get(order)) for c in columns) + " |" for order in orders]


CONTROL_LABELS = {
    "tracked": "tracked z: the robot prompt's own z at its frame nearest the current state",
    "tracked_cross": "tracked human z (diagnostic, paired videos): the human prompt's own z at the frame the robot "
                     "tracker picks",
    "tracked_state": "tracked z on the simulator state (diagnostic, camera policies): the robot prompt's own z at "
                     "its frame nearest the current joints and objects' state",
    "task": "task: the first prompted sub-task not yet done, one-hot (upper bound of a skill channel)",
    "none": "none: no skill conditioning",
}


def table_1_columns(speeds: list[float]) -> tuple[list[str], list[str]]:
    return ["same"] + [f"cross_x{s:g}" for s in speeds], ["Same x1"] + [f"Cross x{s:g}" for s in speeds]


def results_table(summary: dict, profile: Profile) -> str:
    k = profile.skill.prototypes
    first = next(iter(summary.values()))
    n, orders = first["rollouts"], len(first.get("orders", {})) or 1
    lines = [
        f"# Results: profile {profile.name}, policy.condition = {profile.policy.condition}, K = {k}, "
        f"{n} rollouts per condition over {orders} test order(s)",
        "",
        "% of prompted sub-tasks completed in the prompted order (greedy in-order match): the mean over the "
        "test orders, [95 % bootstrap interval: prompts, then rollouts within each prompt, resampled within each order].",
        "",
    ]
    if profile.policy.condition == "z":
        columns, heads = table_1_columns(profile.eval.speeds)
        controls = [c for c in ("tracked", "tracked_cross", "tracked_state") if c in summary]
        paper = PAPER_TABLE_1.get(k, PAPER_TABLE_1[128])
        lines += [
            "| method | " + " | ".join(heads) + " |",
            "|---|" + "---|" * len(heads),
            f"| XSkill, paper (K = {k if k in PAPER_TABLE_1 else 128}) | " + " | ".join(str(paper.get(c, "-")) for c in columns) + " |",
            "| xskill, this run | " + " | ".join(score_with_interval(summary.get(c)) for c in columns) + " |",
            "| full-sequence success, this run | " + " | ".join(_cell(summary, c, "full_success") for c in columns) + " |",
            "",
            *(f"Control without SAT: {CONTROL_LABELS[c]}: score {score_with_interval(summary.get(c))}, "
              f"full-sequence success {_cell(summary, c, 'full_success')}." for c in controls),
            "", "Per test order:", "",
            "| order | " + " | ".join(heads + controls) + " |", "|---|" + "---|" * (len(heads) + len(controls)),
            *per_order_rows(summary, columns + controls),
        ]
    else:
        condition = profile.policy.condition
        lines += [
            "| condition | score | full-sequence success |",
            "|---|---|---|",
            f"| {CONTROL_LABELS[condition]} | {score_with_interval(summary.get(condition))} | {_cell(summary, condition, 'full_success')} |",
            "", "Per test order:", "", f"| order | {condition} |", "|---|---|", *per_order_rows(summary, [condition]),
        ]
    lines += ["", "Per sub-task completion (any order), %:", ""]
    conditions = list(summary)
    tasks = sorted({t for c in conditions for t in summary[c]["per_task"]})
    lines += ["| condition | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
    for c in conditions:
        lines.append(f"| {c} | " + " | ".join(f"{100 * summary[c]['per_task'].get(t, 0):.0f}" for t in tasks) + " |")
    return "\n".join(lines) + "\n"


def ablation_table(param: str, variants: list[tuple[str, dict | None]], speeds: list[float]) -> str:
    """One row per value of `param` over every condition any variant evaluated (and the paper's row
    where it reports that K)."""
    columns, heads = table_1_columns(speeds)
    seen = {c for _, summary in variants if summary for c in summary}
    extra = [c for c in CONTROL_LABELS if c in seen]
    columns, heads = columns + extra, heads + extra
    lines = [f"# Ablation over {param}", "", "% of prompted sub-tasks completed in order.", "",
             f"| {param} | " + " | ".join(heads) + " | paper: " + " / ".join(heads[:1 + len(speeds)]) + " |",
             "|---|" + "---|" * (len(heads) + 1)]
    for value, summary in variants:
        ours = " | ".join(score_with_interval(summary.get(c)) for c in columns) if summary else " | ".join("not run" for _ in columns)
        paper = "-"
        if param == "skill.prototypes" and value.isdigit() and int(value) in PAPER_TABLE_1:
            paper = " / ".join(str(PAPER_TABLE_1[int(value)].get(c, "-")) for c in columns[: 1 + len(speeds)])
        lines.append(f"| {value} | {ours} | {paper} |")
    return "\n".join(lines) + "\n"
