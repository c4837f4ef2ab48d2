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


def results_table(summary: dict, profile: Profile) -> str:
    columns = ["same"] + [f"cross_x{s:g}" for s in profile.eval.speeds]
    heads = ["Same x1"] + [f"Cross x{s:g}" for s in profile.eval.speeds]
    k = profile.skill.prototypes
    paper = PAPER_TABLE_1.get(k, PAPER_TABLE_1[128])
    n = summary[columns[0]]["rollouts"]
    lines = [
        f"# Results: profile {profile.name}, K = {k}, {n} rollouts per condition",
        "",
        "% of prompted sub-tasks completed in the prompted order (greedy in-order match).",
        "",
        "| method | " + " | ".join(heads) + " |",
        "|---|" + "---|" * len(heads),
        f"| XSkill, paper (K = {k if k in PAPER_TABLE_1 else 128}) | " + " | ".join(str(paper.get(c, "-")) for c in columns) + " |",
        "| xskill, this run | " + " | ".join(_cell(summary, c) for c in columns) + " |",
        "| full-sequence success, this run | " + " | ".join(_cell(summary, c, "full_success") for c in columns) + " |",
        "",
        "Controls (no SAT; the prompt's embodiment does not apply):",
        "",
        "| control | score | full-sequence success |",
        "|---|---|---|",
        f"| oracle z (the robot prompt's own z at each step) | {_cell(summary, 'oracle')} | {_cell(summary, 'oracle', 'full_success')} |",
        f"| z = 0 (no skill conditioning) | {_cell(summary, 'zero')} | {_cell(summary, 'zero', 'full_success')} |",
        "",
        "Per sub-task completion (any order), %:",
        "",
    ]
    conditions = [c for c in summary]
    tasks = sorted({t for c in conditions for t in summary[c]["per_task"]})
    lines += ["| condition | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
    for c in conditions:
        lines.append(f"| {c} | " + " | ".join(f"{100 * summary[c]['per_task'].get(t, 0):.0f}" for t in tasks) + " |")
    return "\n".join(lines) + "\n"


def ablation_table(param: str, variants: list[tuple[str, dict | None]], speeds: list[float]) -> str:
    """One row per value of `param` (and the paper's row where it reports that K)."""
    columns = ["same"] + [f"cross_x{s:g}" for s in speeds]
    heads = ["Same x1"] + [f"Cross x{s:g}" for s in speeds]
    lines = [f"# Ablation over {param}", "", "% of prompted sub-tasks completed in order.", "",
             f"| {param} | " + " | ".join(heads) + " | paper: " + " / ".join(heads) + " |",
             "|---|" + "---|" * (len(heads) + 1)]
    for value, summary in variants:
        ours = " | ".join(_cell(summary, c) for c in columns) if summary else " | ".join("not run" for _ in columns)
        paper = "-"
        if param == "skill.prototypes" and value.isdigit() and int(value) in PAPER_TABLE_1:
            paper = " / ".join(str(PAPER_TABLE_1[int(value)].get(c, "-")) for c in columns)
        lines.append(f"| {value} | {ours} | {paper} |")
    return "\n".join(lines) + "\n"
