import subprocess
import sys

import numpy as np
import pytest
from datasets import load_from_disk
from fake_openai import State, serve
from reference import reference_rule

from rulealign.api_teacher import APITeacher, APITeacherConfig
from rulealign.cli import main
from rulealign.states import sample_states, states_to_columns
from rulealign.teachers import RuleTeacher, leaks_answer, rule_hint
from rulealign.text import action_text, parse_completion


def rows(n=400, seed=0):
    arr = sample_states(n, seed)
    cols = states_to_columns(arr, ["Q", "F"], "compact", seed)
    keys = ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev", "unit", "expert_action", "rule")
    return [{k: cols[k][i] for k in keys} for i in range(n)]


@pytest.mark.parametrize("style", ["digits", "words", "brief"])
def test_rule_teacher_is_right_and_grammatical(style):
    rs = rows()
    for r, c in zip(rs, RuleTeacher(style).traces(rs, seed=1)):
        p = parse_completion(c, r["unit"])
        assert p.has_think and p.action == reference_rule(r["T"], r["T_low"], r["T_high"], r["T_safe_low"],
                                                           r["T_safe_high"], r["a_prev"])[0]


def test_brief_style_states_every_comparison_in_rule_order_up_to_the_deciding_one():
    import re

    rs = rows(400)
    ops = {">=": lambda a, b: a >= b, "<=": lambda a, b: a <= b, ">": lambda a, b: a > b, "<": lambda a, b: a < b}
    for r, c in zip(rs, RuleTeacher("brief").traces(rs)):
        body = c.split("<think>\n")[1].split("\n</think>")[0]
        T, checks = body.split(": ", 1)
        assert T == f"T={r['T']:.1f}"
        pairs = re.findall(r"(>=|<=|>|<)(-?\d+\.\d) (yes|no)", checks)
        keys = ("T_safe_high", "T_safe_low", "T_high", "T_low")
        assert [p[0] for p in pairs] == [">=", "<=", ">", "<"][:len(pairs)]
        for (op, thr, ans), key in zip(pairs, keys):
            assert float(thr) == pytest.approx(r[key])
            assert (ans == "yes") == ops[op](round(r["T"] * 10), round(r[key] * 10))
        assert all(a == "no" for _, _, a in pairs[:-1])
        assert body.endswith(r["rule"])


def test_word_phrasings_vary():
    r = rows(50)
    assert len({c.split("\n")[1].split(" ")[0] for c in RuleTeacher("words").traces(r, seed=3)}) >= 2


def test_rule_hints_never_leak():
    rs = rows(2000)
    t = RuleTeacher()
    for r, h in zip(rs, t.hints([{**r, "wrong_rule": "default"} for r in rs])):
        assert h.startswith("Wait...") and not leaks_answer(h, r["expert_action"], r["unit"]), (h, r)


def test_leak_check():
    assert leaks_answer("Wait... try +Q instead", 1, "Q")
    assert leaks_answer("Wait... the answer is heating", 1, "Q")
    assert leaks_answer("Wait... output 0 here", 0, "Q")
    assert not leaks_answer("Wait... T=+27.0 is the edge", 0, "Q")  # 0 inside a number is not an action
    assert not leaks_answer("Wait... try +2Q", 1, "Q")
    assert leaks_answer(f"Wait... {action_text(-2, 'F')}", -2, "F")
    assert not rule_hint("latch_heat", "default").count("+Q")


def test_api_teacher_in_process(tmp_path):
    st = State(tmp_path / "served.log", wrong_every=0)
    srv, url = serve(st)
    try:
        cfg = APITeacherConfig(base_url=url, model="fake-r1", api_key_env="FAKE_KEY", cache=str(tmp_path / "c.jsonl"),
                               max_concurrency=4)
        import os
        os.environ["FAKE_KEY"] = "sk-secret-123"
        rs = rows(40)
        t = APITeacher(cfg)
        out = t.traces(rs)
        assert all(parse_completion(c, r["unit"]).action == r["expert_action"] for c, r in zip(out, rs))
        assert all(c.startswith("<think>") for c in out)
        assert "sk-secret-123" not in (tmp_path / "c.jsonl").read_text()
        sent = t.requests_sent
        again = APITeacher(cfg).traces(rs)  # all from the cache
        assert again == out and st.answered == sent == 40
        hints = t.hints([{**r, "completion": "<answer>0</answer>"} for r in rs[:3]])
        assert all(h.startswith("Wait...") for h in hints)
    finally:
        srv.shutdown()


