"""Rule tables other than the thermal one, through the pipeline: the shipped tank and greenhouse tables, their
plants, their states and held-out families, Algorithm 1 on their closed loop, their report, and a table written
from the README's format alone going through the states and traces stages with no code."""

import json

import numpy as np
import pytest

from rulealign.agents import Decision
from rulealign.plants.table import linear_plant, rollout_expert, sample_episodes
from rulealign.ruletable import RuleTableError, load_table
from rulealign.ruletable.check import run_check
from rulealign.ruletable.engine import label
from rulealign.ruletable.rows import expert_of
from rulealign.ruletable.schema import table_from_dict
from rulealign.ruletable.text import parse_completion, teacher_trace
from rulealign.table_states import families, family_states, split_states

TANK, GREENHOUSE = load_table("tank"), load_table("greenhouse")


@pytest.mark.parametrize("name", ["tank", "greenhouse"])
def test_shipped_tables_pass_the_check(name):
    t = run_check(name, n_states=20_000, show=False)
    assert len(t.rules) >= 7


def test_the_two_tables_are_unlike_the_thermal_one_in_kind():
    assert len(GREENHOUSE.readings) == 2 and len(GREENHOUSE.actions) > 5
    actuators = {k for a in GREENHOUSE.actions for k in a.drive}
    assert actuators == {"heater", "vent", "mister"}
    # the greenhouse rules combine both readings
    assert any("T" in r.when_text and "H" in r.when_text for r in GREENHOUSE.rules if r.when is not None)
    # the tank's actions are asymmetric (three ways to fill, one to drain) and its alarm is held by a latch
    fills = [a for a in TANK.actions if a.drive.get("pump", 0) > 0]
    drains = [a for a in TANK.actions if a.drive.get("valve", 0) > 0]
    assert len(fills) == 3 and len(drains) == 1
    held = TANK.rule("alarm_held")
    assert "prev == alarm" in held.when_text and held.then == "alarm"


def test_the_tank_alarm_holds_until_the_level_falls_below_the_reset_level():
    s = {"L": 700, "L_low": 450, "L_high": 550, "L_alarm": 800, "L_reset": 680, "L_dry": 200}
    alarm = TANK.value_of_action("alarm")
    assert expert_of(TANK, {**{k: v / 10 for k, v in s.items()}, "a_prev": alarm})[1] == "alarm_held"
    assert expert_of(TANK, {**{k: v / 10 for k, v in s.items()}, "a_prev": 0})[1] == "high"
    below = {**s, "L": 679}
    assert expert_of(TANK, {**{k: v / 10 for k, v in below.items()}, "a_prev": alarm})[1] == "high"


@pytest.mark.parametrize("table", [TANK, GREENHOUSE], ids=["tank", "greenhouse"])
def test_expert_rollouts_follow_the_rules_and_stay_in_the_declared_ranges(table):
    plant = linear_plant(table)
    rng = np.random.default_rng(0)
    r = rollout_expert(plant, sample_episodes(plant, 8, rng), 60, rng)
    a, idx = label(table, r)
    assert (a == r["expert_action"]).all() and (idx == r["rule"]).all()
    for q in table.readings:
        assert r[q.name].min() >= q.range[0] * q.scale and r[q.name].max() <= q.range[1] * q.scale
    assert 0.2 < r["in_range"].mean() < 1.0
    prev = r["a_prev"].reshape(8, 60)
    acts = r["expert_action"].reshape(8, 60)
    assert (prev[:, 1:] == acts[:, :-1]).all()  # each step's previous action is the one executed before


