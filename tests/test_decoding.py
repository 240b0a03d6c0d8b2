import pytest
import torch
from tiny_models import random_qwen

from rulealign.decoding import greedy_generate
from rulealign.kvcache import growing_cache

EOS = [1, 5, 9, 13]  # several end tokens, so that random-weight rows end at different steps


@pytest.fixture(scope="module")
def model():
    return random_qwen(32)


def _inputs(n=12, length=9):
    torch.manual_seed(1)
    ids = torch.randint(2, 32, (n, length))
    mask = torch.ones_like(ids)
    for i in range(n):  # left padding of different lengths
        mask[i, :i % 6] = 0
    ids[mask == 0] = 0
    return ids, mask


def _reference(model, ids, mask, max_new):
    with torch.no_grad():
        gen = model.generate(input_ids=ids, attention_mask=mask, max_new_tokens=max_new, do_sample=False,
                             top_k=None, pad_token_id=0, eos_token_id=EOS)
    out = []
    for row in gen[:, ids.shape[1]:].tolist():
        n = next((i + 1 for i, t in enumerate(row) if t in EOS), len(row))
        out.append(row[:n])
    return out


@pytest.mark.parametrize("share", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("grow", [False, True])
def test_greedy_generate_is_generate_with_the_finished_rows_dropped(model, share, grow):
    ids, mask = _inputs()
    want = _reference(model, ids, mask, 24)
    lengths = {len(r) for r in want}
    assert len(lengths) >= 3 and max(lengths) == 24  # rows end at different steps, some never: the test bites
    batch_sizes = []
    hook = model.model.register_forward_pre_hook(
        lambda mod, args, kw: batch_sizes.append(kw["input_ids"].shape[0]), with_kwargs=True)
    try:
        got = greedy_generate(model, ids, mask, 24, EOS, cache=growing_cache(4) if grow else None,
                              compact_share=share)
    finally:
        hook.remove()
    assert got == want
    if share < 1.0:  # finished rows left the batch
        assert batch_sizes[-1] < ids.shape[0] and batch_sizes == sorted(batch_sizes, reverse=True)
    else:
        assert set(batch_sizes) == {ids.shape[0]}


def test_greedy_generate_edge_cases(model):
    ids, mask = _inputs(3)
    assert greedy_generate(model, ids, mask, 0, EOS) == [[], [], []]
    assert greedy_generate(model, ids, mask, 1, EOS) == [r[:1] for r in _reference(model, ids, mask, 1)]
    with pytest.raises(ValueError, match="compact_share"):
        greedy_generate(model, ids, mask, 4, EOS, compact_share=1.5)
