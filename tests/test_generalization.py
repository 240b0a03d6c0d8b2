"""The supported spec range: sampling over it, unit pools, families, range checks, unit-letter tokens."""

import json

import numpy as np
import pytest

from rulealign.rules import RULES, expert_action_tenths
from rulealign.scenarios import rng_for
from rulealign.spec import PAPER_GRID, SUPPORTED_RANGE, SpecRange, read_spec_range, write_spec_range
from rulealign.states import (
    FAMILIES,
    NEVER_IN_POOL,
    UNIT_POOL_SIZE,
    draw_units,
    family_states,
    mixed_states,
    rows_from_columns,
    sample_spec_states,
    sample_states,
    unit_pool,
    unseen_units,
)


def test_spec_states_cover_the_supported_range_and_every_rule():
    a = sample_spec_states(20000, np.random.default_rng(0))
    s2 = a["T_low"] + a["T_high"]
    assert s2.min() >= -600 and s2.max() <= 2400 and (s2 < 0).mean() > 0.1 and (s2 > 1000).mean() > 0.2
    band = (a["T_high"] - a["T_low"]) // 2
    margin = (a["T_safe_high"] - a["T_safe_low"]) // 2
    assert band.min() == 5 and band.max() == 50 and (margin > band).all() and margin.max() <= 150
    assert a["T"].min() >= -1000 and a["T"].max() <= 2500
    ref, rule = expert_action_tenths(a["T"], a["T_low"], a["T_high"], a["T_safe_low"], a["T_safe_high"], a["a_prev"])
    assert (ref == a["expert_action"]).all() and (rule == a["rule"]).all()
    shares = np.bincount(a["rule"], minlength=len(RULES)) / len(rule)
    assert shares.min() > 0.05, shares
    # negative and three-digit numbers, mixed signs
    assert ((a["T"] < 0) & (a["T_safe_high"] > 0)).any() and (np.abs(a["T"]) >= 1000).any()
    rows = rows_from_columns({k: list(v / 10) for k, v in a.items() if k.startswith("T")} | {
        "a_prev": a["a_prev"], "unit": ["Q"] * len(a["T"])}, ("T", "T_low", "T_high", "T_safe_low", "T_safe_high",
                                                            "a_prev", "unit"))
    assert SUPPORTED_RANGE.violations(rows) == {}


def test_mixed_states_without_spec_rows_are_the_grid_states():
    a = sample_states(500, 7, "train", kinds=("paper", "feasible", "hard"))
    b = mixed_states(500, 7, "train", 0.0, kinds=("paper", "feasible", "hard"))
    assert all(np.array_equal(a[k], b[k]) for k in a)
    c = mixed_states(500, 7, "train", 0.5, kinds=("paper", "feasible", "hard"))
    assert (c["source"] == 3).sum() == 250


def test_unit_pool_never_holds_F_and_unseen_units_are_not_in_it():
    pool = unit_pool()
    assert len(pool) == len(set(pool)) == UNIT_POOL_SIZE
    assert pool == unit_pool(2 * UNIT_POOL_SIZE)[:UNIT_POOL_SIZE]  # a smaller pool is a prefix of a larger one
    multi = [u for u in pool if len(u) > 1]
    assert 0.2 < np.mean([len(set(u)) < len(u) for u in multi]) < 0.4  # repeated letters well represented
    assert 0.5 < np.mean([len(u) == 3 for u in multi]) < 0.7
    assert not any(NEVER_IN_POOL in u for u in pool)
    assert all(1 <= len(u) <= 3 and u.isascii() and u.isalpha() for u in pool)
    unseen = unseen_units(2000, np.random.default_rng(1), pool)
    assert not set(unseen) & set(pool) and any("F" in u for u in unseen)
    units = draw_units(1000, 0, ["Q"], 0.7)
    assert 0.2 < np.mean([u == "Q" for u in units]) < 0.45 and not any("F" in u for u in units)


