"""Row operations on a GRPO batch: the verified SFT term on the advantages, and the cuts that leave the
gradient as it is (zero-advantage rows skipped, identical rows merged)."""

from __future__ import annotations

from typing import Any


def rule_divergence(completion: str, expected: str) -> int | None:
    """The character of `completion` where it first differs from `expected` (the rules' trace), ignoring the
    whitespace around it; None when the two are the same."""
    body = completion.strip()
    if body == expected:
        return None
    lead = len(completion) - len(completion.lstrip())
    n = min(len(body), len(expected))
    i = 0
    while i < n and body[i] == expected[i]:
        i += 1
    return lead + i


def token_at(tok: Any, ids: list[int], char: int) -> int:
    """Index of the token of `ids` whose decoded text holds character `char` (the last token when the text is
    shorter: a completion that stopped before the rules' trace did)."""
    lo, hi = 1, len(ids)  # the smallest k with len(decode(ids[:k])) > char; monotone in k
    if len(tok.decode(ids, skip_special_tokens=True)) <= char:
        return len(ids) - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if len(tok.decode(ids[:mid], skip_special_tokens=True)) > char:
            hi = mid
        else:
            lo = mid + 1
    return lo - 1




def verified_advantages(advantages: Any, length: int, divergence: list[int | None], bonus: float) -> Any:
    """Per-token advantages (B, length) from per-completion ones (B,), with `bonus` added on every token of each
    completion that is the rules' own trace to its end (`divergence` None), in every group, the groups whose
    completions all scored alike (advantage 0) included (GRPO, `verified_bonus`). With one optimisation pass per
    generation batch (ratio 1) the term bonus * ratio has the gradient of bonus times the completion's NLL, so the
    loss becomes GRPO's plus bonus x the SFT loss on the batch's verified completions (normalised as trl normalises
    the rest): self-training on verified answers, online and inside GRPO's step."""
    out = advantages.unsqueeze(1).expand(-1, length).clone()
    for i, j in enumerate(divergence):
        if j is None:
            out[i] += bonus
    return out


def drop_confident(advantages: Any, base: Any, divergence: list[int | None], logps: Any, mask: Any,
                   eps: float) -> tuple[Any, Any]:
    """Per-token advantages with the rows that teach only what the sampler already writes set to 0 (GRPO,
    `skip_confident`): a completion that is the rules' trace to its end (`divergence` None), in a group whose
    completions all scored alike (GRPO's own advantage `base` 0, so only the verified term moves it), and whose every
    token the sampler gives p >= 1 - eps (`logps`, the sampler's per-token log-probabilities, `mask` its tokens).
    The SFT term's gradient on such a token is at most ~sqrt(2) eps / (1 - eps) with respect to its logits while the
    policy stays at least as sure as the sampler, so the row adds next to nothing; `skip_zero_advantage` then
    leaves it out of the forward and backward passes. The normaliser (the generation batch's token count) is as it
    was. Returns the advantages and the (B,) bool of the rows dropped."""
    import math

    import torch

    m = mask.bool()
    width = min(logps.size(1), m.size(1))
    sure = ((logps[:, :width] >= math.log1p(-eps)) | ~m[:, :width]).all(dim=1) & m.any(dim=1)
    verified = torch.tensor([j is None for j in divergence], dtype=torch.bool, device=sure.device)
    drop = sure & verified & (base == 0)
    out = advantages.clone()
    out[drop] = 0
    return out, drop


def fit_advantages(inputs: dict[str, Any]) -> dict[str, Any]:
    """trl cuts a generation batch into `steps_per_generation` batches and drops each one's trailing completion
    columns that are padding in all its rows; per-token (B, T) advantages are not among the tensors it cuts, so cut
    them alike (the dropped columns are padding everywhere). One advantage per completion passes unchanged."""
    adv, width = inputs["advantages"], inputs["completion_ids"].size(1)
    if adv.dim() == 2 and adv.size(1) > width:
        return {**inputs, "advantages": adv[:, :width]}
    return inputs


def gradient_rows(inputs: dict[str, Any]) -> Any:
    """(B,) bool: the completions of a GRPO batch with an advantage other than 0 on some token of theirs (at least
    one row: the first when none has)."""
    adv, cmask = inputs["advantages"], inputs["completion_mask"].bool()
    if adv.dim() == 2:
        keep = ((adv[:, : cmask.size(1)] != 0) & cmask[:, : adv.size(1)]).any(dim=1)
    else:
        keep = (adv != 0) & cmask.any(dim=1)
    if not keep.any():
        keep[0] = True
    return keep


def rows_with_gradient(inputs: dict[str, Any]) -> dict[str, Any]:
    """A batch cut to the completions whose advantage is not 0 on some token (GRPO, `skip_zero_advantage`).

    With beta 0 (no KL term) and no entropy bonus, a completion whose every token has advantage 0 adds exactly 0 to
    trl's loss and to its gradient, whatever the ratio and the clip; with `dapo` (or `cispo`) the loss is
    normalised by `num_items_in_batch`, the generation batch's token count, which this leaves as it is. So the
    gradient is the same and the forward and backward passes skip the rows that teach nothing: the groups whose
    completions all score alike, unverified (at near-greedy sampling most groups of a wrong answer). The prompt's
    left-padding columns and the completion's trailing ones that are padding in every kept row are dropped too
    (rotary positions are relative, so a uniform shift leaves the logits as they were, up to rounding). A batch
    with no such row keeps its first row (its loss is an exact 0 with a graph, as trl expects). The step's logged
    entropy and clip ratios are then those of the kept rows."""
    return take_rows(inputs, gradient_rows(inputs))




