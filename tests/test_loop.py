import numpy as np
import pytest

from rulealign.agents import Decision
from rulealign.loop import LoopConfig, RuleActionAgent, TwinValidator, run_closed_loop, run_static
from rulealign.metrics import summarize
from rulealign.plants.base import in_range, rollout_hrbc
from rulealign.reprompting import EmptyRepromptAgent, TeacherRepromptAgent
from rulealign.scenarios import sample_scenarios
from rulealign.states import expert_of, state_of
from rulealign.teachers import RuleTeacher
from rulealign.text import action_text


class Scripted:
    """Right except on chosen (episode, step): wrong for the first `k` attempts there."""

    def __init__(self, wrong: dict, invalid_at=()):
        self.wrong, self.invalid_at, self.seen_hints = wrong, set(invalid_at), {}
        self.attempt = {}

    def act(self, rows, hints=None, do_sample=None, seed=None):
        out = []
        for r, h in zip(rows, hints or [None] * len(rows)):
            key = (r["episode"], r["step"])
            k = self.attempt.get(key, 0)
            self.attempt[key] = k + 1
            self.seen_hints.setdefault(key, []).append(h)
            a = expert_of(state_of(r))[0]
            if k < self.wrong.get(key, 0):
                a = -a if a != 0 else 1
            good = f"<think>x</think><answer>{action_text(a)}</answer>"
            text = "garbage" if key in self.invalid_at and k == 0 else good
            out.append(Decision(text, None if text == "garbage" else a, 3, 0.0))
        return out


def test_scripted_outcomes_hints_and_fallback():
    scn = sample_scenarios(3, 12, seed=1, kind="feasible")
    agent = Scripted({(0, 3): 1, (1, 5): 2, (2, 7): 5}, invalid_at={(0, 9)})
    recs = run_closed_loop(scn, agent, LoopConfig(n_max=3), TeacherRepromptAgent(RuleTeacher()), progress=False)
    by = {(r["episode"], r["step"]): r for r in recs}
    assert by[(0, 0)]["outcome"] == "pass" and by[(0, 0)]["n_attempts"] == 1
    assert by[(0, 3)]["outcome"] == "reprompt_success" and by[(0, 3)]["n_attempts"] == 2
    assert by[(1, 5)]["outcome"] == "reprompt_success" and by[(1, 5)]["n_attempts"] == 3
    r = by[(2, 7)]
    assert r["outcome"] == "failure" and r["n_attempts"] == 3 and r["fallback"]
    assert r["executed_action"] == r["expert_action"] != r["final_action"]
    assert by[(0, 9)]["outcome"] == "reprompt_success" and by[(0, 9)]["attempts"][0]["agent_action"] is None
    # each retry saw the hint the reprompt agent wrote after the previous attempt
    hints = agent.seen_hints[(1, 5)]
    assert hints[0] is None and hints[1].startswith("Wait...") and hints[2].startswith("Wait...")
    assert [a["hint"] for a in by[(1, 5)]["attempts"]] == hints
    assert agent.seen_hints[(0, 0)] == [None]
    s = summarize(recs)
    assert s["outcomes"] == {"pass": 36 - 4, "reprompt_success": 3, "failure": 1}
    assert s["accuracy"] == pytest.approx(35 / 36) and s["first_attempt_accuracy"] == pytest.approx(32 / 36)
    assert s["avg_reprompts"] == pytest.approx((1 + 2 + 2 + 1) / 36)


def test_empty_reprompt_passes_no_hint():
    scn = sample_scenarios(1, 5, seed=1)
    agent = Scripted({(0, 2): 1})
    run_closed_loop(scn, agent, LoopConfig(), EmptyRepromptAgent(), progress=False)
    assert agent.seen_hints[(0, 2)] == [None, None]