@pytest.mark.parametrize("name", list(FAMILIES))
def test_families(name):
    cols = family_states(name, 300)
    rows = rows_from_columns(cols, ("T", "T_set", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev", "unit",
                                    "expert_action", "rule"))
    assert cols["family"] == [name] * 300
    assert SUPPORTED_RANGE.violations(rows) == {}
    assert all(p[0]["content"].endswith(f"unit={u}") for p, u in zip(cols["prompt"], cols["unit"]))
    s = np.array([r["T_set"] for r in rows])
    if name == "hot_setpoints":
        assert s.min() >= 40
    if name == "negative_setpoints":
        assert s.max() <= 0
    if name == "unit_F":
        assert set(cols["unit"]) == {"F"}
    if name == "unseen_units":
        assert not set(cols["unit"]) & set(unit_pool())
    # the family's stream is not a training stream
    assert not np.array_equal(rng_for(7, "generalization").integers(1 << 30, size=4),
                              rng_for(7, "train").integers(1 << 30, size=4))


def test_spec_range_violations_name_the_field(tmp_path):
    ok = {"T": 25.3, "T_low": 23.0, "T_high": 27.0, "T_safe_low": 20.0, "T_safe_high": 30.0, "a_prev": 0, "unit": "Q"}
    assert SUPPORTED_RANGE.violations([ok]) == {}
    hot = {**ok, "T_low": 148.0, "T_high": 152.0, "T_safe_low": 145.0, "T_safe_high": 155.0}
    wide = {**ok, "T_safe_low": 5.0, "T_safe_high": 45.0}
    skew = {**ok, "T_safe_low": 19.0}
    long_unit = {**ok, "unit": "kWh_x"}
    v = SUPPORTED_RANGE.violations([ok, hot, wide, skew, long_unit, {**ok, "T": 900.0}])
    assert v == {"T_set": 1, "safety_margin": 1, "symmetry": 1, "unit": 1, "T": 1, "rows": 5}
    assert PAPER_GRID.violations([{**ok, "T_low": 22.0}])["band"] == 1
    write_spec_range(tmp_path, SUPPORTED_RANGE)
    assert read_spec_range(tmp_path) == SUPPORTED_RANGE and read_spec_range(tmp_path / "none") is None
    assert SpecRange.from_dict(SUPPORTED_RANGE.to_dict()) == SUPPORTED_RANGE


def test_tokenizer_spells_unit_symbols_letter_by_letter():
    from rulealign.models import build_tokenizer, task_corpus

    tok = build_tokenizer(task_corpus(300, 0), 1024)
    for unit in ("Q", "F", "kWh", "hi", "no", "shi"):
        text = f"T=+025.3 prev=+2{unit} unit={unit}"
        toks = tok.tokenize(text)
        assert toks[-len(unit):] == list(unit), (unit, toks)
        assert tok.tokenize(f"<answer>-{unit}</answer>") == ["<answer>", "-", *unit, "</answer>"]
    # field names and reasoning words stay whole tokens
    assert "shi" in tok.tokenize("\nshi ++ 23 < no")


def test_shuffled_symbol_embeddings(tmp_path):
    """Every step deals the fixed letter vectors anew (no letter keeps its own), no gradient reaches them, and the
    saved model deals vector i to letter i, so F's row is one of the vectors the model learned to copy."""
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from rulealign.models import (
        TinyModelConfig,
        build_tiny_model,
        symbol_embedding_callback,
        symbol_token_ids,
        symbol_vectors,
    )

    out = tmp_path / "m"
    build_tiny_model(TinyModelConfig(out=str(out), hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                                     num_key_value_heads=2, intermediate_size=64, corpus_states=200))
    tok, model = AutoTokenizer.from_pretrained(out), AutoModelForCausalLM.from_pretrained(out)
    ids = symbol_token_ids(tok)
    assert len(ids) == 52 and tok.convert_tokens_to_ids("F") in ids
    cb = symbol_embedding_callback(tok, std=0.1, seed=3)
    cb.on_train_begin(None, None, None, model=model)
    w = model.get_input_embeddings().weight
    V = symbol_vectors(52, 32, 0.1, 3)
    deals = []
    for _ in range(3):
        cb.on_step_begin(None, None, None, model=model)
        rows = w[ids].detach().clone()
        # the rows are the fixed vectors in some order
        match = (rows[:, None, :] - V[None]).abs().sum(-1).argmin(1)
        assert torch.allclose(rows, V[match]) and len(set(match.tolist())) == 52
        deals.append(match.tolist())
    assert deals[0] != deals[1] != deals[2]
    model(input_ids=torch.tensor([ids[:5] + [1, 2, 3]])).logits.sum().backward()
    assert w.grad[ids].abs().sum() == 0 and w.grad.abs().sum() > 0  # the letters get no gradient, the rest does
    cb.on_train_end(None, None, None, model=model)
    assert torch.allclose(w[ids].detach(), V)


