import pytest
import torch
from tiny_models import random_qwen

from rulealign.kvcache import growing_cache


@pytest.fixture(scope="module")
def model():
    return random_qwen(64)


def _inputs():
    torch.manual_seed(1)
    ids = torch.randint(2, 64, (5, 9))
    mask = torch.ones_like(ids)
    mask[1, :3] = 0  # left padding of different lengths
    mask[3, :5] = 0
    ids[mask == 0] = 0
    return {"input_ids": ids, "attention_mask": mask}


@pytest.mark.parametrize("sample", [False, True])
def test_growing_cache_generates_what_the_dynamic_cache_does(model, sample):
    outs = []
    for cache in (None, growing_cache(4)):  # a reserve of 4 < 20 new tokens: the buffer must grow on the way
        torch.manual_seed(7)
        kw = {"cache": cache} if cache is not None else {}
        with torch.no_grad():
            outs.append(model.generate(**_inputs(), **kw, max_new_tokens=20, min_new_tokens=20, do_sample=sample,
                                       top_k=None, pad_token_id=0, eos_token_id=1))
    assert torch.equal(outs[0], outs[1])


def test_growing_layer_writes_in_place_and_readopts_replaced_tensors():
    cache = growing_cache(8)
    k = torch.randn(3, 2, 5, 4)
    keys, _ = cache.update(k, k.clone(), 0)
    ptr = keys.data_ptr()
    step = torch.randn(3, 2, 1, 4)
    keys, values = cache.update(step, step.clone(), 0)
    assert keys.data_ptr() == ptr and keys.shape[-2] == 6  # the same buffer, one more position
    assert torch.equal(keys, torch.cat([k, step], dim=-2)) and torch.equal(values, torch.cat([k, step], dim=-2))
    layer = cache.layers[0]
    layer.batch_select_indices(torch.tensor([0, 2]))  # replaces the tensors: the next update adopts them
    keys, _ = cache.update(step[:2], step[:2].clone(), 0)
    assert keys.shape == (2, 2, 7, 4)
    assert torch.equal(keys, torch.cat([torch.cat([k, step], dim=-2)[[0, 2]], step[:2]], dim=-2))
    layer.crop(-3)
    keys, _ = cache.update(step[:2], step[:2].clone(), 0)
    assert keys.shape[-2] == 5 and cache.get_seq_length() == 5