def test_hrbc_through_the_loop_matches_simulate():
    scn = sample_scenarios(6, 300, seed=7)
    recs = run_closed_loop(scn, RuleActionAgent(), LoopConfig(), None, progress=False)
    s = summarize(recs)
    assert s["accuracy"] == 1.0 and s["avg_reprompts"] == 0.0 and s["format_consistency"] == 1.0
    r = rollout_hrbc(scn)
    ir = in_range(r.T, r.thresholds["T_low"], r.thresholds["T_high"])
    assert s["in_range_rate"] == pytest.approx(ir.mean(), abs=1e-12)
    T = np.array([x["T_exact"] for x in recs]).reshape(300, 6).T  # records are step-major
    assert np.allclose(T, r.T)


def test_static_and_twin():
    rows = [dict(T=31.0, T_low=23.0, T_high=27.0, T_safe_low=20.0, T_safe_high=30.0, T_out=40.0, a_prev=0, unit="Q",
                 episode=0, step=i) for i in range(3)]
    recs = run_static(rows, RuleActionAgent(), LoopConfig())
    assert all(r["final_correct"] for r in recs)
    tw = TwinValidator()
    # at 31 degC with 40 degC outside: heating leaves the envelope further, full cooling brings it back
    assert list(tw.check(rows[:2], [2, -2])) == [False, True]
    with pytest.raises(ValueError, match="allowed"):
        LoopConfig(validator="oracle")


def test_twin_accepts_the_best_action_when_none_is_safe():
    row = dict(T=10.0, T_low=23.0, T_high=27.0, T_safe_low=20.0, T_safe_high=30.0, T_out=-20.0, a_prev=2, unit="Q")
    assert list(TwinValidator().check([row] * 3, [2, 1, -2])) == [True, False, False]
    assert list(TwinValidator().check([row], [None])) == [False]


class HintUser:
    """Wrong without a hint, right with one: what a hint-following action agent would do."""

    def __init__(self):
        self.calls = []

    def act(self, rows, hints=None, do_sample=None, seed=None):
        self.calls.append((len(rows), do_sample))
        out = []
        for r, h in zip(rows, hints or [None] * len(rows)):
            a = expert_of(state_of(r))[0]
            a = a if h else (-a if a != 0 else 1)
            out.append(Decision(f"<think>x</think><answer>{action_text(a)}</answer>", a, 3, 0.0))
        return out


class Leaker:
    def hints(self, failures, seed=0):
        return [f"Wait... the answer is {action_text(expert_of(state_of(f))[0])}" for f in failures]


def test_compare_reprompters_same_failures_every_arm():
    from rulealign.reprompting import compare_reprompters, summarize_comparison

    scn = sample_scenarios(2, 6, seed=3, kind="feasible")
    recs = run_closed_loop(scn, RuleActionAgent(), LoopConfig(n_max=1), None, progress=False)
    keys = ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "T_out", "a_prev", "unit")
    failures = [{**{k: r[k] for k in keys}, "rule": r["rule"], "expert_action": r["expert_action"],
                 "completion": "<answer>?</answer>", "wrong_action": None} for r in recs]
    agent = HintUser()
    arms = {"rule_teacher": TeacherRepromptAgent(RuleTeacher()), "empty": EmptyRepromptAgent(), "leaker": Leaker()}
    summary, records = compare_reprompters(agent, arms, failures, n_max=3, retry_temperatures=[0.0, 1.0])
    res = {(r["arm"], r["retry_temperature"]): r for r in summary["results"]}
    assert set(res) == {(a, t) for a in arms for t in (0.0, 1.0)}
    for t in (0.0, 1.0):
        assert res[("rule_teacher", t)]["reprompt_success_rate"] == 1.0
        assert res[("empty", t)]["reprompt_success_rate"] == 0.0
        # every leaked hint is dropped (the retry then sees no hint) and counted
        assert res[("leaker", t)]["reprompt_success_rate"] == 0.0
        assert res[("leaker", t)]["leaked_hints"] == 2 * len(failures)
    assert len(records) == 3 * 2 * len(failures)
    assert all(r["attempts"] == 2 for r in records if r["arm"] == "rule_teacher")
    assert all(r["attempts"] == 3 and r["hints"] == [None, None] for r in records if r["arm"] == "empty")
    assert summarize_comparison(records, 3) == summary
    assert {s for _, s in agent.calls} == {False, True}


