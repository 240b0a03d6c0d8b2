import numpy as np
import pytest

from rulealign.rewards import CASES, RewardTable, classify, format_reward, get_reward_funcs, make_action_reward


def completion(ans, think=True):
    body = ("<think>check</think>" if think else "") + f"<answer>{ans}</answer>"
    return [{"role": "assistant", "content": body}]


@pytest.mark.parametrize(
    "answer, truth, rule, case, score",
    [
        ("+Q", 1, "lower_band", "correct", 1.0),
        ("0", 1, "latch_heat", "latch_early_exit", -0.5),
        ("0", -1, "latch_cool", "latch_early_exit", -0.5),
        ("-Q", 1, "lower_band", "polarity_inversion", -0.75),
        ("+2Q", -2, "safety_high", "polarity_inversion", -0.75),
        ("garbage", 1, "lower_band", "invalid", -1.0),
        ("+F", 1, "lower_band", "invalid", -1.0),
        ("+2Q", 1, "lower_band", "other", 0.0),
        ("0", 1, "lower_band", "other", 0.0),  # zero is an early exit only for latch rules
        ("+Q", 0, "default", "other", 0.0),  # truth 0 has no polarity
    ],
)
def test_reward_table_rows(answer, truth, rule, case, score):
    fn = make_action_reward()
    got = fn(prompts=[[{"role": "user", "content": "T=+25.0 ... unit=Q"}]], completions=[completion(answer)],
             expert_action=[truth], rule=[rule], unit=["Q"])
    assert got == [score]
    from rulealign.text import parse_action
    assert CASES[classify([parse_action(completion(answer))], [truth], [rule])[0]] == case


def test_scores_are_data():
    fn = get_reward_funcs(["action"], {"latch_early_exit": -0.9, "invalid": -2.0})[0]
    got = fn(prompts=None, completions=[completion("0"), completion("x")], expert_action=[1, 1],
             rule=["latch_heat", "latch_heat"], unit=["Q", "Q"])
    assert got == [-0.9, -2.0]
    with pytest.raises(ValueError, match="allowed"):
        RewardTable.from_dict({"bonus": 1.0})
    with pytest.raises(ValueError, match="reward_funcs"):
        get_reward_funcs(["length"])


def test_unit_from_prompt_when_no_column():
    fn = make_action_reward()
    prompts = [[{"role": "user", "content": "T=+25.0 lo=+23.0 hi=+27.0 slo=+20.0 shi=+30.0 prev=0 unit=F"}]]
    assert fn(prompts=prompts, completions=[completion("+F")], expert_action=[1], rule=["lower_band"]) == [1.0]
    assert fn(prompts=prompts, completions=[completion("+Q")], expert_action=[1], rule=["lower_band"]) == [-1.0]


def test_logged_case_shares_sum_to_one():
    logged = {}
    fn = make_action_reward()
    answers = ["+Q", "0", "-Q", "x", "+2Q", "+Q", "+Q", "+Q"]
    fn(prompts=None, completions=[completion(a) for a in answers], expert_action=[1] * 8, rule=["latch_heat"] * 8,
       unit=["Q"] * 8, log_metric=lambda k, v: logged.__setitem__(k, v))
    shares = {k: v for k, v in logged.items() if k.startswith("cases/")}
    assert set(shares) == {f"cases/{c}" for c in CASES}
    assert np.isclose(sum(shares.values()), 1.0)
    assert shares["cases/correct"] == 0.5 and logged["rule_acc/latch_heat"] == 0.5


def test_format_reward():
    assert format_reward(completions=[completion("+Q"), completion("+Q", think=False), completion("?")],
                         unit=["Q"] * 3) == [1.0, 0.0, 0.0]




def test_verified_action_reward_pays_a_right_answer_only_through_the_rules_lines():
    from rulealign.rewards import REASONING_KEYS, get_reward_funcs
    from rulealign.states import mixed_states, states_to_columns
    from rulealign.teachers import RuleTeacher

    table = {"other": -0.2}
    (fn,) = get_reward_funcs(["action_verified"], table)
    (plain,) = get_reward_funcs(["action"], table)
    cols = states_to_columns(mixed_states(200, 5, "train", 1.0, threshold_fraction=0.9), ["Q"], "compact", 5)
    rows = [dict(zip(cols, v)) for v in zip(*cols.values())]
    kw = {k: cols[k] for k in (*REASONING_KEYS, "unit", "expert_action", "rule")}
    right = [RuleTeacher().trace(r) for r in rows]
    logged = {}
    assert fn(None, right, log_metric=logged.__setitem__, **kw) == [1.0] * len(rows)
    assert logged["verified/lucky"] == 0.0
    # the first line miscopied, the same answer: the action reward pays it, the verified one scores it `other`
    lucky = [c.replace("\n", "x\n", 2).replace("x\n", "\n", 1) for c in right]  # "x" at the end of line 1
    assert all(a != b for a, b in zip(lucky, right))
    assert plain(None, lucky, **kw) == [1.0] * len(rows)
    assert fn(None, lucky, log_metric=logged.__setitem__, **kw) == [-0.2] * len(rows)
    assert logged["verified/lucky"] == 1.0
    # a wrong answer after the rules' own lines keeps its table score (here a polarity inversion)
    signed = [i for i, r in enumerate(rows) if r["expert_action"] != 0]
    swap = {"<answer>+": "<answer>@", "<answer>-": "<answer>+", "<answer>@": "<answer>-"}
    inv = [right[i] for i in signed]
    for a, b in swap.items():
        inv = [c.replace(a, b) for c in inv]
    sub = {k: [v[i] for i in signed] for k, v in kw.items()}
    assert fn(None, inv, **sub) == plain(None, inv, **sub) == [-0.75] * len(signed)


def test_verified_action_reward_gates_right_answers_by_case_not_by_score():
    """A table may give a wrong case the score of `correct`; only right answers are checked against the lines."""
    import re

    from rulealign.rewards import REASONING_KEYS, get_reward_funcs
    from rulealign.states import mixed_states, states_to_columns
    from rulealign.teachers import RuleTeacher

    (fn,) = get_reward_funcs(["action_verified"], {"latch_early_exit": 1.0})
    cols = states_to_columns(mixed_states(400, 9, "train", 1.0, threshold_fraction=0.9), ["Q"], "compact", 9)
    rows = [r for r in (dict(zip(cols, v)) for v in zip(*cols.values())) if r["rule"] in ("latch_heat", "latch_cool")]
    assert rows
    kw = {k: [r[k] for r in rows] for k in (*REASONING_KEYS, "unit", "expert_action", "rule")}
    # a latch answered 0 (an early exit) after a miscopied first line: scored by the table, not turned into `other`
    exits = [re.sub(r"<answer>.*</answer>", "<answer>0</answer>", RuleTeacher().trace(r)).replace("\n", "x\n", 2)
             .replace("x\n", "\n", 1) for r in rows]
    assert fn(None, exits, **kw) == [1.0] * len(rows)