def test_api_teacher_brief_traces_drop_the_models_own_chain_of_thought(tmp_path, monkeypatch):
    st = State(tmp_path / "served.log", wrong_every=0)
    srv, url = serve(st)
    try:
        monkeypatch.setenv("FAKE_KEY", "k")
        rs = rows(10)
        common = dict(base_url=url, model="fake-r1", api_key_env="FAKE_KEY", cache=str(tmp_path / "c.jsonl"))
        brief = APITeacher(APITeacherConfig(**common, trace_style="brief")).traces(rs)
        assert all(c.startswith("<think>\nT=") and "at length" not in c for c in brief)
        assert all(parse_completion(c, r["unit"]).action == r["expert_action"] for c, r in zip(brief, rs))
        own = APITeacher(APITeacherConfig(**common)).traces(rs)  # another request: not answered from the cache
        assert all("The rule" in c for c in own) and st.answered == 20
        with pytest.raises(ValueError, match="trace_style"):
            APITeacherConfig(trace_style="short")
    finally:
        srv.shutdown()


def test_api_teacher_missing_key_is_clear(tmp_path, monkeypatch):
    monkeypatch.delenv("NO_SUCH_KEY", raising=False)
    with pytest.raises(RuntimeError, match="NO_SUCH_KEY"):
        APITeacher(APITeacherConfig(api_key_env="NO_SUCH_KEY", cache=str(tmp_path / "c.jsonl")))


def test_api_traces_survive_kill_and_resume(tmp_path):
    states = tmp_path / "states"
    main(["states", "--n", "300", "--n_test", "10", "--seed", "3", "--out", str(states), "--prompt_style", "full"])
    proc = {}
    st = State(tmp_path / "served.log", wrong_every=5, kill_after=60, client_pid=lambda: proc["p"].pid)
    srv, url = serve(st)
    cmd = [sys.executable, "-m", "rulealign.cli", "traces", "--teacher", "api", "--states", str(states),
           "--out", str(tmp_path / "traces"), "--n", "150", "--base_url", url, "--model", "fake-r1",
           "--api_key_env", "FAKE_KEY", "--cache", str(tmp_path / "cache.jsonl"), "--max_concurrency", "4",
           "--max_retries", "0"]
    env = {**__import__("os").environ, "FAKE_KEY": "k"}
    try:
        proc["p"] = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        proc["p"].wait(timeout=120)
        assert proc["p"].returncode == -9  # killed midway by the server
        assert not (tmp_path / "traces").exists()  # nothing half-written under the final name
        first = st.answered
        assert 60 <= first < 150
        st.kill_after, st.killed = None, False
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stdout + done.stderr
    finally:
        srv.shutdown()
    served = (tmp_path / "served.log").read_text().split()
    train = load_from_disk(str(states))["train"]
    idx = np.random.default_rng(7).permutation(len(train))[:150]  # the rows the traces stage asks about
    distinct = {(r["T"], r["T_low"], r["a_prev"], r["unit"]) for r in train.select(idx.tolist())}
    assert len(served) == len(set(served)) == len(distinct)  # no request asked twice, none skipped
    ds = load_from_disk(str(tmp_path / "traces"))["train"]
    # rejection filter: every kept trace agrees with the rules, and about 1 in 5 was dropped
    assert 0.65 < len(ds) / 150 < 0.95
    assert len(ds) + sum(1 for line in done.stdout.splitlines() if "dropped" in line) <= 150
    for r in ds:
        ref = reference_rule(r["T"], r["T_low"], r["T_high"], r["T_safe_low"], r["T_safe_high"], r["a_prev"])[0]
        assert parse_completion(r["completion"], r["unit"]).action == ref == r["expert_action"]
    assert "kept" in done.stdout
    assert np.isclose(len(ds), sum(1 for _ in ds))


@pytest.mark.parametrize("mode", ["429", "500", "bad_json", "html", "empty_choices", "null_content", "drop", "401",
                                  "stall"])
