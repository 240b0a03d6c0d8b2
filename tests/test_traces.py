import pytest
from datasets import load_from_disk
from reference import reference_rule

from rulealign.cli import main
from rulealign.text import parse_completion


@pytest.fixture(scope="module")
def states(tmp_path_factory):
    out = tmp_path_factory.mktemp("t") / "states"
    main(["states", "--n", "600", "--n_test", "10", "--seed", "4", "--out", str(out)])
    return out


def test_traces_agree_with_rules_and_carry_no_hint(states, tmp_path, capsys):
    out = tmp_path / "traces"
    assert main(["traces", "--states", str(states), "--out", str(out), "--n", "500"]) == 0
    assert "kept 500 of 500" in capsys.readouterr().out
    ds = load_from_disk(str(out))["train"]
    assert set(ds.column_names) >= {"prompt", "completion", "expert_action", "rule", "unit", "hinted"}
    for r in ds:
        ref = reference_rule(r["T"], r["T_low"], r["T_high"], r["T_safe_low"], r["T_safe_high"], r["a_prev"])
        assert parse_completion(r["completion"], r["unit"]).action == ref[0] == r["expert_action"]
        assert r["completion"][0]["role"] == "assistant"
        assert not r["hinted"] and "Hint:" not in r["prompt"][-1]["content"]
    card = (out / "README.md").read_text()
    assert "kept_fraction" in card and '"n": 500' in card


def test_hinted_fraction_is_opt_in(states, tmp_path):
    out = tmp_path / "hinted"
    main(["traces", "--states", str(states), "--out", str(out), "--n", "400", "--hinted_fraction", "0.5"])
    ds = load_from_disk(str(out))["train"]
    assert len(ds) == 600 and sum(ds["hinted"]) == 200
    for r in ds.filter(lambda x: x["hinted"]):
        assert "\nHint: Wait..." in r["prompt"][-1]["content"]
    assert main(["traces", "--states", str(states), "--out", str(out), "--hinted_fraction", "2"]) == 2


def test_missing_states_is_clear(tmp_path):
    from rulealign.stages.traces import TracesConfig, build_traces

    with pytest.raises(FileNotFoundError, match="rulealign states"):
        build_traces(TracesConfig(states=str(tmp_path / "nope"), out=str(tmp_path / "o")))


@pytest.mark.parametrize("mode", ["acknowledge", "follow"])
def test_hinted_completion_rows_open_with_the_hints_rule_and_name_a_wrong_one(states, tmp_path, mode):
    from rulealign.rules import RULES
    from rulealign.teachers import hint_ok

    plain_out, line_out = tmp_path / "plain", tmp_path / mode
    main(["traces", "--states", str(states), "--out", str(plain_out), "--n", "400", "--hinted_fraction", "0.5"])
    main(["traces", "--states", str(states), "--out", str(line_out), "--n", "400", "--hinted_fraction", "0.5",
          "--hinted_completion", mode])
    plain, line = load_from_disk(str(plain_out))["train"], load_from_disk(str(line_out))["train"]
    assert len(plain) == len(line) == 600
    not_x = 0
    for p, q in zip(plain, line):
        assert p["hinted"] == q["hinted"] and p["rule"] == q["rule"]
        c, c_plain = q["completion"][0]["content"], p["completion"][0]["content"]
        if not q["hinted"]:  # the unhinted rows are the same rows
            assert q == p
            continue
        if mode == "acknowledge":
            assert c == c_plain.replace("<think>\n", f"<think>\nWait {q['rule']}\n", 1) != c_plain
        else:  # the hint's rule is the whole reasoning, then the same answer
            assert c == f"<think>\nWait {q['rule']}\n</think>" + c_plain.split("</think>")[1]
        assert parse_completion(q["completion"], q["unit"]).action == q["expert_action"]
        hint = q["prompt"][-1]["content"].split("Hint: ")[1]
        assert hint_ok(hint, q["expert_action"], q["unit"])
        if " It is not " in hint:
            wrong = hint.split(" It is not ")[1].rstrip(".")
            assert wrong in RULES and wrong != q["rule"]
            not_x += 1
    assert 40 < not_x < 200  # about half: a wrong -2/0/+2 names its rule, a wrong +-1 names none
    assert main(["traces", "--states", str(states), "--out", str(tmp_path / "x"), "--hinted_completion", "all"]) == 2


def test_hinted_completion_acknowledge_needs_a_think_block_and_follow_does_not(monkeypatch, states, tmp_path):
    """An API teacher may answer without <think>: `follow` writes its own reasoning, `acknowledge` says it needs one."""
    from rulealign.teachers import RuleTeacher

    original = RuleTeacher.traces

    def bare(self, rows, seed=0):  # the answers alone, as a terse API model might write them
        return [t.split("</think>")[1].strip() for t in original(self, rows, seed)]

    monkeypatch.setattr(RuleTeacher, "traces", bare)
    main(["traces", "--states", str(states), "--out", str(tmp_path / "f"), "--n", "50", "--hinted_fraction", "0.5",
          "--hinted_completion", "follow"])
    ds = load_from_disk(str(tmp_path / "f"))["train"]
    for r in ds.filter(lambda x: x["hinted"]):
        assert r["completion"][0]["content"].startswith(f"<think>\nWait {r['rule']}\n</think>\n<answer>")
        assert parse_completion(r["completion"], r["unit"]).action == r["expert_action"]
    assert "<think>" not in ds.filter(lambda x: not x["hinted"])[0]["completion"][0]["content"]
    with pytest.raises(ValueError, match="hinted_completion='acknowledge' opens the teacher's <think> block.*allowed "
                                         "here: 'same' or 'follow'"):
        from rulealign.stages.traces import TracesConfig, build_traces

        build_traces(TracesConfig(states=str(states), out=str(tmp_path / "a"), n=50, hinted_fraction=0.5,
                                  hinted_completion="acknowledge"))