def test_a_plant_section_names_its_errors():
    import yaml

    from rulealign.ruletable.schema import SHIPPED

    d = yaml.safe_load((SHIPPED / "tank.yaml").read_text())
    d["plant"]["readings"]["L"]["drive"] = {"pumpp": 1.0}
    with pytest.raises(RuleTableError, match="plant.readings.L.drive.pumpp: no action drives this actuator"):
        linear_plant(table_from_dict(d, "t.yaml"))
    d = yaml.safe_load((SHIPPED / "tank.yaml").read_text())
    d["plant"]["in_range"] = "L >= L_lo"
    with pytest.raises(RuleTableError, match="plant.in_range: unknown name 'L_lo'"):
        linear_plant(table_from_dict(d, "t.yaml"))


@pytest.mark.parametrize("table", [TANK, GREENHOUSE], ids=["tank", "greenhouse"])
def test_split_states_mix_rollouts_and_ranges_and_cover_every_rule(table):
    s = split_states(table, 6000, 7, "train", trajectory_fraction=0.3)
    assert 0.25 < (s["source"] == 0).mean() < 0.35
    a, idx = label(table, s)
    assert (a == s["expert_action"]).all()
    shares = np.bincount(s["rule"], minlength=len(table.rules)) / len(s["rule"])
    assert shares.min() > 0.01, dict(zip(table.rule_names, shares))
    assert set(np.unique(s["a_prev"])) == set(table.action_values)
    test = split_states(table, 500, 7, "test")
    assert not np.array_equal(test["L" if table is TANK else "T"][:50], s["L" if table is TANK else "T"][:50])


def test_families_cover_each_declared_range_end_and_past_the_limits():
    fams = families(TANK)
    assert {"L_low_end", "L_high_end", "L_set_low", "band_high", "past_limits"} <= set(fams)
    lo = family_states(TANK, "L_low_end", 400)
    assert lo["L"].max() <= 150 and lo["L"].min() >= 0
    hi = family_states(TANK, "L_set_high", 400)
    assert hi["L_set"].min() >= int(10 * (70 - 0.15 * 45)) - 1
    past = family_states(TANK, "past_limits", 400)
    outer_hi, outer_lo = past["L_alarm"], past["L_dry"]
    assert ((past["L"] > outer_hi) | (past["L"] < outer_lo)).all()
    a, _ = label(TANK, past)
    assert (a == past["expert_action"]).all()
    again = family_states(TANK, "past_limits", 400)
    assert np.array_equal(again["L"], past["L"])  # a fixed held-out set


def test_family_rows_are_the_familys_labelled_states_without_prompts():
    from rulealign.heldout import family_rows

    rows = family_rows("H_high_end", 50, table=GREENHOUSE)
    s = family_states(GREENHOUSE, "H_high_end", 50)
    assert "prompt" not in rows[0] and {"H", "H_max", "a_prev", "expert_action", "rule"} <= set(rows[0])
    assert [r["H"] for r in rows] == (s["H"] / 10).tolist()
    assert [r["rule"] for r in rows] == [GREENHOUSE.rule_names[i] for i in s["rule"]]


class _Agent:
    """A controller that answers with the rules' trace, wrong on the first attempt for some rules."""

    def __init__(self, table, wrong_first=()):
        self.table, self.wrong_first, self.hinted = table, set(wrong_first), 0

    def act(self, rows, hints=None, do_sample=None, seed=None):
        from rulealign.ruletable.rows import state_of

        out = []
        for i, r in enumerate(rows):
            a, rule = expert_of(self.table, r)
            text = teacher_trace(self.table, state_of(self.table, r))
            if hints is None and rule in self.wrong_first:
                text = "<answer>nonsense</answer>"
            if hints is not None and hints[i]:
                self.hinted += 1
                assert hints[i].startswith("Wait...")
            out.append(Decision(text, parse_completion(self.table, text).action, 10, 0.01))
        return out