def merge_identical_rows(inputs: dict[str, Any]) -> dict[str, Any]:
    """A batch with each set of identical rows (same prompt, same completion, same advantages) cut to its first row,
    whose advantages are multiplied by the set's size (GRPO, `merge_identical`).

    trl's per-token loss, -min(r A, clip(r) A), is linear in a positive scale of A, and identical rows have the same
    ratio r (the same tokens under the same policy and sampler), so k copies add exactly k times one copy's loss and
    gradient; with beta 0, no entropy bonus or mask and `dapo`/`cispo` the normaliser is the generation batch's token
    count, which this leaves as it is. So the gradient is the same for fewer forward and backward rows. With the
    verified bonus most rows the loss keeps are the rules' own trace, and every verified completion of a prompt is
    that one trace: a group of a greedy answer and a sample the policy writes alike is one row, not two. The step's
    logged entropy and clip ratios are then those of the distinct rows."""
    import torch

    pids, pmask = inputs["prompt_ids"], inputs["prompt_mask"].bool()
    cids, cmask = inputs["completion_ids"], inputs["completion_mask"].bool()
    adv = inputs["advantages"]
    first: dict[tuple, int] = {}
    count: dict[int, int] = {}
    for i in range(cids.size(0)):
        if adv.dim() == 2:
            w = min(adv.size(1), cmask.size(1))
            row_adv = adv[i, :w][cmask[i, :w]]
        else:
            row_adv = adv[i: i + 1]
        k = (tuple(pids[i][pmask[i]].tolist()), tuple(cids[i][cmask[i]].tolist()), tuple(row_adv.tolist()))
        j = first.setdefault(k, i)
        count[j] = count.get(j, 0) + 1
    if len(first) == cids.size(0):
        return inputs
    keep = torch.zeros(cids.size(0), dtype=torch.bool, device=cids.device)
    scale = torch.ones(cids.size(0), dtype=adv.dtype, device=adv.device)
    for j, n in count.items():
        keep[j] = True
        scale[j] = n
    scaled = adv * (scale[:, None] if adv.dim() == 2 else scale)
    return take_rows({**inputs, "advantages": scaled}, keep)




def length_buckets(inputs: dict[str, Any], buckets: int) -> list[dict[str, Any]]:
    """A GRPO batch cut into `buckets` batches of about equal rows, the rows sorted by their completion's length (then
    their prompt's), each trimmed of the columns that are padding in all its rows (`take_rows`; GRPO,
    `loss_buckets`). trl pads a batch to its longest completion, so the short answers carry columns of padding. With
    dapo (or cispo) the loss is a sum over tokens divided by the generation batch's token count
    (`num_items_in_batch`, which the buckets keep), so the buckets' losses add up to the batch's loss and their
    gradients to its gradient (up to rounding). A batch of fewer than two rows a bucket comes back whole."""
    import torch

    n = inputs["completion_ids"].size(0)
    if buckets <= 1 or n < 2 * buckets:
        return [inputs]
    clen = inputs["completion_mask"].sum(dim=1)
    plen = inputs["prompt_mask"].sum(dim=1)
    order = torch.argsort(clen * (int(plen.max()) + 1) + plen, stable=True)  # by completion, then prompt length
    out = []
    for b in range(buckets):
        keep = torch.zeros(n, dtype=torch.bool, device=clen.device)
        keep[order[b * n // buckets: (b + 1) * n // buckets]] = True
        out.append(take_rows(inputs, keep))
    return out


def take_rows(inputs: dict[str, Any], keep: Any) -> dict[str, Any]:
    """The rows `keep` (B,) bool of a GRPO batch, less the prompt's leading and the completion's trailing columns
    that are padding in every kept row (`rows_with_gradient`)."""
    import torch

    rows = keep.nonzero().squeeze(1)
    n = keep.size(0)
    out = {k: (v.index_select(0, rows) if isinstance(v, torch.Tensor) and v.dim() >= 1 and v.size(0) == n else v)
           for k, v in inputs.items()}
    pmask, cmask = out["prompt_mask"], out["completion_mask"]
    used = pmask.any(dim=0).nonzero()
    lead = int(used[0]) if len(used) else 0
    used = cmask.any(dim=0).nonzero()
    width = int(used[-1]) + 1 if len(used) else 1
    for k in ("prompt_ids", "prompt_mask"):
        out[k] = out[k][:, lead:]
    for k in ("completion_ids", "completion_mask", "old_per_token_logps", "sampling_per_token_logps",
              "ref_per_token_logps", "tool_mask"):
        if k in out and isinstance(out[k], torch.Tensor):
            out[k] = out[k][:, :width]
    if out["advantages"].dim() == 2:
        out["advantages"] = out["advantages"][:, :width]
    return out
