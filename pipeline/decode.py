"""Greedy decoding in a lean loop: the tokens `model.generate(do_sample=False)` writes, with less work per token.

Why: a decision of the tiny model is ~43 tokens, so `generate`'s per-token bookkeeping (input preparation,
stopping criteria, the full-width `input_ids` concatenation, logits processors) is paid ~43 times per call on a
model whose own forward is only a few milliseconds. This loop calls the model's forward exactly as `generate`
does (the same input ids, attention mask, position ids, cache and `logits_to_keep=1`; argmax over float32 logits;
finished rows fed the pad token) and so yields the same tokens, bit for bit on the same machine: a test checks
it against `generate` (tests/test_decode.py) and benchmarks/bench.py's `decode` section times both.

It applies only where `generate` would add nothing but the end-of-turn floor: `lean_supported` refuses a model
whose generation config asks for repetition penalties, banned or forced tokens and the like (real Qwen2.5
checkpoints set `repetition_penalty`), and the backend then calls `generate`.
"""

from __future__ import annotations

from typing import Any

# generation-config fields that add logits processors (or change decoding) in greedy `generate`, with the value
# that means "off"
_NEUTRAL = {
    "repetition_penalty": (None, 1.0), "encoder_repetition_penalty": (None, 1.0), "no_repeat_ngram_size": (None, 0),
    "encoder_no_repeat_ngram_size": (None, 0), "bad_words_ids": (None,), "force_words_ids": (None,),
    "forced_bos_token_id": (None,), "forced_eos_token_id": (None,), "suppress_tokens": (None,),
    "begin_suppress_tokens": (None,), "sequence_bias": (None,), "exponential_decay_length_penalty": (None,),
    "renormalize_logits": (None, False), "num_beams": (None, 1), "penalty_alpha": (None,),
    "guidance_scale": (None, 1.0), "watermarking_config": (None,), "min_length": (None, 0),
    "prefill_chunk_size": (None,), "low_memory": (None, False), "dola_layers": (None,), "assistant_model": (None,),
    "prompt_lookup_num_tokens": (None,), "stop_strings": (None,), "max_time": (None,),
}


def lean_supported(model: Any) -> bool:
    """True when greedy `generate` on this model only runs the forward, the argmax and the stopping rules."""
    cfg = getattr(model, "generation_config", None)
    if getattr(getattr(model, "config", None), "is_encoder_decoder", False):
        return False
    if cfg is None:
        return True
    return all(getattr(cfg, k, None) in ok for k, ok in _NEUTRAL.items())


def greedy_generate(model: Any, input_ids: Any, attention_mask: Any, max_new_tokens: int, eos_ids: list[int],
                    pad_id: int, min_new_tokens: int | None = None, cache: Any = None) -> Any:
    """(B, L + n) token ids: the prompt then n <= max_new_tokens greedy tokens, rows that ended padded with pad_id
    (what `model.generate(..., do_sample=False)` returns). `cache`: a `transformers` Cache to decode into (None: a
    DynamicCache, as `generate` makes)."""
    import torch
    from transformers import DynamicCache

    if cache is None:
        cache = DynamicCache()
    device = input_ids.device
    eos = torch.tensor(sorted(eos_ids), device=device)
    pos = attention_mask.long().cumsum(-1) - 1
    pos = pos.masked_fill(attention_mask == 0, 0)
    unfinished = torch.ones(input_ids.shape[0], dtype=torch.long, device=device)
    ones = attention_mask.new_ones((attention_mask.shape[0], 1))
    cols, ids, mask = [input_ids], input_ids, attention_mask
    floor = min_new_tokens or 0
    with torch.no_grad():
        for step in range(max_new_tokens):
            out = model(input_ids=ids, attention_mask=mask, position_ids=pos, cache=cache, use_cache=True,
                        logits_to_keep=1, return_dict=True)
            logits = out.logits[:, -1].to(copy=True, dtype=torch.float32)
            del out
            if step < floor:
                logits[:, eos] = -float("inf")
            nxt = torch.argmax(logits, dim=-1)
            nxt = nxt * unfinished + pad_id * (1 - unfinished)
            cols.append(nxt[:, None])
            unfinished = unfinished & ~torch.isin(nxt, eos)
            if not bool(unfinished.any()):
                break
            ids, pos, mask = nxt[:, None], pos[:, -1:] + 1, torch.cat([mask, ones], dim=-1)
    return torch.cat(cols, dim=-1)
