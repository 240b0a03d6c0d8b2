"""The visits stage: the closed loop's own states (protocol (i)'s trajectories are the expert's) and the agent's
verified answers on them, as SFT rows."""

import collections
import json

import numpy as np
import pytest

from rulealign.agents import Decision, Generation
from rulealign.loop import LoopConfig, run_closed_loop
from rulealign.plants.base import rollout_hrbc
from rulealign.ruletable import table_named
from rulealign.ruletable.rows import prompt_keys, to_columns
from rulealign.scenarios import sample_scenarios
from rulealign.spec import to_tenths
from rulealign.stages.visits import VisitsConfig, expert_visits, run_visits
from rulealign.states import expert_of, state_of
from rulealign.teachers import RuleTeacher


class AlwaysWrong:
    """Answers every state with an action the rules do not take there (the validator rejects each)."""

    def act(self, rows, hints=None, do_sample=None, seed=None):
        out = []
        for r in rows:
            a = expert_of(state_of(r))[0]
            out.append(Decision("<think>x</think><answer>?</answer>", -a if a else 1, 3, 0.0))
        return out


def test_protocol_i_with_an_agent_always_wrong_walks_the_experts_trajectory():
    """The premise of the stage: with the rules validator and the expert fallback, the states the loop reads are the
    expert's own, whatever the agent answers."""
    scn = sample_scenarios(3, 80, seed=5, stream="visits", kind="paper")
    recs = run_closed_loop(scn, AlwaysWrong(), LoopConfig(n_max=1), None, progress=False)
    r = rollout_hrbc(scn)
    T = np.array([x["T_exact"] for x in recs]).reshape(80, 3).T  # records are step-major
    assert np.allclose(T, r.T)
    assert all(x["fallback"] for x in recs)
    assert [x["a_prev"] for x in recs if x["episode"] == 1] == r.a_prev[1].tolist()


def test_expert_visits_are_the_hrbc_rollouts_of_each_kind():
    cfg = VisitsConfig(scenario_kinds=["paper", "feasible"], episodes=2, steps=40, seed=3)
    table = table_named("thermal")
    s, episode = expert_visits(table, cfg)
    assert len(episode) == 2 * 2 * 40 and sorted(set(episode.tolist())) == [0, 1, 2, 3]
    cols = to_columns(table, s, None)
    # the labels of the visited states are the actions the expert took on them
    rng = np.random.default_rng(np.random.SeedSequence([3, 9]))
    first = sample_scenarios(2, 40, seed=int(rng.integers(2**31)), stream="visits", kind="paper")
    r = rollout_hrbc(first)
    assert cols["expert_action"][:80] == r.action.reshape(-1).tolist()
    assert cols["T"][:40] == (to_tenths(r.T[0]) / 10).tolist()


def test_expert_visits_of_a_table_with_its_own_plant():
    table = table_named("tank")
    s, episode = expert_visits(table, VisitsConfig(rules="tank", episodes=3, steps=25, seed=1))
    assert len(episode) == 75 and len(s["a_prev"]) == 75
    cols = to_columns(table, s, "compact")
    assert set(prompt_keys(table)) <= set(cols)


class TraceBackend:
    """Greedy: the rules' trace on states whose T (tenths) is even, a wrong answer on odd ones. Sampled: the trace
    on odd states whose T is 1 mod 4 (rescued), wrong on the rest (never rescued)."""

    path = None

    def __init__(self, traces):
        self.traces = traces
        self.calls = collections.Counter()

    def generate(self, prompts, do_sample=None, seed=None):
        out = []
        self.calls["sampled" if do_sample else "greedy"] += len(prompts)
        for p in prompts:
            text = p[-1]["content"]
            t = int(round(float(text.split()[0].split("=")[1]) * 10))
            right = t % 2 == 0 if not do_sample else t % 4 == 1
            out.append(Generation(self.traces[text] if right else "<think>\nx\n</think>\n<answer>0Q</answer>", 5, 0.0))
        return out


