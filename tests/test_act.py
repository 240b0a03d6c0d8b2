import json

import pytest

from rulealign.act import normalize_state, read_states
from rulealign.cli import main
from rulealign.models import TinyModelConfig, build_tiny_model


def test_normalize_accepts_thresholds_or_setpoint():
    a = normalize_state({"T": 25.3, "T_set": 25.0, "a_prev": 1}, "x:1")
    assert (a["T_low"], a["T_high"], a["T_safe_low"], a["T_safe_high"], a["unit"]) == (23.0, 27.0, 20.0, 30.0, "Q")
    b = normalize_state({"T": 1, "T_low": 0, "T_high": 2, "T_safe_low": -3, "T_safe_high": 5, "unit": "F"}, "x:2")
    assert b["a_prev"] == 0 and b["unit"] == "F"


@pytest.mark.parametrize("rec, field_name", [
    ({"T_set": 25}, "'T'"),
    ({"T": "hot", "T_set": 25}, "'T'"),
    ({"T": 20, "T_set": 25, "a_prev": 3}, "a_prev"),
    ({"T": 20, "T_set": 25, "unit": "2"}, "unit"),
    ({"T": 20}, "T_set"),
    ({"T": 20, "T_set": 25, "band": -1}, "band"),
])
def test_bad_lines_name_the_field(rec, field_name):
    with pytest.raises(ValueError, match=field_name):
        normalize_state(rec, "states.jsonl:3")


def test_read_states_reports_line(tmp_path):
    p = tmp_path / "s.jsonl"
    p.write_text('{"T": 20, "T_set": 25}\nnot json\n')
    with pytest.raises(ValueError, match="s.jsonl:2"):
        read_states(p)


def test_act_end_to_end(tmp_path, capsys):
    model = tmp_path / "m"
    build_tiny_model(TinyModelConfig(out=str(model), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                                     num_key_value_heads=2, intermediate_size=64, corpus_states=300))
    inp = tmp_path / "states.jsonl"
    inp.write_text("\n".join(json.dumps({"T": t, "T_set": 25.0, "a_prev": 0}) for t in (20.0, 25.0, 31.0)) + "\n")
    out = tmp_path / "actions.jsonl"
    assert main(["act", "--model", str(model), "--input", str(inp), "--output", str(out), "--max_new_tokens", "8"]) == 0
    recs = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(recs) == 3
    for r in recs:
        assert {"completion", "agent_action", "latency_s", "tokens", "expert_action", "rule"} <= set(r)
        assert r["agent_action"] is None or r["agent_action"] in (-2, -1, 0, 1, 2)
        assert r["latency_s"] > 0
    assert "agreement with the expert rules" in capsys.readouterr().out


def test_act_warns_outside_the_trained_spec_range_and_strict_stops(tmp_path, capsys, caplog):
    from rulealign.spec import PAPER_GRID, write_spec_range

    model = tmp_path / "m"
    build_tiny_model(TinyModelConfig(out=str(model), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                                     num_key_value_heads=2, intermediate_size=64, corpus_states=300))
    write_spec_range(model, PAPER_GRID)  # as a checkpoint trained on the paper's grid records it
    inp = tmp_path / "states.jsonl"
    lines = [{"T": 20.0, "T_set": 25.0}, {"T": 70.0, "T_set": 65.0}, {"T": 1.0, "T_set": 2.0, "unit": "kW"}]
    inp.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    out = tmp_path / "a.jsonl"
    args = ["act", "--model", str(model), "--input", str(inp), "--output", str(out), "--max_new_tokens", "4"]
    with caplog.at_level("WARNING"):
        assert main(args) == 0
    assert "2 of 3 states lie outside the spec range" in caplog.text and "T_set 1" in caplog.text
    assert "unit 1" in caplog.text and "2 outside the trained spec range" in capsys.readouterr().out
    out.unlink()
    assert main([*args, "--strict", "true"]) == 2
    assert "outside the spec range" in capsys.readouterr().err
    assert not out.exists()  # nothing half-written
