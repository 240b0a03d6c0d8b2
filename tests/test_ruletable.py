"""Rule tables: the thermal table reproduces the built-in controller exactly (labels, thresholds, prompts, traces,
reward cases), `rulealign rules check` names what is wrong in a table, and the sampler covers every rule."""

import numpy as np
import pytest
import thermal_reference as ref
from reference import reference_rule

from rulealign import rules as thermal_rules
from rulealign.ruletable import RuleTableError, engine, load_table, sample
from rulealign.ruletable import rewards as table_rewards
from rulealign.ruletable import text as ttext
from rulealign.ruletable.check import main as check_main
from rulealign.ruletable.check import run_check
from rulealign.ruletable.schema import SHIPPED, table_from_dict
from rulealign.states import sample_spec_states

THERMAL = load_table("thermal")


@pytest.fixture(scope="module")
def spec_states():
    arr = sample_spec_states(50_000, np.random.default_rng(3))
    arr["T"][:500] = np.random.default_rng(4).integers(-1000, 2501, 500)  # the declared range's ends too
    labels = [reference_rule(*(arr[k][i] / 10 for k in ("T", "T_low", "T_high", "T_safe_low", "T_safe_high")),
                             int(arr["a_prev"][i])) for i in range(len(arr["T"]))]
    arr["expert_action"] = np.array([a for a, _ in labels])
    arr["rule"] = np.array([thermal_rules.RULES.index(r) for _, r in labels])
    return arr


