"""Sampling of GRPO's completions in rounds: a frozen copy of the policy (the lagged sampler), its own
log-probabilities for trl's ratio, prompts drawn round by round, and a fresh optimizer each round."""

from __future__ import annotations

from typing import Any

from .rows import gradient_rows, take_rows


class LaggedSampler:
    """trl `rollout_func` for GRPO whose completions come from a frozen copy of the policy, refreshed from it every
    `refresh_steps` optimizer steps (`sampler_refresh_steps`). Sampling is the trainer's own: its
    `generation_config` (trl builds it from temperature, top_p, top_k, min_p, repetition_penalty,
    max_completion_length and generation_kwargs), prompts left-padded with trl's `pad`; the loss is trl's, on these
    completions. The refresh copies the policy's weights as they are at that step (with `symbol_shuffle`, that step's
    letter deal: a deal the policy was trained to read, like any other).

    `reuse` (`sampler_reuse`): a round writes each prompt's group once; every later batch of the round that holds the
    prompt gets the same completions (rewards and advantages are recomputed by trl, as for any batch), so a round of
    K steps over a pool of P prompts trains K * batch / P passes over one model's answers for the cost of one pass,
    as the offline self-training rounds do (docs/method.md §4). `greedy_first` (`sampler_greedy_first`): the first
    completion of each group is the snapshot's greedy answer, the others sampled: a group holds the answer the model
    gives and its sampled tries (the offline rounds' greedy answer plus sampled tries on what it gets wrong)."""

    def __init__(self, model: Any, refresh_steps: int, reuse: bool = False, greedy_first: bool = False) -> None:
        import copy

        if refresh_steps < 1:
            raise ValueError(f"sampler_refresh_steps={refresh_steps}; allowed: an integer >= 1 here")
        self.refresh_steps = refresh_steps
        self.reuse = reuse
        self.greedy_first = greedy_first
        self.snapshot = copy.deepcopy(model).eval()
        for p in self.snapshot.parameters():
            p.requires_grad_(False)
        self.refreshed_at = 0
        # reuse: the round's completions, per prompt text, in the order they were written (a prompt's k-th
        # occurrence in any later batch of the round gets its k-th completion); emptied at each refresh
        self.memo: dict[str, dict[int, list[int]]] = {}
        self.generated = 0  # completions written by the snapshot (all rounds)
        self.served = 0  # completions returned (all rounds)
        self.fused_head = False  # sampler_logps: trl's fused LM head added to the snapshot (once; kept by refreshes)
        # sampler_logps with reuse: each served row's (prompt, slot) key, and the round's log-probs by key
        self.last_keys: list[tuple[str, int]] | None = None
        self.logps: dict[tuple[str, int], Any] = {}
        self.logps_computed = 0  # rows whose sampler log-probs were computed (all rounds)

    def refresh(self, policy: Any, step: int) -> None:
        """Copy the policy; the rounds stay on multiples of K, so a run resumed mid-round (the snapshot is then the
        resumed policy) refreshes where the uninterrupted run would have."""
        self.snapshot.load_state_dict(policy.state_dict())
        self.refreshed_at = step - step % self.refresh_steps
        self.memo = {}
        self.logps = {}

    def _generate(self, prompt_ids: list[list[int]], trainer: Any, greedy: bool) -> list[list[int]]:
        import torch
        from trl.trainer.utils import pad

        from ..decoding import greedy_generate, through_first_end

        if not prompt_ids:
            return []
        device = next(self.snapshot.parameters()).device
        ids = pad([torch.tensor(p) for p in prompt_ids], padding_value=trainer.processing_class.pad_token_id,
                  padding_side="left").to(device)
        mask = pad([torch.ones(len(p), dtype=torch.long) for p in prompt_ids], padding_value=0,
                   padding_side="left").to(device)
        config = trainer.generation_config
        extra: dict[str, Any] = {}
        if device.type == "cpu":  # the agents' in-place KV cache: the same values, no copy a token (kvcache.py)
            from ..kvcache import growing_cache

            extra["cache"] = growing_cache(config.max_new_tokens + 1)
        plain = (config.repetition_penalty in (None, 1.0) and not config.min_new_tokens
                 and not getattr(config, "bad_words_ids", None))  # nothing greedy_generate does not do
        if greedy and plain:
            # the greedy answers as `generate` writes them, the finished rows dropped from the batch
            # (tests/test_decoding.py); each row ends at its first end token
            with torch.no_grad():
                completions = greedy_generate(self.snapshot, ids, mask, config.max_new_tokens,
                                              list(trainer.eos_token_ids), cache=extra.get("cache"))
        else:
            if greedy:
                import copy

                config = copy.deepcopy(config)
                config.do_sample = False
                for name in ("temperature", "top_p", "top_k", "min_p"):  # unset: transformers warns of unused ones
                    setattr(config, name, None)
            with torch.no_grad():
                out = self.snapshot.generate(input_ids=ids, attention_mask=mask, generation_config=config, **extra)
            completions = through_first_end(out[:, ids.size(1):].tolist(), trainer.eos_token_ids)
        self.generated += len(completions)
        return completions

    def __call__(self, prompts: list, trainer: Any) -> dict[str, Any]:
        step = trainer.state.global_step
        if step - self.refreshed_at >= self.refresh_steps:
            self.refresh(trainer.accelerator.unwrap_model(trainer.model), step)
        prompt_ids, _, _ = trainer._tokenize_prompts(prompts)
        prompt_ids = [list(p) for p in prompt_ids]
        self.served += len(prompts)
        if not self.reuse and not self.greedy_first:
            return {"prompt_ids": prompt_ids, "completion_ids": self._generate(prompt_ids, trainer, False),
                    "logprobs": None}
        # a prompt's k-th occurrence (in this call, after those of earlier calls of the round when reusing) is its
        # group's k-th completion; with greedy_first, completion 0 of a group is the snapshot's greedy answer
        keys = [repr(p) for p in prompts]
        memo = self.memo if self.reuse else {}
        seen: dict[str, int] = {}
        slot = []
        for k in keys:
            slot.append(seen.get(k, 0))
            seen[k] = slot[-1] + 1
        todo = [(i, k) for i, (k, j) in enumerate(zip(keys, slot)) if j not in memo.get(k, {})]
        greedy = [(i, k) for i, k in todo if self.greedy_first and slot[i] == 0]
        sampled = [(i, k) for i, k in todo if not (self.greedy_first and slot[i] == 0)]
        for group, is_greedy in ((greedy, True), (sampled, False)):
            for (i, k), c in zip(group, self._generate([prompt_ids[i] for i, _ in group], trainer, is_greedy)):
                memo.setdefault(k, {})[slot[i]] = c
        completions = [memo[k][j] for k, j in zip(keys, slot)]
        self.last_keys = list(zip(keys, slot))
        return {"prompt_ids": prompt_ids, "completion_ids": completions, "logprobs": None}


