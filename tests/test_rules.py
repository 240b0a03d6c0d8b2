import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import reference_rule

from rulealign.rules import RULE_ACTION, RULES, expert_action, expert_action_for_spec, expert_action_tenths
from rulealign.spec import RequirementSpec

SPEC = RequirementSpec(T_set=25.0)  # lo 23, hi 27, slo 20, shi 30


@pytest.mark.parametrize(
    "T, a_prev, rule",
    [
        (35.0, 0, "safety_high"), (30.0, 2, "safety_high"), (30.0, -2, "safety_high"),
        (15.0, 0, "safety_low"), (20.0, -2, "safety_low"), (20.0, 2, "safety_low"),
        (29.9, 0, "upper_band"), (27.1, -1, "upper_band"), (27.1, 1, "upper_band"),
        (20.1, 0, "lower_band"), (22.9, 1, "lower_band"), (22.9, -1, "lower_band"),
        (25.0, 1, "latch_heat"), (25.0, 2, "latch_heat"),
        (25.0, -1, "latch_cool"), (25.0, -2, "latch_cool"),
        (25.0, 0, "default"),
    ],
)
def test_every_row(T, a_prev, rule):
    a, r = expert_action_for_spec(SPEC, T, a_prev)
    assert r == rule and a == RULE_ACTION[rule]


BOUNDARIES = {  # T exactly on each threshold, and one tenth either side, for every a_prev
    30.0: "safety_high", 29.9: "upper_band", 30.1: "safety_high",
    20.0: "safety_low", 20.1: "lower_band", 19.9: "safety_low",
    27.0: None, 27.1: "upper_band", 26.9: None,
    23.0: None, 22.9: "lower_band", 23.1: None,
}
LATCH = {2: "latch_heat", 1: "latch_heat", 0: "default", -1: "latch_cool", -2: "latch_cool"}


@pytest.mark.parametrize("T", sorted(BOUNDARIES))
@pytest.mark.parametrize("a_prev", [-2, -1, 0, 1, 2])
def test_boundaries(T, a_prev):
    expected = BOUNDARIES[T] or LATCH[a_prev]
    a, r = expert_action_for_spec(SPEC, T, a_prev)
    assert r == expected, (T, a_prev)
    assert a == RULE_ACTION[expected]


def test_rounding_as_shown():
    # 29.96 is shown as 30.0 and is therefore on the safety limit
    assert expert_action_for_spec(SPEC, 29.96, 0)[1] == "safety_high"
    assert expert_action_for_spec(SPEC, 29.94, 0)[1] == "upper_band"


tenth = st.integers(min_value=-600, max_value=900)


@settings(max_examples=500, deadline=None)
@given(T=tenth, T_set=st.integers(0, 400), band=st.integers(1, 40), extra=st.integers(1, 60),
       a_prev=st.integers(-2, 2))
def test_property_against_plain_reading(T, T_set, band, extra, a_prev):
    margin = band + extra
    lo, hi, slo, shi = (T_set - band) / 10, (T_set + band) / 10, (T_set - margin) / 10, (T_set + margin) / 10
    ref_a, ref_r = reference_rule(T / 10, lo, hi, slo, shi, a_prev)
    a, idx = expert_action(T / 10, T_set / 10, a_prev, band / 10, margin / 10)
    assert (int(a), RULES[int(idx)]) == (ref_a, ref_r)


def test_vectorised_matches_scalar():
    rng = np.random.default_rng(0)
    n = 20_000
    T = rng.integers(-300, 700, n)
    s = rng.integers(0, 400, n)
    prev = rng.integers(-2, 3, n)
    a, idx = expert_action_tenths(T, s - 20, s + 20, s - 50, s + 50, prev)
    for i in range(0, n, 97):
        ref = reference_rule(T[i] / 10, (s[i] - 20) / 10, (s[i] + 20) / 10, (s[i] - 50) / 10, (s[i] + 50) / 10,
                             int(prev[i]))
        assert (int(a[i]), RULES[idx[i]]) == ref
