import pytest
import torch

from pipeline.decode import greedy_generate, lean_supported
from pipeline.kvcache import growing_cache


@pytest.fixture(scope="module")
def model():
    from transformers import AutoModelForCausalLM, Qwen2Config

    torch.manual_seed(0)
    cfg = Qwen2Config(vocab_size=64, hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                      num_key_value_heads=1, max_position_embeddings=128, pad_token_id=0, eos_token_id=1)
    return AutoModelForCausalLM.from_config(cfg).eval()


def _inputs():
    torch.manual_seed(1)
    ids = torch.randint(2, 64, (6, 9))
    mask = torch.ones_like(ids)
    mask[1, :3] = 0  # left padding of different lengths
    mask[3, :5] = 0
    mask[4, :8] = 0
    ids[mask == 0] = 0
    return {"input_ids": ids, "attention_mask": mask}


def _eos_ids(model):
    """Two tokens the random model writes early in some rows but not others: rows end at different steps."""
    with torch.no_grad():
        free = model.generate(**_inputs(), max_new_tokens=12, min_new_tokens=12, do_sample=False, pad_token_id=0,
                              eos_token_id=63)[:, 9:]
    counts = torch.bincount(free[:, 1:6].flatten(), minlength=64)
    first = [int(t) for t in counts.argsort(descending=True)[:2]]
    ends = [(row[:6] == first[0]).any() or (row[:6] == first[1]).any() for row in free]
    assert any(ends) and not all(ends)  # the check below needs rows that end and rows that run to the limit
    return first


@pytest.mark.parametrize("min_new", [None, 4])
@pytest.mark.parametrize("grow", [False, True])
def test_greedy_generate_writes_what_generate_writes(model, min_new, grow):
    eos = _eos_ids(model)
    kw = {"cache": growing_cache(3)} if grow else {}
    with torch.no_grad():
        ref = model.generate(**_inputs(), **kw, max_new_tokens=15, min_new_tokens=min_new, do_sample=False,
                             pad_token_id=0, eos_token_id=eos)
    got = greedy_generate(model, **_inputs(), max_new_tokens=15, eos_ids=eos, pad_id=0, min_new_tokens=min_new,
                          cache=growing_cache(3) if grow else None)
    n = min(ref.shape[1], got.shape[1])  # generate may run one step past the last row's end (deferred stop check)
    assert torch.equal(ref[:, :n], got[:, :n])
    assert (ref[:, n:] == 0).all() and (got[:, n:] == 0).all()
    if min_new:  # no row ends before the floor
        assert not torch.isin(got[:, 9:9 + min_new], torch.tensor(eos)).any()


def test_lean_decode_only_where_generate_adds_nothing(model):
    assert lean_supported(model)
    model.generation_config.repetition_penalty = 1.1  # what real Qwen2.5 checkpoints set: a logits processor
    try:
        assert not lean_supported(model)
    finally:
        model.generation_config.repetition_penalty = None


def test_backend_greedy_completions_are_the_same_with_and_without_the_lean_loop(tmp_path):
    from pipeline.agents import ActionAgent, TransformersBackend
    from pipeline.data import load_eval_set
    from pipeline.models import TinyModelConfig, build_tiny_model, load_for_inference

    path = build_tiny_model(TinyModelConfig(out=str(tmp_path / "m"), hidden_size=32, num_hidden_layers=1,
                                            num_attention_heads=2, num_key_value_heads=1, intermediate_size=64,
                                            corpus_states=200))
    model, tok = load_for_inference(str(path), "cpu")
    torch.manual_seed(3)
    for p in model.parameters():  # a random init this small answers every prompt alike: give prompts a say
        p.data.normal_(0, 0.4)
    rows = load_eval_set("generalization/unseen_units")[:24]
    probe = TransformersBackend(model, tok, max_new_tokens=24, lean_decode=False)
    enc = tok([tok.apply_chat_template(p, tokenize=False, add_generation_prompt=True)
               for p in ActionAgent(probe).prompts(rows)], return_tensors="pt", padding=True, add_special_tokens=False)
    with torch.no_grad():
        free = model.generate(**enc, max_new_tokens=12, do_sample=False, pad_token_id=tok.pad_token_id,
                              eos_token_id=probe.eos_ids)[:, enc["input_ids"].shape[1]:]
    stop = int(torch.bincount(free[:, 2:10].flatten()).argmax())  # a token some rows write early: an extra end
    got = {}
    for lean in (False, True):
        backend = TransformersBackend(model, tok, max_new_tokens=24, batch_size=16, lean_decode=lean)
        backend.eos_ids = sorted({*backend.eos_ids, stop})
        got[lean] = [(d.completion, d.tokens) for d in ActionAgent(backend).act(rows)]
    assert got[True] == got[False]
    assert len({c for c, _ in got[True]}) > 12  # different prompts, different completions: the check has teeth
    assert len({n for _, n in got[True]}) > 1  # and rows that end at different steps