def sampler_logps(trainer: Any, out: dict[str, Any], skip_zero_advantage: bool = False) -> Any:
    """The lagged sampler's own per-token log-probabilities of a batch's completions, computed as trl computes the
    policy's (its `_get_per_token_logps_and_entropies`, at the loss's temperature), so that trl's ratio is
    policy / sampler and its clip (`epsilon`, `epsilon_high`) bounds how far a round moves each completion: a
    completion served again in the round (`sampler_reuse`) stops being pushed down once the policy gives it
    1 - epsilon of the sampler's probability (`sampler_ratio`)."""
    import torch

    sampler = trainer.rollout_func
    if not sampler.fused_head:  # trl scores with a fused LM head it adds to the models it holds
        from trl.trainer.utils import add_fused_lm_head

        add_fused_lm_head(sampler.snapshot, temperature=trainer.temperature,
                          cast_lm_head_to_fp32=trainer.args.cast_lm_head_to_fp32)
        sampler.fused_head = True
    n = out["completion_ids"].size(0)
    # only the rows the loss keeps need the ratio (`rows_with_gradient`); the rest stay 0
    keep = gradient_rows(out) if skip_zero_advantage else torch.ones(n, dtype=torch.bool)
    keys = sampler.last_keys if sampler.reuse else None  # a reused completion's log-probs are computed once a round
    todo = keep.clone()
    if keys is not None:
        todo &= torch.tensor([keys[i] not in sampler.logps for i in range(n)])
    filled = torch.zeros(out["completion_ids"].shape, device=out["completion_ids"].device)
    if todo.any():
        part = take_rows(out, todo)
        ids = torch.cat([part["prompt_ids"], part["completion_ids"]], dim=1)
        mask = torch.cat([part["prompt_mask"], part["completion_mask"]], dim=1)
        with torch.no_grad():
            logps, _, _ = trainer._get_per_token_logps_and_entropies(
                sampler.snapshot, ids, mask, part["completion_ids"].size(1),
                batch_size=trainer.args.per_device_train_batch_size)
        filled = filled.to(logps.dtype)
        filled[todo, : logps.size(1)] = logps
    lengths = out["completion_mask"].sum(dim=1).tolist()
    if keys is not None:
        for i in keep.nonzero().squeeze(1).tolist():
            if todo[i]:
                sampler.logps[keys[i]] = filled[i, : lengths[i]].clone()
            else:
                filled[i, : lengths[i]] = sampler.logps[keys[i]]
    sampler.logps_computed += int(todo.sum())
    return filled