def test_comparison_with_no_failures_saves_and_reports(tmp_path):
    from rulealign.report import load_comparisons, reprompt_table
    from rulealign.reprompting import compare_reprompters, save_comparison

    summary, records = compare_reprompters(HintUser(), {"empty": EmptyRepromptAgent()}, [], 3, [0.0])
    assert records == [] and summary["results"] == []
    summary["n_failures"] = 0
    save_comparison(tmp_path / "grpo" / "reprompt_compare", summary, records, {"k": 1})
    assert load_comparisons(tmp_path) == ([], ["grpo"])
    results, md = reprompt_table([], ["grpo"])
    assert results == [] and "none to replay" in md


class CountingBackend:
    """Answers with an action that depends on the prompt only; counts the prompts it had to generate for."""

    def __init__(self):
        self.generated = 0
        self.calls = 0

    def generate(self, prompts, do_sample=None, seed=None):
        import zlib

        from rulealign.agents import Generation

        self.calls += 1
        self.generated += len(prompts)
        out = []
        for p in prompts:
            a = zlib.crc32(p[-1]["content"].encode()) % 3 - 1  # a function of the prompt, like greedy decoding
            text = f"<think>x {seed if do_sample else ''}</think><answer>{action_text(a)}</answer>"
            out.append(Generation(text, 5, 0.25))
        return out


def test_decision_cache_answers_repeated_greedy_prompts_once():
    from rulealign.agents import ActionAgent

    scn = sample_scenarios(4, 60, seed=3, kind="feasible")
    plain = CountingBackend()
    recs_plain = run_closed_loop(scn, ActionAgent(plain), LoopConfig(n_max=1), progress=False)
    cached = CountingBackend()
    agent = ActionAgent(cached, decision_cache=True)
    recs = run_closed_loop(scn, agent, LoopConfig(n_max=1), progress=False)
    unique = {(r["T"], r["T_low"], r["T_high"], r["T_safe_low"], r["T_safe_high"], r["a_prev"]) for r in recs}
    assert plain.generated == len(recs_plain) == 240
    assert cached.generated == len(unique) < 240  # each distinct prompt generated exactly once
    # the loop itself is unchanged: the same actions, the same trajectory
    assert [r["executed_action"] for r in recs] == [r["executed_action"] for r in recs_plain]
    assert [r["T_next"] for r in recs] == [r["T_next"] for r in recs_plain]
    hits = [r for r in recs if r["cached"]]
    assert len(hits) == 240 - len(unique) and not any(r["cached"] for r in recs_plain)
    assert all(r["latency_s"] == 0.25 for r in hits)  # the producing call's latency, not ~0
    assert summarize(recs)["cached_share"] == pytest.approx(len(hits) / 240)
    # sampled and hinted calls always generate
    rows = recs[:3]
    before = cached.generated
    agent.act(rows, do_sample=True, seed=1)
    agent.act(rows, hints=["Wait... look again."] * 3)
    assert cached.generated == before + 6
    agent.act(rows)
    assert cached.generated == before + 6


class HintReader:
    """Wrong on a fixed share of states when asked without a hint, right when hinted; counts its calls and the
    backend temperature of every sampled call."""

    def __init__(self):
        self.calls, self.sampled_at = 0, []
        self.backend = type("B", (), {"temperature": 1.0})()

    def act(self, rows, hints=None, do_sample=None, seed=None):
        self.calls += 1
        if do_sample:
            self.sampled_at.append(self.backend.temperature)
        out = []
        for r, h in zip(rows, hints or [None] * len(rows)):
            a = expert_of(state_of(r))[0]
            if h is None and int(round(r["T"] * 10)) % 7 == 0:
                a = -a if a != 0 else 1
            unit = r.get("unit", "Q")
            out.append(Decision(f"<think>x</think><answer>{action_text(a, unit)}</answer>", a, 3, 0.0))
        return out


