"""The paper's metric (prompted sub-tasks done in the prompted order) and its summary over rollouts."""

import numpy as np
import pytest

from xskill.eval.metrics import (
    bootstrap_over_seeds,
    bootstrap_pooled,
    in_order_completed,
    interval,
    pooled_summary,
    scores_by_order,
    summarise_rollouts,
)
from xskill.eval.transitions import demonstrated_transitions, transition_outcomes

PROMPT = ("microwave", "kettle", "light_switch", "slide_cabinet")


def test_in_order_match_is_greedy_over_time():
    assert in_order_completed(PROMPT, ["microwave", "kettle", "light_switch", "slide_cabinet"]) == 4
    assert in_order_completed(PROMPT, ["kettle", "microwave", "light_switch"]) == 1  # kettle first is out of order
    assert in_order_completed(PROMPT, ["microwave", "slide_cabinet", "kettle"]) == 2
    assert in_order_completed(PROMPT, []) == 0


def test_transitions_count_who_reached_each_step_and_who_passed_it():
    done_all, stuck_after_one, out_of_order = list(PROMPT), ["microwave", "light_switch"], ["kettle", "microwave"]
    outcomes = transition_outcomes([PROMPT] * 3, [done_all, stuck_after_one, out_of_order])
    assert outcomes[("start", "microwave")] == {"reached": 3, "passed": 3, "out_of_order": 0}  # kettle-first matches microwave later
    # both failures there did another sub-task: the light switch in the kettle's place, the kettle too early
    assert outcomes[("microwave", "kettle")] == {"reached": 3, "passed": 1, "out_of_order": 2}
    assert outcomes[("kettle", "light_switch")] == {"reached": 1, "passed": 1, "out_of_order": 0}
    assert outcomes[("light_switch", "slide_cabinet")] == {"reached": 1, "passed": 1, "out_of_order": 0}
    stalled = transition_outcomes([PROMPT], [["microwave"]])
    assert stalled[("microwave", "kettle")] == {"reached": 1, "passed": 0, "out_of_order": 0}
    demos = demonstrated_transitions([PROMPT, ("kettle", "microwave"), ("microwave", "kettle")])
    assert demos[("microwave", "kettle")] == 2 and demos[("start", "kettle")] == 1 and ("kettle", "light_switch") in demos


def test_summary_over_rollouts_of_two_prompts():
    other = ("kettle", "microwave")
    summary = summarise_rollouts(
        [PROMPT, PROMPT, other],
        [["microwave", "kettle", "light_switch", "slide_cabinet"], ["kettle"], ["kettle", "microwave"]],
    )
    assert summary["rollouts"] == 3
    assert summary["score"] == pytest.approx((1.0 + 0.0 + 1.0) / 3)
    assert summary["full_success"] == pytest.approx(2 / 3)
    assert summary["per_task"] == pytest.approx({"kettle": 1.0, "microwave": 2 / 3, "light_switch": 1 / 3,
                                                 "slide_cabinet": 1 / 3})


def _rows(condition, order, scores, prompt_id="p0"):
    return [{"condition": condition, "prompted": list(order), "prompt_id": prompt_id, "seed": seed, "score": score,
             "completed": list(order[: round(score * len(order))])} for seed, score in enumerate(scores)]


def test_pooled_score_weighs_each_order_equally_and_its_interval_covers_it():
    other = ("kettle", "microwave")
    rows = _rows("same", PROMPT, [1.0] * 10) + _rows("same", other, [0.0, 0.5] * 20)
    summary = pooled_summary(rows)
    assert summary["score"] == pytest.approx((1.0 + 0.25) / 2)  # not the mean over the 50 rollouts (0.4)
    assert summary["orders"][">".join(PROMPT)]["ci"] == [1.0, 1.0]  # no spread, no interval
    low, high = summary["ci"]
    assert low < summary["score"] < high and high - low < 0.2


def test_paired_replicates_make_a_condition_against_itself_exactly_zero():
    rng = np.random.default_rng(0)
    scores = list(rng.choice([0.0, 0.25, 0.5, 0.75, 1.0], size=50))
    rows = _rows("a", PROMPT, scores) + _rows("b", PROMPT, scores) + _rows("c", PROMPT, [min(1.0, s + 0.25) for s in scores])
    replicates = bootstrap_pooled(scores_by_order(rows))
    assert interval(replicates["a"] - replicates["b"]) == [0.0, 0.0]
    low, high = interval(replicates["c"] - replicates["a"])
    assert 0.0 < low <= high <= 0.25  # paired: a shift of every rollout is not lost in the spread of scores


def test_rollouts_that_share_a_prompt_are_resampled_with_it():
    """Two prompts of one order, one always done and one never: the rollouts within a prompt agree,
    so the spread is the prompts'. Resampled as 100 independent rollouts, the interval would be a
    few points wide; with the prompt drawn first it spans both prompts' outcomes."""
    rows = _rows("same", PROMPT, [1.0] * 50, "p0") + _rows("same", PROMPT, [0.0] * 50, "p1")
    (replicates,) = bootstrap_pooled(scores_by_order(rows)).values()
    low, high = interval(replicates)
    assert low == 0.0 and high == 1.0
    one_prompt = _rows("same", PROMPT, [1.0, 0.0] * 50, "p0")
    (flat,) = bootstrap_pooled(scores_by_order(one_prompt)).values()
    assert interval(flat)[1] - interval(flat)[0] < 0.25


def test_every_prompt_of_an_order_needs_the_same_rollout_count():
    rows = _rows("same", PROMPT, [1.0] * 5, "p0") + _rows("same", PROMPT, [1.0] * 4, "p1")
    with pytest.raises(ValueError, match="same number of rollouts"):
        bootstrap_pooled(scores_by_order(rows))


def test_seeds_are_resampled_before_rollouts():
    """Two trained pipelines whose rollouts agree within each but differ between them: the interval
    over seeds spans the gap between the two; each one's own interval does not."""
    seed0 = scores_by_order(_rows("same", PROMPT, [1.0] * 50))
    seed1 = scores_by_order(_rows("same", PROMPT, [0.5] * 50))
    replicates = bootstrap_over_seeds([seed0, seed1])
    assert interval(replicates["same"]) == [0.5, 1.0]
    assert np.mean(replicates["same"]) == pytest.approx(0.75, abs=0.03)
    assert interval(bootstrap_over_seeds([seed0, seed0])["same"]) == [1.0, 1.0]