def _state(arr, i):
    return {k: int(arr[k][i]) for k in ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev")}


def test_thermal_table_labels_and_thresholds_match_the_builtin_rules(spec_states):
    a = spec_states
    act, idx = engine.label(THERMAL, a)
    assert (act == a["expert_action"]).all() and (idx == a["rule"]).all()
    assert THERMAL.rule_names == thermal_rules.RULES
    params = {"T_set": a["T_set"], "band": a["T_high"] - a["T_set"], "safety_margin": a["T_safe_high"] - a["T_set"]}
    th = engine.thresholds(THERMAL, params)
    for k in ("T_low", "T_high", "T_safe_low", "T_safe_high"):
        assert (th[k] == a[k]).all(), k


def test_thermal_table_writes_the_builtin_prompts_and_traces(spec_states):
    for i in range(0, 3000, 3):
        st = _state(spec_states, i)
        u = ("Q", "F", "kWh")[i % 3]
        args = [st[k] for k in ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev")]
        for style in ("compact", "full"):
            assert ttext.render_prompt(THERMAL, st, u, style) == ref.render_prompt(*args, u, style)
        for style in ("digits", "brief"):
            assert ttext.teacher_trace(THERMAL, st, u, style) == ref.trace(st, u, style)
        assert ttext.unit_of_prompt(THERMAL, ttext.render_prompt(THERMAL, st, u, "full")) == u


def test_thermal_table_parses_and_scores_like_the_builtin_reward_table(spec_states):
    rng = np.random.default_rng(0)
    for c, want in [("<answer>+2Q</answer>", 2), ("<think>x</think><answer> -Q </answer>", -1),
                    ("<answer>+2F</answer>", None), ("<answer>0</answer>\n", 0), ("<answer>+1Q</answer>", None),
                    ("no tags", None), (None, None), (7, None), ("<answer>-2Q</answer>x", None),
                    ([{"role": "assistant", "content": "<answer>-2Q</answer>"}], -2)]:
        assert ttext.parse_completion(THERMAL, c, "Q").action == want, c
    assert ttext.parse_completion(THERMAL, "<think>a</think><answer>+Q</answer>", "Q").reasoning == "a"
    n = len(spec_states["T"])
    pred = rng.integers(-2, 3, n)
    pred[rng.random(n) < 0.1] = -99
    names = np.array(thermal_rules.RULES, dtype=object)[spec_states["rule"]]
    assert THERMAL.rewards.cases == ref.CASES
    assert (table_rewards.classify(THERMAL, pred, spec_states["expert_action"], names)
            == ref.classify(pred, spec_states["expert_action"], names)).all()
    assert table_rewards.scores(THERMAL).tolist() == [1.0, -0.5, -0.75, -1.0, 0.0]
    with pytest.raises(ValueError, match="latch_early_exit"):
        table_rewards.scores(THERMAL, {"latch_exit": 1.0})


def test_thermal_hints_are_the_builtin_hints():
    for r in THERMAL.rule_names:
        for v in (0, 1):
            assert ttext.rule_hint(THERMAL, r, "safety_low", v) == ref.rule_hint(r, "safety_low", v)
    assert [ttext.rule_of_action(THERMAL, a) for a in (-2, -1, 0, 1, 2)] == [
        "safety_high", None, "default", None, "safety_low"]


def test_sampler_covers_every_rule_previous_action_and_threshold():
    s = sample.sample_states(THERMAL, 20_000, np.random.default_rng(1))
    counts = np.bincount(s["rule"], minlength=7) / 20_000
    assert counts.min() > 0.03, counts
    assert set(np.unique(s["a_prev"])) == {-2, -1, 0, 1, 2}
    assert (s["safety_margin"] > s["band"]).all()
    assert sample.on_threshold(THERMAL, s).mean() > 0.05
    assert s["T"].min() >= -1000 and s["T"].max() <= 2500 and s["T"].max() > 2000  # the range's far end is drawn
    hot = sample.sample_states(THERMAL, 2000, np.random.default_rng(2), readings={"T": (150, 250)})
    assert hot["T"].min() >= 1500
    with pytest.raises(ValueError, match="readings range 'X'"):
        sample.sample_states(THERMAL, 10, np.random.default_rng(0), readings={"X": (0, 1)})


@pytest.mark.parametrize("name", ["thermal", "tank", "greenhouse"])
def test_one_state_labels_and_conditions_agree_with_the_vectorized_engine(name):
    from rulealign.ruletable import table_named
    from rulealign.ruletable.expr import comparisons

    table = table_named(name)
    s = sample.sample_states(table, 3000, np.random.default_rng(5), near_fraction=0.6, far_fraction=0.2)
    action, idx = engine.label(table, s)
    nodes = [r.when for r in table.rules if r.when is not None]
    nodes += [c for n in nodes for c in comparisons(n)]
    held = [engine.condition_holds(table, n, s) for n in nodes]
    for i in range(3000):
        one = {k: int(v[i]) for k, v in s.items()}
        assert engine.label_scalar(table, one) == (action[i], idx[i])
        assert [engine.holds_scalar(table, n, one) for n in nodes] == [bool(np.broadcast_to(h, (3000,))[i])
                                                                        for h in held]
    assert len(set(idx.tolist())) == len(table.rules)  # every rule fires somewhere: each branch is compared


def _thermal_dict():
    import yaml

    return yaml.safe_load((SHIPPED / "thermal.yaml").read_text())


@pytest.mark.parametrize("edit, where, problem", [
    (lambda d: d["rules"][2].update(when="T > T_hi"), "rule upper_band.when", "unknown name 'T_hi'"),
    (lambda d: d["rules"][0].update(then="cool3"), "rule safety_high.then", "unknown action 'cool3'"),
    (lambda d: d["rules"][6].update(when="prev == idle"), "rule default.when", "the last rule has a condition"),
    (lambda d: d["rules"][0].update(when="T >= = T_safe_high"), "rule safety_high.when", "cannot read"),
    (lambda d: d["rules"][0].update(when="T >= 30"), "rule safety_high.when", "name the number as a threshold"),
    (lambda d: d["thresholds"].update(T_low="T_set - bandwidth"), "thresholds.T_low.value", "unknown name"),
    (lambda d: d["actions"].update({False: {"text": "x"}}), "actions", "boolean False"),
    (lambda d: d["actions"]["cool"].update(value=-2), "actions.cool.value", "-2"),
    (lambda d: d["actions"]["cool"].update(text="-2{unit}"), "actions.cool.text", "another action's text"),
    (lambda d: d["readings"]["T"].update(range=[5, 1]), "readings.T.range", "is empty"),
    (lambda d: d["rewards"]["worse"][0].update(rule=["latch"]), "rewards.worse.latch_early_exit.rule",
     "unknown rule 'latch'"),
    (lambda d: d.update(rule=[]), "<top level>.rule", "unknown field"),
])
def test_table_errors_name_the_entry_and_field(edit, where, problem):
    d = _thermal_dict()
    edit(d)
    with pytest.raises(RuleTableError) as e:
        table_from_dict(d, "t.yaml")
    assert e.value.where == where and problem in str(e.value), str(e.value)


def test_check_finds_unreachable_rules_and_crossing_thresholds(tmp_path, capsys):
    import yaml

    d = _thermal_dict()
    d["rules"].insert(0, d["rules"].pop(2))  # upper_band first: T >= T_safe_high implies T > T_high
    p = tmp_path / "order.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(RuleTableError, match="rule safety_high: no state within the declared ranges reaches it"):
        run_check(str(p), n_states=5000, show=False)
    d = _thermal_dict()
    del d["constraints"]
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(RuleTableError, match="can cross within the declared params"):
        run_check(str(p), n_states=5000, show=False)
    assert check_main(["check", str(p)]) == 2
    assert "can cross" in capsys.readouterr().err
    assert check_main(["check", "thermal"]) == 0
    out = capsys.readouterr().out
    for r in THERMAL.rule_names:
        assert f"yes {r}" in out or f"prev 0 {r}" in out or "prev +" in out
    assert "prompt:     T=" in out and "ACTION one of: -2Q, -Q, 0, +Q, +2Q" in out


def test_a_missing_table_lists_the_shipped_ones():
    with pytest.raises(FileNotFoundError, match="shipped tables: .*thermal"):
        load_table("no-such-table")


def test_a_rule_failing_on_a_line_already_written_is_skipped():
    import yaml

    from rulealign.ruletable.schema import SHIPPED as shipped

    d = yaml.safe_load((shipped / "greenhouse.yaml").read_text())
    plain = table_from_dict(dict(d, reasoning={"skip_repeated": False}))
    green = table_from_dict(dict(d, reasoning={"skip_repeated": True}))
    assert load_table("greenhouse").reasoning["skip_repeated"] == green.reasoning["skip_repeated"]  # shipped: skips
    s = {"T": 150, "H": 500, "T_set": 150, "T_band": 30, "frost_gap": 80, "H_low": 400, "H_high": 800, "a_prev": 0}
    s.update(engine.thresholds(green, s))
    assert ttext.reasoning_lines(plain, s)[0].count("T lo ++ 11 52 > no") == 3  # off: every rule's line
    lines, action, rule = ttext.reasoning_lines(green, s)
    # hot_dry and hot both fail on `T hi`, cold_humid, cold_dry and cold on `T lo`: each written once
    assert lines == ["T frost ++ 10 > no", "T hi ++ 11 58 < no", "T lo ++ 11 52 > no", "H hmax ++ 58 < no",
                     "H hmin ++ 54 > no", "prev IDLE no", "rest"]
    assert (action, rule) == (0, "rest")
    hot = dict(s, T=225)  # T hi holds, H hmin fails: hot_dry's line differs from hot's, both written
    lines, _, rule = ttext.reasoning_lines(green, hot)
    assert lines[1:] == ["T hi ++ 21 > H hmin ++ 54 > no", "T hi ++ 21 > yes hot"] and rule == "hot"
    brief, _, _ = ttext.reasoning_lines(green, s, style="brief")
    assert brief[0].count("T>18.0 no") == 1 and brief[0].count("T<12.0 no") == 1


def test_full_width_pairs_compare_every_number_in_the_same_digit_positions():
    import yaml

    from rulealign.ruletable.schema import SHIPPED as shipped

    d = yaml.safe_load((shipped / "greenhouse.yaml").read_text())
    plain = table_from_dict(dict(d, reasoning={}))
    wide = table_from_dict(dict(d, reasoning={"full_width_pairs": True}))
    assert ttext.pair_widths(wide)["H"] == 4 and ttext.pair_widths(wide)["T"] == 3  # 100.0 %: 1000 tenths

    def lines(t, H):
        s = {"T": 150, "H": H, "T_set": 150, "T_band": 30, "frost_gap": 80, "H_low": 400, "H_high": 888, "a_prev": 0}
        s.update(engine.thresholds(t, s))
        return ttext.reasoning_lines(t, s)[0]

    # 10.0 and 100.0 against 88.8: without it 3 pairs for one and 4 for the other, with it 4 for both
    assert "H hmax ++ 18 < no" in lines(plain, 100) and "H hmax ++ 10 > yes humid" in lines(plain, 1000)
    assert "H hmax ++ 00 18 < no" in lines(wide, 100) and "H hmax ++ 10 > yes humid" in lines(wide, 1000)
    assert [x for x in lines(wide, 573) if x.startswith("T ")] == [x for x in lines(plain, 573) if x.startswith("T ")]
    assert lines(wide, 573)[-1] == lines(plain, 573)[-1] == "rest"
    with pytest.raises(RuleTableError, match="full_width_pairs"):
        table_from_dict(dict(d, reasoning={"full_width_pairs": "yes please"}))