def test_algorithm_1_on_a_table_closed_loop_retries_with_hints_and_falls_back_to_the_rules():
    from rulealign.table_eval import closed_loop, metrics

    hrbc = closed_loop(TANK, None, 6, 40, 7, 3, progress=False)
    agent = _Agent(TANK, wrong_first={"low"})
    recs = closed_loop(TANK, agent, 6, 40, 7, 3, progress=False)
    m, mh = metrics(recs, TANK), metrics(hrbc, TANK)
    lows = [r for r in recs if r["rule"] == "low"]
    assert lows and all(not r["first_ok"] and r["accepted"] and r["attempts"] == 2 for r in lows)
    assert agent.hinted == len(lows)
    assert m["accuracy"] == 1.0 and m["first_attempt_accuracy"] == pytest.approx(1 - len(lows) / len(recs))
    assert m["per_rule_first_attempt"]["low"] == 0.0 and m["fallback_rate"] == 0.0
    # the validator makes every executed action the rules' one: the same trajectory as HRBC's
    assert [r["L"] for r in recs] == [r["L"] for r in hrbc] and m["in_range_rate"] == mh["in_range_rate"]


def test_a_table_report_is_computed_from_its_records(tmp_path):
    from rulealign.report.table import build_table_report
    from rulealign.table_eval import closed_loop, generalization, metrics

    for ctrl, agent in (("hrbc", None), ("agent", _Agent(TANK, wrong_first={"rest"}))):
        for proto in ("closed_loop", "generalization"):
            recs = (closed_loop(TANK, agent, 3, 20, 7, 2, progress=False) if proto == "closed_loop"
                    else generalization(TANK, agent, ["sampled", "past_limits"], 50))
            d = tmp_path / "eval" / ctrl / proto
            d.mkdir(parents=True)
            (d / "records.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
            if ctrl == "agent" and proto == "generalization":
                want = metrics(recs, TANK)["per_family"]
    out = build_table_report(str(tmp_path / "eval"), str(tmp_path / "report"), "tank")
    numbers = json.loads((out / "report.json").read_text())
    assert numbers["agent"]["generalization"]["per_family"] == want
    md = (out / "report.md").read_text()
    assert "| sampled |" in md and "| past_limits |" in md and "HRBC in range" in md
    assert (out / "episode.png").is_file() and (out / "families.png").is_file()


PRESSURE = """
name: vessel
description: A pressure vessel kept near its setpoint by a compressor, with a relief valve.
readings:
  P: {unit: bar, range: [0, 20], decimals: 1}
params:
  P_set: {range: [4, 12]}
  band: {range: [0.2, 1.5]}
  relief_gap: {range: [1, 4]}
thresholds:
  P_low: {value: P_set - band, short: lo}
  P_high: {value: P_set + band, short: hi}
  P_relief: {value: P_set + band + relief_gap, short: relief}
actions:
  vent: {text: RELIEF, drive: {valve: 1}}
  hold: {text: HOLD}
  pump: {text: PUMP, drive: {compressor: 1}}
rules:
  - {name: relief, when: P >= P_relief, then: vent}
  - {name: above, when: P > P_high, then: hold}
  - {name: below, when: P < P_low, then: pump}
  - {name: steady, then: keep}
plant:
  readings:
    P: {start: [1, 18], drive: {compressor: 0.4, valve: -2.0}, disturbance: [-0.3, -0.05], noise: 0.02}
  in_range: P >= P_low and P <= P_high
"""


def test_a_table_written_from_the_format_alone_goes_through_the_states_and_traces_stages(tmp_path):
    """No code: a YAML file and two stage configs that name it."""
    from datasets import load_from_disk

    from rulealign.stages.states import StatesConfig, build_states
    from rulealign.stages.traces import TracesConfig, build_traces

    p = tmp_path / "vessel.yaml"
    p.write_text(PRESSURE)
    assert run_check(str(p), n_states=5000, show=False).rule_names == ("relief", "above", "below", "steady")
    build_states(StatesConfig(rules=str(p), out=str(tmp_path / "states"), n=2000, n_test=100))
    build_traces(TracesConfig(rules=str(p), states=str(tmp_path / "states"), out=str(tmp_path / "traces"), n=500))
    ds = load_from_disk(str(tmp_path / "traces"))["train"]
    assert len(ds) == 500 and set(ds["rule"]) == {"relief", "above", "below", "steady"}
    row = ds[0]
    assert row["prompt"][0]["content"].startswith("P=+") and "prev=" in row["prompt"][0]["content"]
    assert parse_completion(load_table(str(p)), row["completion"][0]["content"]).action == row["expert_action"]
    assert (tmp_path / "states" / "rule_table.yaml").read_text() == PRESSURE


def test_the_readme_format_example_is_a_valid_table_that_goes_through_the_first_stages(tmp_path):
    """The README's "Your rules" example, as written, checks and makes states and traces."""
    import re
    from pathlib import Path

    from rulealign.stages.states import StatesConfig, build_states
    from rulealign.stages.traces import TracesConfig, build_traces

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## Your rules", 1)[1].split("\n## ", 1)[0]
    block = next(b for b in re.findall(r"```yaml\n(.*?)```", section, re.S) if b.startswith("name:"))
    p = tmp_path / "readme_table.yaml"
    p.write_text(block)
    t = run_check(str(p), n_states=5000, show=False)
    assert "keep_pumping" in t.rule_names
    build_states(StatesConfig(rules=str(p), out=str(tmp_path / "states"), n=1000, n_test=100))
    build_traces(TracesConfig(rules=str(p), states=str(tmp_path / "states"), out=str(tmp_path / "traces"), n=300))


def test_act_reads_a_table_state_by_its_thresholds_or_its_params_and_names_bad_fields():
    from rulealign.act import normalize_table_state
    from rulealign.ruletable.engine import params_scaled, thresholds

    p = {"L_set": 50.0, "band": 3.0, "alarm_gap": 10.0, "reset_drop": 4.0, "dry_gap": 8.0}
    by_params = normalize_table_state(TANK, {"L": 61.0, **p, "a_prev": -1}, "x:1")
    th = thresholds(TANK, params_scaled(TANK, p))
    assert by_params["L_alarm"] == th["L_alarm"] / 10 == 63.0 and by_params["L_reset"] == 59.0
    assert expert_of(TANK, by_params)[1] == "alarm_held"
    assert normalize_table_state(TANK, {"L": 61.0, **{k: by_params[k] for k in th}}, "x:2")["a_prev"] == 0
    with pytest.raises(ValueError, match=r"x:3: field 'a_prev'=7; allowed: the action values \[-1, 0, 1, 2, 3\]"):
        normalize_table_state(TANK, {"L": 61.0, **p, "a_prev": 7}, "x:3")
    with pytest.raises(ValueError, match="x:4: give either all of the thresholds"):
        normalize_table_state(TANK, {"L": 61.0, "L_set": 50.0}, "x:4")
    with pytest.raises(ValueError, match="x:5: field 'L'"):
        normalize_table_state(TANK, {"L": "high", **p}, "x:5")


def test_end_fraction_puts_readings_at_the_ends_of_their_ranges():
    plain = split_states(TANK, 20_000, 7, "train", end_fraction=0.0)
    ends = split_states(TANK, 20_000, 7, "train", end_fraction=0.1)
    at_top = lambda s: float(((s["L"] == 1000) & (s["source"] == 1)).mean())  # noqa: E731
    assert at_top(plain) < 0.002 and at_top(ends) > 0.01  # 0.1 x (top half) x (the end itself half) of 70 %
    assert ends["L"].min() >= 0 and ends["L"].max() <= 1000


def test_reading_end_fraction_trains_each_readings_end_regions():
    green = load_table("greenhouse")
    plain = split_states(green, 20_000, 7, "train", trajectory_fraction=0.0)
    ends = split_states(green, 20_000, 7, "train", trajectory_fraction=0.0, reading_end_fraction=0.3)
    # H 10-15 %: in the low end region (0-15 %), far from every humidity limit (30-95 %)
    teens = lambda s: float(((s["H"] >= 100) & (s["H"] < 150)).mean())  # noqa: E731
    assert teens(ends) > 2 * teens(plain)
    top = lambda s: float((s["T"] >= 410).mean())  # noqa: E731  T in 41-50 degC, its highest 15 %
    assert top(ends) > top(plain) + 0.05
    for q in green.readings:
        lo, hi = (round(x * q.scale) for x in q.range)
        assert ends[q.name].min() >= lo and ends[q.name].max() <= hi
    a, _ = label(green, ends)
    assert (a == ends["expert_action"]).all()


def test_near_fraction_sets_the_share_of_readings_on_or_beside_a_threshold():
    from rulealign.ruletable.sample import reading_pairs

    green = load_table("greenhouse")
    plain = split_states(green, 20_000, 7, "train", trajectory_fraction=0.0, far_fraction=0.0)
    near = split_states(green, 20_000, 7, "train", trajectory_fraction=0.0, far_fraction=0.0, near_fraction=0.7)

    def beside(s, reading):  # within ten steps (1.0 degC, 1.0 %) of a threshold the reading is compared with
        gap = np.min([np.abs(s[reading] - s[o]) for o in reading_pairs(green)[reading]], axis=0)
        return float((gap <= 10).mean())

    for q in green.readings:
        assert beside(near, q.name) > beside(plain, q.name) + 0.2
    a, _ = label(green, near)
    assert (a == near["expert_action"]).all()
    from rulealign.stages.states import StatesConfig

    with pytest.raises(ValueError, match="near_fraction"):
        StatesConfig(rules="greenhouse", near_fraction=1.5)


def test_digit_boundary_fraction_trains_the_values_where_a_reading_gains_a_digit():
    from rulealign.ruletable.sample import digit_boundaries

    assert digit_boundaries(0, 1000, 10) == [100]  # H 0-100 %: 10.0 (100.0 is the range's end)
    assert digit_boundaries(-1000, 2500, 10) == [-100, 100, 1000]  # T -100-250 degC
    assert digit_boundaries(0, 99, 10) == []
    green = load_table("greenhouse")
    plain = split_states(green, 20_000, 7, "train", trajectory_fraction=0.0)
    at = split_states(green, 20_000, 7, "train", trajectory_fraction=0.0, digit_boundary_fraction=0.05)
    ten = lambda s: int((s["H"] == 100).sum())  # noqa: E731
    assert ten(at) > 10 * max(ten(plain), 1)
    near = lambda s: float((np.abs(s["H"] - 100) <= 10).mean())  # noqa: E731  9.0-11.0 %
    assert near(at) > near(plain) + 0.02
    assert at["H"].min() >= 0 and at["H"].max() <= 1000
    a, _ = label(green, at)
    assert (a == at["expert_action"]).all()


def test_grpo_prompt_state_draws_come_from_the_states_stage_manifest(tmp_path):
    from rulealign.artifacts import write_json_atomic
    from rulealign.stages.grpo import state_draws

    with pytest.raises(FileNotFoundError, match="prompt_state_draws"):
        state_draws(str(tmp_path))
    write_json_atomic(tmp_path / "manifest.json", {"config": {"end_fraction": 0.1, "digit_boundary_fraction": 0.05,
                                                              "far_fraction": 0.1, "n": 80000}})
    draws = state_draws(str(tmp_path))
    assert draws == {"end_fraction": 0.1, "digit_boundary_fraction": 0.05}  # the rare-case draws, not n or far
    green = load_table("greenhouse")
    from rulealign.ruletable.sample import sample_states

    pool = sample_states(green, 5000, np.random.default_rng(0), near_fraction=0.9, rule_fraction=0.05, **draws)
    plain = sample_states(green, 5000, np.random.default_rng(0), near_fraction=0.9, rule_fraction=0.05)
    assert (pool["H"] == 100).sum() > 5 * max((plain["H"] == 100).sum(), 1)


def test_sampled_retries_are_asked_at_the_retry_temperature():
    from rulealign.table_eval import closed_loop

    class Sampler(_Agent):
        def __init__(self, table):
            super().__init__(table, wrong_first={"low", "high"})
            self.backend = type("B", (), {"temperature": 0.3})()
            self.calls = []

        def act(self, rows, hints=None, do_sample=None, seed=None):
            self.calls.append((bool(do_sample), self.backend.temperature, hints is not None))
            return super().act(rows, hints, do_sample, seed)

    agent = Sampler(TANK)
    closed_loop(TANK, agent, 4, 30, 7, 3, progress=False, retry_temperature=1.0)
    assert {c for c in agent.calls if c[2]} == {(True, 1.0, True)}  # every retry: hinted, sampled at 1.0
    assert {c for c in agent.calls if not c[2]} == {(False, 0.3, False)}  # first answers greedy
    assert agent.backend.temperature == 0.3


def test_an_api_controller_is_asked_the_tables_rules_in_words_and_scored_on_its_families():
    """Protocol (ii)'s path for any table: the `full` prompt states the table's rules; the answers parse."""
    import re
    from types import SimpleNamespace

    from rulealign.agents import ActionAgent, OpenAIBackend
    from rulealign.table_eval import generalization, metrics

    seen = []

    class Completions:
        def create(self, model, messages, max_tokens, temperature):
            seen.append(messages)
            user = messages[-1]["content"]
            vals = {k: float(v) for k, v in re.findall(r"(L\w*) = (-?\d+\.\d)", user)}
            prev = re.search(r"previous action = ([A-Z0-9]+)", user).group(1)
            row = {**vals, "a_prev": next(a.value for a in TANK.actions if a.text == prev)}
            a, _ = expert_of(TANK, row)
            text = f"<think>checked</think><answer>{TANK.action_of_value(a).text}</answer>"
            return SimpleNamespace(choices=[SimpleNamespace(message=SimpleNamespace(content=text))],
                                   usage=SimpleNamespace(completion_tokens=5))

    client = SimpleNamespace(chat=SimpleNamespace(completions=Completions()))
    agent = ActionAgent(OpenAIBackend("fake", client=client, max_concurrency=2), "full", table=TANK)
    recs = generalization(TANK, agent, ["sampled", "past_limits"], 40)
    system = seen[0][0]["content"]
    assert "tank level controller" in system and "1. overflow: if L >= L_alarm, answer ALARM." in system
    assert "2. alarm_held: if the previous action was ALARM and L >= L_reset" in system
    assert "one of: ALARM, STOP, P1, P2, P3." in system
    m = metrics(recs, TANK)
    assert m["first_attempt_accuracy"] == 1.0 and m["per_family"]["past_limits"]["n"] == 40


def test_shift_fraction_gives_readings_one_integer_digit_off_a_threshold():
    from rulealign.ruletable.sample import _int_digits

    plain = split_states(TANK, 20_000, 7, "train", trajectory_fraction=0.0)
    shifted = split_states(TANK, 20_000, 7, "train", trajectory_fraction=0.0, shift_fraction=0.2)
    one_digit = lambda s: float((_int_digits(s["L"], 10) == 1).mean())  # noqa: E731  level below 10.0 %
    # the tank's thresholds are two-digit levels, so a shifted level is 0.0-9.9 (100.0, the range's top, is rare)
    assert one_digit(shifted) > one_digit(plain) + 0.1
    assert shifted["L"].min() >= 0 and shifted["L"].max() <= 1000
    _, idx = label(TANK, {k: v for k, v in shifted.items() if k not in ("expert_action", "rule", "source")})
    assert (idx == shifted["rule"]).all()  # labelled after the shift


def test_digit_helpers_shift_and_stratify_integer_digits():
    from rulealign.ruletable.sample import _int_digits, digit_shifted, digit_strata

    rng = np.random.default_rng(0)
    t = np.repeat(np.array([1097, 174, -49, 2500, 0]), 2000)  # tenths: 109.7, 17.4, -4.9, 250.0, 0.0
    v = digit_shifted(t, -1000, 2500, 10, rng)
    assert ((v >= -1000) & (v <= 2500)).all()
    assert (np.abs(_int_digits(v, 10) - _int_digits(t, 10)) == 1).all()  # every one has a digit more or fewer
    assert ((v < 0) == (t < 0)).all()  # the sign kept (0.0 counts as positive)
    assert set(_int_digits(v[t == 174], 10)) == {1, 3}  # both ways where the range allows
    assert set(_int_digits(v[t == 2500], 10)) == {2}  # 250.0: only fewer (no 4-digit values in range)
    assert (digit_shifted(np.full(2000, 500), 0, 1000, 10, rng) == 1000).mean() < 0.05  # 50.0: 100.0 is rare
    s = digit_strata(-300, 1200, 10, 30_000, rng)  # the thermal T_set range -30..120 degC
    share = np.bincount(_int_digits(s, 10), minlength=4)[1:] / len(s)
    assert np.allclose(share, 1 / 3, atol=0.02) and s.min() >= -300 and s.max() <= 1200
    assert (s < 0).any() and (s >= 1000).any()
    top = digit_strata(0, 1000, 10, 30_000, rng)  # 0..100: the one 3-digit value stays rare
    assert (top == 1000).mean() < 0.01


def test_param_end_fraction_trains_specs_with_several_params_at_their_ends():
    green = load_table("greenhouse")
    plain = split_states(green, 20_000, 7, "train", trajectory_fraction=0.0)
    ends = split_states(green, 20_000, 7, "train", trajectory_fraction=0.0, param_end_fraction=0.4)
    # the frost limit just below zero takes a low setpoint and a wide band and gap at once
    below_zero = lambda s: float(((s["T_frost"] < 0) & (s["T_frost"] > -10)).mean())  # noqa: E731
    assert below_zero(ends) > 2 * below_zero(plain)
    for p in green.params:
        lo, hi = (round(x * p.scale) for x in p.range)
        assert ends[p.name].min() >= lo and ends[p.name].max() <= hi
    lowest = lambda s: float((s["T_set"] <= 150).mean())  # noqa: E731  T_set in 12-15 degC, its lowest 15 %
    assert lowest(ends) > lowest(plain) + 0.1


def test_states_near_a_latched_comparison_carry_the_previous_action_that_reads_it():
    from rulealign.ruletable.sample import prev_gates

    assert prev_gates(TANK) == {"L": {"L_reset": [-1]}}  # alarm_held: `prev == alarm and L >= L_reset`
    green = load_table("greenhouse")
    assert prev_gates(green)["T"] == {"T_mid": [1, 4, 5]}  # warm_up: prev in [heat, heat_vent, heat_mist]
    plain = split_states(TANK, 20_000, 7, "train", trajectory_fraction=0.0)
    s = split_states(TANK, 20_000, 7, "train", trajectory_fraction=0.0, prev_gate_fraction=0.5)
    alarm = lambda s, near: float((s["a_prev"][near] == -1).mean())  # noqa: E731
    # a uniform a_prev reads the latch's reset comparison after ALARM in a fifth of the states near L_reset
    near_reset = lambda s: np.abs(s["L"] - s["L_reset"]) <= 10  # noqa: E731
    assert alarm(s, near_reset(s)) > alarm(plain, near_reset(plain)) + 0.15
    near_low = lambda s: np.abs(s["L"] - s["L_low"]) <= 10  # noqa: E731  read under any previous action: unchanged
    assert abs(alarm(s, near_low(s)) - alarm(plain, near_low(plain))) < 0.05
