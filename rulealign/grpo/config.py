"""`RuleGRPOConfig`: trl's GRPOConfig plus what `RuleGRPOTrainer` adds (the verified SFT term, sampling in rounds,
the loss's same-gradient cuts). Every field defaults to trl's own behaviour."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from trl import GRPOConfig

# fields the subclass adds: part of a GRPO stage's key (rulealign.training.train_key)
_OWN_FIELDS = ("verified_bonus", "sampler_refresh_steps", "sampler_reuse", "sampler_greedy_first", "sampler_ratio",
              "sampler_fresh_pool", "round_fresh_optimizer", "skip_zero_advantage", "merge_identical",
              "skip_confident", "loss_buckets")


def check_linear_loss(args: Any, option: str) -> None:
    """`skip_zero_advantage` and `merge_identical` leave the gradient as it is only where a row's loss is linear in
    its advantage (a row of advantage 0 adds exactly 0, k copies add k times one) and the normaliser does not count
    the batch's rows: refuse the trl settings where it would not."""
    entropy = getattr(args, "entropy_coef", 0.0)
    for name, value, fine, allowed in (
            ("beta", args.beta, args.beta == 0, "0"),
            ("loss_type", args.loss_type, args.loss_type in ("dapo", "cispo"), "'dapo' or 'cispo'"),
            ("entropy_coef", entropy, not entropy and not getattr(args, "use_adaptive_entropy", False), "0"),
            ("top_entropy_quantile", args.top_entropy_quantile, args.top_entropy_quantile >= 1.0, "1.0")):
        if not fine:
            raise ValueError(f"grpo: {option}=true changes the gradient with {name}={value!r}; allowed: "
                             f"{name} {allowed} with it, or {option}=false")


@dataclass
class RuleGRPOConfig(GRPOConfig):
    OWN_FIELDS = _OWN_FIELDS  # a class attribute, not a field

    verified_bonus: float = field(default=0.0, metadata={
        "help": "Added to the advantage of every token of a completion that is the rules' own trace to its end, in "
                "every group: GRPO's loss plus this times the SFT loss on each batch's verified completions. 0: off."})
    sampler_refresh_steps: int = field(default=0, metadata={
        "help": "0: trl's on-policy sampling. K >= 1: a frozen copy of the policy writes every completion and is "
                "refreshed from the policy every K optimizer steps (rounds of K steps on one model's answers)."})
    sampler_reuse: bool = field(default=False, metadata={
        "help": "With sampler_refresh_steps: a round writes each prompt's group once and serves it to every later "
                "batch of the round (rewards recomputed): several passes over one model's answers for one's cost."})
    sampler_greedy_first: bool = field(default=False, metadata={
        "help": "With sampler_refresh_steps: each group's first completion is the sampler's greedy answer, the "
                "others sampled (generation_kwargs)."})
    sampler_ratio: bool = field(default=False, metadata={
        "help": "With sampler_refresh_steps: trl's ratio is policy / sampler, so epsilon and epsilon_high bound how "
                "far a round moves a reused completion. Off: the ratio is 1 (trl's on-policy case)."})
    sampler_fresh_pool: bool = field(default=False, metadata={
        "help": "With sampler_refresh_steps: the training set is one block of prompts a round, and round r draws "
                "from block r alone."})
    round_fresh_optimizer: bool = field(default=False, metadata={
        "help": "With sampler_refresh_steps: AdamW's state is emptied at each round's first step, as in separate "
                "runs from each round's weights; the learning-rate schedule stays the run's."})
    skip_zero_advantage: bool = field(default=False, metadata={
        "help": "The loss skips completions whose advantage is 0 on every token: the same gradient for less "
                "compute (needs beta 0, loss_type dapo or cispo, no entropy term)."})
    merge_identical: bool = field(default=False, metadata={
        "help": "A prompt's identical completions go through the loss once, their advantage times the copies: the "
                "same gradient for less compute (skip_zero_advantage's conditions)."})
    loss_buckets: int = field(default=1, metadata={
        "help": "k > 1: the loss runs a batch's rows in k parts sorted by completion length, each cut to its own "
                "longest row: the same loss and gradient with less padding (dapo or cispo). 1: one batch."})
    skip_confident: float = field(default=0.0, metadata={
        "help": "eps > 0: a verified completion of a group whose completions all scored alike leaves the loss when "
                "the sampler gives every one of its tokens p >= 1 - eps (its SFT term's gradient is at most ~eps a "
                "token): the verified term stops at 1 - eps. Needs verified_bonus, sampler_ratio and "
                "skip_zero_advantage. 0: off."})

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (isinstance(self.sampler_refresh_steps, int) and self.sampler_refresh_steps >= 0):
            raise ValueError(f"sampler_refresh_steps={self.sampler_refresh_steps!r}; allowed: an integer >= 0 "
                             "(0: on-policy sampling)")
        for name in ("sampler_reuse", "sampler_greedy_first", "sampler_ratio", "sampler_fresh_pool",
                     "round_fresh_optimizer"):
            if getattr(self, name) and not self.sampler_refresh_steps:
                raise ValueError(f"{name}=true needs a lagged sampler; allowed: sampler_refresh_steps >= 1 with it, "
                                 f"or {name}=false (sampler_refresh_steps={self.sampler_refresh_steps})")
        if self.sampler_refresh_steps and self.use_vllm:
            raise ValueError(f"grpo: sampler_refresh_steps={self.sampler_refresh_steps} samples with transformers' "
                             "generate on a frozen copy of the policy; use_vllm=true; allowed: use_vllm=false, or "
                             "sampler_refresh_steps=0")
        if not self.verified_bonus >= 0:
            raise ValueError(f"verified_bonus={self.verified_bonus!r}; allowed: a number >= 0 (0: off)")
        if not (isinstance(self.loss_buckets, int) and self.loss_buckets >= 1):
            raise ValueError(f"loss_buckets={self.loss_buckets!r}; allowed: an integer >= 1 (1: one batch)")
        if self.loss_buckets > 1 and self.loss_type not in ("dapo", "cispo"):
            raise ValueError(f"grpo: loss_buckets={self.loss_buckets} sums the parts' losses, which is the batch's "
                             f"loss only when the normaliser is the generation batch's token count; loss_type="
                             f"{self.loss_type!r}; allowed: loss_type 'dapo' or 'cispo' with it, or loss_buckets 1")
        if not 0.0 <= self.skip_confident < 1.0:
            raise ValueError(f"skip_confident={self.skip_confident!r}; allowed: a number in [0, 1) (0: off)")
        if self.skip_confident:
            for name in ("verified_bonus", "sampler_ratio", "skip_zero_advantage"):
                if not getattr(self, name):
                    raise ValueError(f"skip_confident={self.skip_confident} reads the sampler's log-probabilities of "
                                     f"the verified completions and drops them from the loss; {name}="
                                     f"{getattr(self, name)!r}; allowed: {name} set with it, or skip_confident 0")
        for name in ("skip_zero_advantage", "merge_identical"):
            if getattr(self, name):
                check_linear_loss(self, name)

    @property
    def rounds(self) -> int:
        """Rounds of the run: one block of prompts each with `sampler_fresh_pool`, else 1."""
        if not self.sampler_fresh_pool:
            return 1
        return -(-self.max_steps // self.sampler_refresh_steps)