def _pool_runs():
    from rulealign.loop import LoopRun

    rp = TeacherRepromptAgent(RuleTeacher())
    return [LoopRun(sample_scenarios(4, 30, seed=1, kind="paper"), LoopConfig(n_max=3), rp, protocol="closed_loop"),
            LoopRun(sample_scenarios(3, 12, seed=2, kind="feasible"), LoopConfig(n_max=3, validator="twin",
                                                                                fallback="agent"), rp, unit="F",
                    protocol="remap_twin", scenario_sets="feasible"),
            LoopRun(sample_scenarios(2, 20, seed=3, kind="hard"), LoopConfig(n_max=1, validator="none",
                                                                            fallback="agent"), None, unit="F",
                    protocol="remap_none", band=1.0, safety_margin=3.0)]


def test_lockstep_pool_gives_each_run_its_own_records_in_fewer_calls():
    from rulealign.loop import run_closed_loops

    runs = _pool_runs()
    alone, calls_alone = [], 0
    for run in runs:
        agent = HintReader()
        alone.append(run_closed_loop(run.scenarios, agent, run.cfg, run.reprompt, run.band, run.safety_margin,
                                     unit=run.unit, protocol=run.protocol, progress=False, seed=5,
                                     scenario_sets=run.scenario_sets))
        calls_alone += agent.calls
    agent = HintReader()
    pooled = run_closed_loops(runs, agent, progress=False, seed=5)
    def same(r):  # the shared calls' latency and batch differ; the rule teacher draws hint wording per batch
        out = {k: v for k, v in r.items() if k not in ("latency_s", "batch_size", "attempts")}
        out["attempts"] = [{**a, "hint": a["hint"] is not None} for a in r["attempts"]]
        return out

    for a, b in zip(alone, pooled):
        assert len(a) == len(b) > 0
        assert [same(r) for r in a] == [same(r) for r in b]
    # every run was exercised: reprompts in (i), the twin rejecting in (iii), F answers and agent fallback
    assert any(r["outcome"] == "reprompt_success" for r in pooled[0])
    assert all(r["unit"] == "F" for r in pooled[1] + pooled[2])
    assert any(len(r["attempts"]) > 1 for r in pooled[1])
    assert all(len(r["attempts"]) == 1 for r in pooled[2])
    assert {r["protocol"] for r in pooled[2]} == {"remap_none"} and len(pooled[2]) == 2 * 20
    # one batched call per step and attempt for the whole pool
    attempts = {}
    for recs in pooled:
        for r in recs:
            attempts[r["step"]] = max(attempts.get(r["step"], 0), len(r["attempts"]))
    assert agent.calls == sum(attempts.values()) < calls_alone
    assert {r["batch_size"] for r in pooled[0] if r["step"] < 12} == {4 + 3 + 2}
    assert {r["batch_size"] for r in pooled[0] if r["step"] >= 20} == {4}


def test_sampled_retries_use_the_loop_retry_temperature():
    scn = sample_scenarios(3, 15, seed=1)
    agent = HintReader()
    run_closed_loop(scn, agent, LoopConfig(n_max=3, retry_temperature=0.4), EmptyRepromptAgent(), progress=False)
    assert agent.sampled_at and set(agent.sampled_at) == {0.4}
    assert agent.backend.temperature == 1.0  # restored


def test_evaluate_lockstep_pool_saves_the_same_runs(tmp_path):
    import json

    from datasets import load_from_disk

    from rulealign.stages.evaluate import EvalConfig, run_evaluate

    common = dict(controllers=["hrbc"], protocols=["closed_loop", "remap"], episodes=2, steps=12, remap_steps=6,
                  starts_steps=4)
    run_evaluate(EvalConfig(out=str(tmp_path / "a"), **common))
    run_evaluate(EvalConfig(out=str(tmp_path / "b"), lockstep_pool=True, **common))
    for run in ("closed_loop", "starts", "remap_none", "remap_twin"):
        a, b = (load_from_disk(str(tmp_path / x / "hrbc" / run / "records")).to_list() for x in "ab")
        drop = ("latency_s", "batch_size")
        assert [{k: v for k, v in r.items() if k not in drop} for r in a] == \
               [{k: v for k, v in r.items() if k not in drop} for r in b]
        sa, sb = (json.loads((tmp_path / x / "hrbc" / run / "summary.json").read_text()) for x in "ab")
        assert sa["hrbc"] == sb["hrbc"] and sa["accuracy"] == sb["accuracy"] == 1.0
        assert "lockstep_pool" not in sa and sb["lockstep_pool"] == ["closed_loop", "starts", "remap_none",
                                                                      "remap_twin"]
    pooled = load_from_disk(str(tmp_path / "b" / "hrbc" / "closed_loop" / "records")).to_list()
    assert {r["batch_size"] for r in pooled if r["step"] < 4} == {4 + 14 + 4 + 4}


