"""Greedy batched decoding that drops finished rows (`TransformersBackend`, greedy calls).

`generate` decodes every row of a batch until the longest one ends: the finished rows keep running through the
model (their tokens are padding) and their KV cache stays in every attention read. A decision here is 13-75
tokens (43 on average for the demo's agent), so a batch of 512 spends about 40 % of its decode steps on rows
that have already answered. `greedy_generate` is the same greedy decoding (the same forward calls, position ids
and argmax as `generate`; `tests/test_decoding.py` checks the tokens against `generate`), except that it takes
the finished rows out of the batch and the cache once enough of them have ended.

It is 1.2-1.55x faster than `generate` at batch 512 with every completion identical (docs/results.md); dropping
rows as soon as one ends was slower, since each drop copies the cache of the rows that stay.
"""

from __future__ import annotations

from typing import Any


def greedy_generate(model: Any, input_ids: Any, attention_mask: Any, max_new_tokens: int, eos_ids: list[int],
                    cache: Any = None, compact_share: float = 0.25) -> list[list[int]]:
    """Greedy completions of a left-padded batch: row i's new tokens, up to and including its first end token
    (no token after it). `cache`: the KV cache to fill (default a fresh `DynamicCache`). The finished rows are
    removed from the batch when they are at least `compact_share` of the rows still in it (0: at every step
    where one ends; 1: never, every row runs to the end as in `generate`)."""
    import torch
    from transformers import DynamicCache

    if not 0.0 <= compact_share <= 1.0:
        raise ValueError(f"compact_share must be in [0, 1], got {compact_share}")
    cache = DynamicCache() if cache is None else cache
    device = input_ids.device
    n_rows = input_ids.shape[0]
    out: list[list[int]] = [[] for _ in range(n_rows)]
    if max_new_tokens <= 0 or n_rows == 0:
        return out
    eos = torch.tensor(sorted(set(eos_ids)), device=device)
    mask = attention_mask.long()
    # as generate: positions count the real tokens, padding sits at position 0 (masked anyway)
    pos = (mask.cumsum(-1) - 1).masked_fill(mask == 0, 0)
    rows = torch.arange(n_rows, device=device)  # original row of each batch row
    written = torch.full((n_rows, max_new_tokens), -1, dtype=torch.long, device=device)
    tokens, step_pos = input_ids, pos
    ended = torch.zeros(n_rows, dtype=torch.bool, device=device)  # answered, not yet dropped
    steps = 0
    with torch.no_grad():
        for step in range(max_new_tokens):
            length = mask.shape[1]
            cache_position = torch.arange(length - tokens.shape[1], length, device=device)
            logits = model(input_ids=tokens, attention_mask=mask, position_ids=step_pos, cache=cache,
                           use_cache=True, cache_position=cache_position, logits_to_keep=1).logits
            nxt = logits[:, -1, :].float().argmax(-1)
            written[rows, step] = nxt  # an ended row's later tokens are cut below
            steps = step + 1
            ended = ended | torch.isin(nxt, eos)
            n_ended = int(ended.sum())
            if n_ended == ended.shape[0]:
                break
            if n_ended and n_ended >= compact_share * ended.shape[0]:
                keep = (~ended).nonzero().squeeze(-1)
                cache.batch_select_indices(keep)
                rows, nxt, mask, step_pos, ended = rows[keep], nxt[keep], mask[keep], step_pos[keep], ended[keep]
            tokens = nxt.unsqueeze(-1)
            mask = torch.cat([mask, mask.new_ones(mask.shape[0], 1)], dim=-1)
            step_pos = step_pos[:, -1:] + 1
    for r, row in enumerate(through_first_end(written[:, :steps].tolist(), eos_ids)):
        out[r] = row
    return out


def through_first_end(rows: list[list[int]], eos_ids: Any) -> list[list[int]]:
    """Each row of new tokens up to and including its first end token (the whole row when it has none)."""
    eos = set(eos_ids)
    return [row[: next((i + 1 for i, t in enumerate(row) if t in eos), len(row))] for row in rows]