def fresh_optimizer_callback(steps: int) -> Any:
    """A TrainerCallback that empties the optimizer's state at the first step of every round of `steps` optimizer
    steps after the first (`round_fresh_optimizer`): AdamW's moments and step count start anew, as in a
    separate run from the last round's weights, while the schedule (e.g. `cosine_with_restarts`) and the checkpoints
    stay one run's. A run resumed at a round's first step empties it there too, as the uninterrupted run did."""
    from transformers import TrainerCallback

    class FreshOptimizer(TrainerCallback):
        def __init__(self) -> None:
            self.resets: list[int] = []  # the steps at which the state was emptied

        def on_step_begin(self, args, state, control, optimizer=None, **kw):
            if optimizer is not None and state.global_step and state.global_step % steps == 0:
                inner = getattr(optimizer, "optimizer", optimizer)  # accelerate wraps torch's optimizer
                if inner.state and (not self.resets or self.resets[-1] != state.global_step):
                    inner.state.clear()
                    self.resets.append(state.global_step)

    return FreshOptimizer()


class RoundSampler:
    """trl's RepeatSampler by rounds (`sampler_fresh_pool`): the dataset is blocks of `pool` prompts, and
    the `steps` optimizer steps of round r draw their prompts from block r alone, in shuffled passes over it (a
    pass's last partial chunk is dropped, as trl drops an epoch's). Each chunk of `batch_size` prompts is yielded
    `repeat_count` times, each prompt `mini_repeat_count` times in a row, as trl's sampler does; a chunk trains
    `steps_per_chunk` optimizer steps. One epoch covers every round; it is seeded, so a resumed run (the Trainer
    skips the batches already trained on) sees the same prompts."""

    def __init__(self, data_source: Any, pool: int, steps: int, mini_repeat_count: int, batch_size: int,
                 repeat_count: int, steps_per_chunk: float, seed: int) -> None:
        chunks = steps / steps_per_chunk
        if chunks != int(chunks) or chunks < 1:
            raise ValueError(f"sampler_fresh_pool: a round of sampler_refresh_steps={steps} optimizer steps is "
                             f"{chunks:g} generation batches; allowed: a multiple of {steps_per_chunk:g} steps "
                             "(num_iterations x steps_per_generation / gradient_accumulation_steps)")
        if batch_size > pool:
            raise ValueError(f"sampler_fresh_pool: a generation batch holds {batch_size} prompts, more than a round's "
                             f"prompt_pool={pool}; allowed: prompt_pool >= generation_batch_size / num_generations")
        self.rounds = len(data_source) // pool
        self.pool, self.chunks = pool, int(chunks)
        self.mini, self.batch, self.repeat, self.seed = mini_repeat_count, batch_size, repeat_count, seed

    def order(self) -> list[list[int]]:
        """The chunks of prompt indices, round after round."""
        import numpy as np

        rng = np.random.default_rng(self.seed)
        out = []
        for r in range(self.rounds):
            mine: list[list[int]] = []
            while len(mine) < self.chunks:
                perm = (r * self.pool + rng.permutation(self.pool)).tolist()
                mine += [perm[i:i + self.batch] for i in range(0, self.pool - self.batch + 1, self.batch)]
            out += mine[: self.chunks]
        return out

    def __iter__(self):
        for chunk in self.order():
            for _ in range(self.repeat):
                for index in chunk:
                    for _ in range(self.mini):
                        yield index

    def __len__(self) -> int:
        return self.rounds * self.chunks * self.batch * self.repeat * self.mini