def test_a_reasoning_reprompt_agent_hands_on_only_its_hint(tmp_path):
    import json

    from rulealign.agents import Generation
    from rulealign.reprompting import (
        REPROMPT_AGENT_FILE,
        ModelRepromptAgent,
        failure_record,
        hint_of,
        reprompt_max_new_tokens,
    )
    from rulealign.stages.hints import reasoned_hint

    row = dict(T=253, T_low=200, T_high=240, T_safe_low=150, T_safe_high=290, a_prev=0, unit="Q", T_out=0, T_set=220)
    f = failure_record(row, "<think>\nshi ++ 22 59 < no\n</think>\n<answer>0 Q</answer>", 0)
    hint = RuleTeacher().hint(f)
    done = reasoned_hint(f, hint)
    lines = RuleTeacher().trace(row).split("<think>")[1].split("</think>")[0].strip()
    assert done == f"<think>\n{lines}\n</think>\n{hint}"
    assert "hi ++ 22 54 > yes upper_band" in done and hint_of(done) == hint and hint_of(hint) == hint
    assert hint_of("<think>\nno hint</think>  ") is None

    class Canned:
        name = "canned"

        def generate(self, prompts, do_sample=None, seed=None):
            return [Generation(done, 40, 0.1) for _ in prompts]

    assert ModelRepromptAgent(Canned()).hints([f, f]) == [hint, hint]
    assert reprompt_max_new_tokens(tmp_path) == 48  # an agent distilled before the file existed
    (tmp_path / REPROMPT_AGENT_FILE).write_text(json.dumps({"reasoning": True, "max_new_tokens": 128}))
    assert reprompt_max_new_tokens(tmp_path) == 128


def test_reprompt_compare_replays_only_the_named_controllers(tmp_path):
    import shutil

    from rulealign.models import TinyModelConfig, build_tiny_model
    from rulealign.stages.evaluate import EvalConfig, run_evaluate

    # an untrained model answers garbage: every first answer is wrong, so both would have failures to replay
    build_tiny_model(TinyModelConfig(out=str(tmp_path / "first"), hidden_size=16, num_hidden_layers=1,
                                     num_attention_heads=2, num_key_value_heads=1, intermediate_size=32,
                                     corpus_states=200, vocab_size=400))
    shutil.copytree(tmp_path / "first", tmp_path / "second")
    common = dict(controllers=["hrbc", f"{tmp_path / 'first'}@closed_loop", f"{tmp_path / 'second'}@closed_loop"],
                  protocols=["closed_loop"], episodes=1, steps=2, starts_steps=0, feasible=False,
                  reprompt="none", reprompt_compare=["empty"], reprompt_compare_temperatures=[0.0], n_max=2,
                  max_new_tokens=8)
    out = tmp_path / "eval"
    run_evaluate(EvalConfig(out=str(out), reprompt_compare_controllers=["second"], **common))
    assert (out / "first" / "closed_loop" / "records").is_dir() and (out / "second" / "closed_loop").is_dir()
    assert not (out / "first" / "reprompt_compare").exists()
    assert (out / "second" / "reprompt_compare" / "summary.json").is_file()
    with pytest.raises(ValueError, match="reprompt_compare_controllers entry 'third' is not a model controller of "
                                         "this run; allowed: \\['first', 'second'\\]"):
        EvalConfig(out=str(out), reprompt_compare_controllers=["third"], **common)
    with pytest.raises(ValueError, match="entry 'hrbc' is not a model controller"):  # a rule controller has no replay
        EvalConfig(out=str(out), reprompt_compare_controllers=["hrbc"], **common)