def test_visits_stage_keeps_only_verified_answers_drawn_over_the_steps(tmp_path, monkeypatch):
    from datasets import load_from_disk

    import rulealign.agents as agents

    cfg = VisitsConfig(model=str(tmp_path / "model"), out=str(tmp_path / "visits"), episodes=2, steps=120, seed=4,
                       samples=3, rows=20000)
    table = table_named("thermal")
    s, _ = expert_visits(table, cfg)
    cols = to_columns(table, s, "compact")
    teacher = RuleTeacher("digits", table=table)
    keys = (*prompt_keys(table), "expert_action", "rule")
    traces = {}
    for i, p in enumerate(cols["prompt"]):
        traces[p[-1]["content"]] = teacher.trace({k: cols[k][i] for k in keys})
    backend = TraceBackend(traces)
    monkeypatch.setattr(agents.TransformersBackend, "from_path", classmethod(lambda cls, *a, **k: backend))
    run_visits(cfg)
    dd = load_from_disk(cfg.out)
    train, visits = dd["train"], dd["visits"]
    assert len(visits) == len(traces)  # every distinct state once
    assert sum(visits["steps_held"]) == len(cols["T"])
    t = np.rint(np.asarray(visits["T"]) * 10).astype(int)
    assert visits["verified"] == (t % 2 == 0).tolist()
    expect_source = np.where(t % 2 == 0, "greedy", np.where(t % 4 == 1, "sampled", ""))
    assert visits["answer_source"] == expect_source.tolist()
    # the sampled tries were asked only of the states off the trace, once per try while some stay unanswered
    off = int((t % 2 == 1).sum())
    never = int((t % 4 == 3).sum())
    assert backend.calls["greedy"] == len(visits) and backend.calls["sampled"] == off + 2 * never
    # every row is its state's trace; no row for a state never answered on it
    for p, c in zip(train["prompt"], train["completion"]):
        assert c[0]["content"] == traces[p[-1]["content"]]
    t_rows = np.rint(np.asarray(train["T"]) * 10).astype(int)
    assert not (t_rows % 4 == 3).any() and (t_rows % 4 == 1).any()
    # rows are drawn over the steps: the answerable state held longest comes up as often as its share of them
    held = np.asarray(visits["steps_held"])
    src = np.asarray(visits["answer_source"])
    top = int(np.argmax(np.where(src != "", held, -1)))
    top_row = visits[top]
    n_top = sum(all(r[k] == top_row[k] for k in prompt_keys(table)) for r in train.to_list())
    assert n_top / len(train) == pytest.approx(held[top] / held[src != ""].sum(), rel=0.2)
    summary = json.loads((tmp_path / "visits" / "manifest.json").read_text())["stats"]
    assert summary["distinct states"] == len(visits)
    right_steps = held[np.asarray(visits["right"])].sum()
    assert summary["first-attempt accuracy over steps"] == pytest.approx(right_steps / held.sum(), abs=1e-5)
    assert summary["states with no verified answer"] == never


def test_visits_config_errors_name_the_field():
    with pytest.raises(ValueError, match="scenario_kinds"):
        VisitsConfig(scenario_kinds=["lab"])
    with pytest.raises(ValueError, match="samples"):
        VisitsConfig(samples=-1)
    with pytest.raises(ValueError, match="temperature"):
        VisitsConfig(temperature=0.0)


def test_sft_extra_rows_join_and_a_missing_one_is_named(tmp_path):
    from datasets import Dataset, DatasetDict

    from rulealign.stages.sft import with_extra_rows

    base = Dataset.from_dict({"prompt": [[{"role": "user", "content": f"a{i}"}] for i in range(5)],
                              "completion": [[{"role": "assistant", "content": "x"}]] * 5})
    extra = DatasetDict({"train": Dataset.from_dict({
        "prompt": [[{"role": "user", "content": f"b{i}"}] for i in range(3)],
        "completion": [[{"role": "assistant", "content": "y"}]] * 3, "steps_held": [1, 2, 3]})})
    extra.save_to_disk(str(tmp_path / "v"))
    joined = with_extra_rows(base, [str(tmp_path / "v")], seed=0)
    assert sorted(p[0]["content"] for p in joined["prompt"]) == [*(f"a{i}" for i in range(5)),
                                                                  *(f"b{i}" for i in range(3))]
    assert joined.column_names == ["prompt", "completion"]
    with pytest.raises(FileNotFoundError, match="extra_train_data"):
        with_extra_rows(base, [str(tmp_path / "missing")], seed=0)


def test_grpo_refuses_extra_train_data():
    from rulealign.stages.grpo import GRPOScriptArguments

    with pytest.raises(ValueError, match="extra_train_data"):
        GRPOScriptArguments(extra_train_data=["runs/x"])