def test_changed_config_never_resumes_old_checkpoints(tmp_path):
    from rulealign.training import last_checkpoint, set_aside_stale_checkpoints

    (tmp_path / "checkpoint-5").mkdir()
    set_aside_stale_checkpoints(tmp_path, {"lr": 1})  # first run with this key: nothing recorded before
    assert not (tmp_path / "checkpoint-5").exists() and list(tmp_path.glob("stale-checkpoint-5-*"))
    (tmp_path / "checkpoint-7").mkdir()
    assert set_aside_stale_checkpoints(tmp_path, {"lr": 1}) == [] and (tmp_path / "checkpoint-7").exists()
    set_aside_stale_checkpoints(tmp_path, {"lr": 2})
    assert not (tmp_path / "checkpoint-7").exists() and last_checkpoint(str(tmp_path)) is None


def test_training_longer_still_resumes(tmp_path):
    from rulealign.training import set_aside_stale_checkpoints

    set_aside_stale_checkpoints(tmp_path, {"train": {"max_steps": 2, "learning_rate": 1e-3}})
    (tmp_path / "checkpoint-2").mkdir()
    assert set_aside_stale_checkpoints(tmp_path, {"train": {"max_steps": 3, "learning_rate": 1e-3}}) == []
    assert set_aside_stale_checkpoints(tmp_path, {"train": {"max_steps": 3, "learning_rate": 2e-3}})


def test_saved_family_decisions_are_reused_only_when_they_score_the_same_states_the_same_way(tmp_path):
    from rulealign.artifacts import write_manifest
    from rulealign.heldout import FAMILY_DECISIONS, family_rows, saved_family_decisions

    fams = ["hot_setpoints", "unit_F"]
    script = {"prompt_style": "compact", "max_new_tokens": 96, "eval_family_n": 10, "eval_families": fams}
    write_manifest(tmp_path, {"script": script}, "sft")
    saved = [{**r, "family": f, "completion": "<answer>+Q</answer>", "agent_action": 1, "tokens": 3}
             for f in fams for r in family_rows(f, 10)]
    (tmp_path / FAMILY_DECISIONS).write_text("\n".join(json.dumps(r) for r in saved) + "\n")
    got = saved_family_decisions(str(tmp_path), fams, 6, "compact", 96)
    assert got is not None and [len(v) for v in got.values()] == [6, 6]
    assert got["unit_F"][0]["T"] == family_rows("unit_F", 1)[0]["T"]
    assert saved_family_decisions(str(tmp_path), fams, 11, "compact", 96) is None  # more states than were scored
    assert saved_family_decisions(str(tmp_path), fams, 6, "full", 96) is None  # another prompt style
    assert saved_family_decisions(str(tmp_path), fams, 6, "compact", 160) is None  # another completion budget
    assert saved_family_decisions(str(tmp_path), ["wide_bands"], 6, "compact", 96) is None  # a family not scored
    saved[0]["T"] += 0.1  # the published states changed since
    (tmp_path / FAMILY_DECISIONS).write_text("\n".join(json.dumps(r) for r in saved) + "\n")
    assert saved_family_decisions(str(tmp_path), fams, 6, "compact", 96) is None
