"""The paper's metric (prompted sub-tasks done in the prompted order) and its summary over rollouts."""

import pytest

from xskill.eval.metrics import in_order_completed, summarise_rollouts

PROMPT = ("microwave", "kettle", "light_switch", "slide_cabinet")


def test_in_order_match_is_greedy_over_time():
    assert in_order_completed(PROMPT, ["microwave", "kettle", "light_switch", "slide_cabinet"]) == 4
    assert in_order_completed(PROMPT, ["kettle", "microwave", "light_switch"]) == 1  # kettle first is out of order
    assert in_order_completed(PROMPT, ["microwave", "slide_cabinet", "kettle"]) == 2
    assert in_order_completed(PROMPT, []) == 0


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
