import pytest
from datasets import load_from_disk
from reference import reference_rule

from pipeline.cli import main
from pipeline.text import parse_completion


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
    from pipeline.stages.traces import TracesConfig, build_traces

    with pytest.raises(FileNotFoundError, match="rulealign states"):
        build_traces(TracesConfig(states=str(tmp_path / "nope"), out=str(tmp_path / "o")))
