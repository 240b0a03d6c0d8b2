"""`RuleGRPOTrainer`: trl's GRPOTrainer configured by `RuleGRPOConfig`. With every added field at its default it
trains exactly as GRPOTrainer does; each field switches on one mechanism (docs/method.md §4).

It overrides four of trl's methods (`_generate_and_score_completions`, `_get_train_sampler`, `_compute_loss`) and
calls two private ones (`_tokenize_prompts`, `_get_per_token_logps_and_entropies`); their signatures are pinned by
tests/test_trl_contract.py, and pyproject.toml bounds trl to the versions tested.
"""

from __future__ import annotations

from typing import Any

from trl import GRPOTrainer

from .config import RuleGRPOConfig
from .rows import (
    drop_confident,
    fit_advantages,
    length_buckets,
    merge_identical_rows,
    rows_with_gradient,
    rule_divergence,
    token_at,
    verified_advantages,
)
from .sampler import LaggedSampler, RoundSampler, fresh_optimizer_callback, sampler_logps


class RuleGRPOTrainer(GRPOTrainer):
    """GRPOTrainer with the rules' own trace of each prompt's state at hand (the rule teacher's `digits` reasoning,
    computed, never a teacher call): a completion that is that trace to its end is verified."""

    def __init__(self, model: Any, reward_funcs: Any, args: RuleGRPOConfig, callbacks: list | None = None,
                 **kwargs: Any) -> None:
        if not isinstance(args, RuleGRPOConfig):
            raise TypeError(f"RuleGRPOTrainer: args is a {type(args).__name__}; allowed: a RuleGRPOConfig")
        if args.sampler_refresh_steps:
            if isinstance(model, str):
                raise ValueError("RuleGRPOTrainer: sampler_refresh_steps copies the policy; pass a loaded model, "
                                 f"not the name {model!r}")
            kwargs["rollout_func"] = LaggedSampler(model, args.sampler_refresh_steps, reuse=args.sampler_reuse,
                                                   greedy_first=args.sampler_greedy_first)
        if args.round_fresh_optimizer:
            callbacks = [*(callbacks or []), fresh_optimizer_callback(args.sampler_refresh_steps)]
        super().__init__(model=model, reward_funcs=reward_funcs, args=args, callbacks=callbacks, **kwargs)
        self._teacher = None

    def _expected_trace(self, row: dict) -> str:
        if self._teacher is None:
            from ..teachers import RuleTeacher

            self._teacher = RuleTeacher("digits")
        return self._teacher.trace(row)

    def _generate_and_score_completions(self, inputs):
        out = super()._generate_and_score_completions(inputs)
        base, divergence = out["advantages"], None
        if self.args.verified_bonus:
            out, divergence = self._verified(inputs, out)
        if self.args.sampler_ratio:
            out["old_per_token_logps"] = sampler_logps(self, out, self.args.skip_zero_advantage)
        if self.args.skip_confident:
            out["advantages"], drop = drop_confident(out["advantages"], base, divergence, out["old_per_token_logps"],
                                                     out["completion_mask"], self.args.skip_confident)
            mode = "train" if self.model.training else "eval"
            self._metrics[mode]["credit/confident_dropped"].append(float(drop.float().mean()))
        return out

    def _verified(self, inputs, out):
        from ..text import unit_of_prompt

        ids, mask = out["completion_ids"], out["completion_mask"]
        tok = self.processing_class
        divergence: list[int | None] = []
        for row, seq, m in zip(inputs, ids, mask):
            toks = seq[m.bool()].tolist()
            unit = row.get("unit") or unit_of_prompt(row["prompt"])
            d = rule_divergence(tok.decode(toks, skip_special_tokens=True), self._expected_trace({**row, "unit": unit}))
            divergence.append(None if d is None or not toks else token_at(tok, toks, d))
        out["advantages"] = verified_advantages(out["advantages"], ids.size(1), divergence, self.args.verified_bonus)
        mode = "train" if self.model.training else "eval"
        left = [j for j in divergence if j is not None]
        self._metrics[mode]["credit/off_trace"].append(len(left) / max(len(divergence), 1))
        if left:
            self._metrics[mode]["credit/first_wrong_token"].append(sum(left) / len(left))
        return out, divergence

    def _get_train_sampler(self, dataset=None):
        args = self.args
        if args.rounds <= 1:  # one round: trl's own sampler
            return super()._get_train_sampler(dataset)
        data = dataset if dataset is not None else self.train_dataset
        return RoundSampler(data, len(data) // args.rounds, args.sampler_refresh_steps,
                            mini_repeat_count=self.num_generations,
                            batch_size=args.generation_batch_size // self.num_generations,
                            repeat_count=self.num_iterations * args.steps_per_generation,
                            steps_per_chunk=self.num_iterations * args.steps_per_generation
                            / args.gradient_accumulation_steps, seed=args.seed)

    def _compute_loss(self, model, inputs):
        inputs = fit_advantages(inputs)
        if self.args.skip_zero_advantage and self.model.training:
            inputs = rows_with_gradient(inputs)
        if self.args.merge_identical and self.model.training:
            inputs = merge_identical_rows(inputs)
        if self.args.loss_buckets > 1 and self.model.training:
            parts = length_buckets(inputs, self.args.loss_buckets)
            return sum(super(RuleGRPOTrainer, self)._compute_loss(model, part) for part in parts)
        return super()._compute_loss(model, inputs)