def test_api_outage_is_not_a_finished_stage(tmp_path, mode, capsys):
    """D3: a failing endpoint leaves no final artifact; 401 is not retried; after recovery the rerun completes."""
    from fake_openai import State, serve

    states = tmp_path / "states"
    main(["states", "--n", "60", "--n_test", "0", "--seed", "3", "--out", str(states), "--prompt_style", "full"])
    st = State(tmp_path / "served.log", wrong_every=0, fail=mode)
    srv, url = serve(st)
    args = ["traces", "--teacher", "api", "--states", str(states), "--out", str(tmp_path / "traces"), "--n", "5",
            "--base_url", url, "--model", "fake-r1", "--api_key_env", "FAKE_KEY", "--cache",
            str(tmp_path / "cache.jsonl"), "--max_retries", "2", "--backoff_s", "0.01",
            "--timeout_s", "1" if mode == "stall" else "5",
            "--max_concurrency", "1"]
    import os

    os.environ["FAKE_KEY"] = "k"
    try:
        assert main(args) == 2
        assert ("HTTP 401" if mode == "401" else "answered 0 of 5") in capsys.readouterr().err
        assert not (tmp_path / "traces").exists()
        cached = (tmp_path / "cache.jsonl").read_text() if (tmp_path / "cache.jsonl").exists() else ""
        assert cached == ""  # no failure (null content included) was cached
        if mode == "401":  # never retried, and nothing more is sent once refused (at most the one in flight)
            assert st.requests <= 2
        else:
            assert st.requests == 5 * 3  # every request, every retry
        st.fail = None
        assert main(args) == 0
        assert len(load_from_disk(str(tmp_path / "traces"))["train"]) == 5
    finally:
        srv.shutdown()


def test_torn_cache_line_is_cut_before_appending(tmp_path):
    """D10: a partial last line does not swallow the next record."""
    from rulealign.api_teacher import RequestCache

    p = tmp_path / "c.jsonl"
    c = RequestCache(p)
    c.put("a", {"content": "1"})
    with open(p, "a") as f:
        f.write('{"key": "b", "resp')  # killed mid-write
    c2 = RequestCache(p)
    c2.put("c", {"content": "3"})
    c3 = RequestCache(p)
    assert c3.get("a") == {"content": "1"} and c3.get("c") == {"content": "3"} and "b" not in c3


def test_unit_copy_drills_rule_rows_copy_the_unit_from_the_prompt():
    from rulealign.teachers import DRILL_RULES, unit_copy_drills
    from rulealign.text import parse_completion

    plain = unit_copy_drills(400, seed=3)
    mixed = unit_copy_drills(400, seed=3, rule_share=0.5)
    rule_rows = [r for r in mixed if "yes " in r["completion"][0]["content"]]
    assert 150 < len(rule_rows) < 250
    for r in mixed:
        prompt, completion = r["prompt"][0]["content"], r["completion"][0]["content"]
        unit = prompt.split("unit=")[1]
        assert "F" not in unit
        parsed = parse_completion(completion, unit)
        assert parsed.action is not None  # every answer is written in the prompt's unit
        if r in rule_rows:
            rule = completion.split("yes ")[1].split("\n")[0]
            assert parsed.action == DRILL_RULES[rule]
    # the latch rows are those of the plain drills (same seed, same stream)
    assert [r for r in mixed if r not in rule_rows] == [p for p, m in zip(plain, mixed) if m not in rule_rows]
    assert any(r["prompt"][0]["content"].startswith("prev=0 ") for r in rule_rows)
    with pytest.raises(ValueError, match="rule_share"):
        unit_copy_drills(4, rule_share=1.5)


def test_with_hint_line_opens_the_reasoning_and_refuses_what_it_cannot_mark():
    from rulealign.teachers import RuleTeacher, with_hint_line
    from rulealign.text import parse_completion

    row = dict(T=253, T_low=200, T_high=240, T_safe_low=150, T_safe_high=290, a_prev=0, unit="Q")
    trace = RuleTeacher().trace(row)
    c = with_hint_line(trace, "upper_band")
    p = parse_completion(c, "Q")
    assert p.action == -1 and p.reasoning.strip().split("\n") == ["Wait upper_band", *trace.split("\n")[1:4]]
    f = with_hint_line(trace, "upper_band", "follow")
    assert f == "<think>\nWait upper_band\n</think>\n<answer>-Q</answer>" and parse_completion(f, "Q").action == -1
    assert with_hint_line(trace, "upper_band", "same") == trace
    with pytest.raises(ValueError, match="rule='up'; allowed: \\['safety_high'"):
        with_hint_line(c, "up")
    with pytest.raises(ValueError, match="hinted_completion='both'; allowed: \\['same', 'acknowledge', 'follow'\\]"):
        with_hint_line(trace, "upper_band", "both")
    with pytest.raises(ValueError, match="no <think> block"):
        with_hint_line("<answer>-Q</answer>", "upper_band")
