"""Stage 4 (docs/method.md §6.4): GRPO of the action agent with the reward table (trl GRPOTrainer).

Starts from the SFT checkpoint. Rewards are chosen by name from `rulealign.rewards.REWARD_REGISTRY`,
their scores come from the recipe (`reward_table`). An SFT model is nearly deterministic, so most
groups of G completions get identical rewards and carry no gradient; `pass_rate_filter` keeps the
GRPO prompts where a few sampled completions disagree with each other or the rules (open-r1 style
pass-rate filtering), so every step has signal.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..models import SYMBOL_FILE, freeze_symbol_rows, looks_local, read_symbol_marker
from ..spec import copy_spec_range
from ..states import PROMPT_KEYS
from ..training import (
    evaluate_families,
    evaluate_heldout,
    format_families,
    heldout_rows,
    reuse_heldout,
    rule_credit_grpo_class,
    train_resumable,
    trainer_stage_start,
    write_heldout,
)
from .sft import ActionScriptArguments

logger = logging.getLogger(__name__)


@dataclass
class GRPOScriptArguments(ActionScriptArguments):
    reward_funcs: list[str] = field(default_factory=lambda: ["action", "format"],
                                    metadata={"help": "Reward functions by registry name."})
    reward_table: dict[str, float] | str | None = field(
        default=None, metadata={"help": "Scores of the docs/method.md §4 cases (correct, latch_early_exit, "
                                        "polarity_inversion, "
                                        "invalid, other); unset keys keep the table of docs/method.md §4."})
    prompt_pool: int = field(default=4000, metadata={"help": "Training states considered for GRPO prompts."})
    prompt_source: str = field(default="train_data", metadata={
        "help": "'train_data' (rows of train_data's train split) or 'near_threshold' (fresh states from the train "
                "seed stream, 90 % on or near a threshold, where the remaining errors live)."})
    pass_rate_filter: bool = field(default=True, metadata={"help": "Keep only prompts the model is unsure of."})
    pass_rate_samples: int = field(default=4, metadata={
        "help": "Sampled completions per prompt for the filter; 0 with pass_rate_greedy: the greedy errors alone "
                "select the prompts (one greedy pass over the pool, the cheapest way to mine a large one)."})
    pass_rate_temperature: float = field(default=1.0, metadata={"help": "Sampling temperature for the filter."})
    pass_rate_max: float = field(default=0.99, metadata={"help": "Drop prompts whose sampled pass rate exceeds this."})
    min_prompts: int = field(default=64, metadata={"help": "Pad the filtered set with random prompts to this size."})
    pass_rate_greedy: bool = field(default=False, metadata={
        "help": "Also answer every pool prompt greedily and keep those the model gets wrong (what a deployed, greedy "
                "agent gets wrong), whatever their sampled pass rate."})
    prompt_spec_fraction: float = field(default=0.0, metadata={
        "help": "near_threshold source: share of the pool drawn over the whole supported spec range."})
    prompt_pool_unit_share: float = field(default=0.0, metadata={
        "help": "near_threshold source: share of prompts whose unit comes from the training pool (never F)."})
    hinted_prompt_share: float = field(default=0.0, metadata={
        "help": "Share of the GRPO prompts whose user turn ends with a rule-teacher 'Wait...' hint, as a retry after "
                "a failure gets (the traces stage's hinted rows, in GRPO): the agent keeps reading hints. 0: none."})
    hinted_completion: str = field(default="same", metadata={
        "help": "What the agent's traces taught a hinted prompt's answer to be (the traces stage's option of the same "
                "name): other than 'same', the hinted prompts' hints also name a wrong rule, and the reasoning "
                "rewards want that answer's reasoning (`Wait <rule>` first; columns hint_rule, hinted_completion)."})
    token_credit: str = field(default="sequence", metadata={
        "help": "'sequence': trl's one advantage per completion; 'rule_prefix': per token, from where the completion "
                "first leaves the rules' own `digits` trace of its state (before it: max(A, 0), from it on: "
                "min(A, 0); training.credit_advantages); 'verified_positive': only completions that are the rules' "
                "trace to the end are pushed up (max(A, 0)), nothing is pushed down. The rules are computed, not a "
                "teacher call. For agents trained on `digits` traces (the tiny recipes); another style would leave "
                "that trace at once."})
    verified_bonus: float = field(default=0.0, metadata={
        "help": "Added to the advantage of every token of each completion that is the rules' own trace to its end "
                "(the reward's right answer through the rules' reasoning; computed, no teacher call), in every group: "
                "GRPO's loss plus this times the SFT loss on each batch's verified completions, the self-training "
                "on verified answers inside GRPO (training.credit_advantages). 0: off."})
    symbol_shuffle: bool = field(default=False, metadata={
        "help": "For a checkpoint trained with symbol_embeddings: shuffled (its symbol marker file): deal the letter "
                "vectors to the letters in a fresh random order every step, as its SFT did, instead of training on the "
                "one deal it saved. Needs a generation every step (steps_per_generation 1, num_iterations 1), so a "
                "step's samples and its loss see the same deal."})
    sampler_refresh_steps: int = field(default=0, metadata={
        "help": "0: trl's own on-policy sampling (the policy being trained writes every completion). K >= 1: a "
                "frozen copy of the policy samples them (the input checkpoint first), refreshed from the policy every "
                "K optimizer steps: rounds of K steps on one model's answers, as trl's asynchronous GRPO trains on "
                "stale weights. Training on the policy's own moving samples harmed the paper-budget warm-up where a "
                "fixed sampler did not (docs/method.md §4, session 23)."})
    sampler_reuse: bool = field(default=False, metadata={
        "help": "With sampler_refresh_steps K: the round's sampler writes each prompt's group once and every later "
                "batch of the round holding that prompt trains on the same completions (rewards recomputed): K "
                "steps over a pool of prompts are several passes over one model's answers for the cost of one, as "
                "the offline self-training rounds (docs/method.md §4, session 24)."})
    sampler_greedy_first: bool = field(default=False, metadata={
        "help": "With sampler_refresh_steps K: the first completion of each prompt's group is the sampler's greedy "
                "answer, the other num_generations - 1 sampled (generation_kwargs): a group holds the answer the "
                "model gives and its sampled tries."})
    sampler_ratio: bool = field(default=False, metadata={
        "help": "With sampler_refresh_steps K: trl's ratio is the policy's probability over the sampler's (its "
                "old_per_token_logps, computed by the sampler), so its clip (epsilon, epsilon_high) bounds how far "
                "a round moves each completion, as PPO bounds an epoch's passes over one rollout. Off: the ratio is "
                "1 (trl's on-policy case) and a completion served again in a round is pushed down without bound."})

    sampler_fresh_pool: bool = field(default=False, metadata={
        "help": "With sampler_refresh_steps K: every round of K steps draws its prompts from a pool of its own "
                "(prompt_pool fresh states a round, prompt_pool x rounds in all), as the offline self-training rounds "
                "answer new states each round; off: every round draws from the one pool."})
    skip_zero_advantage: bool = field(default=False, metadata={
        "help": "The loss's forward and backward passes skip the completions whose advantage is 0 on every token "
                "(training.rows_with_gradient): the same gradient for less compute (with beta 0, loss_type dapo or "
                "cispo, no entropy bonus or entropy mask). At near-greedy sampling most groups of a wrong answer "
                "score alike and teach nothing; the logged entropy and clip ratios are then the kept rows'."})
    round_fresh_optimizer: bool = field(default=False, metadata={
        "help": "With sampler_refresh_steps K: the optimizer's state (AdamW's moments and step count) is emptied at "
                "the first step of every round of K steps, as in separate runs from each round's weights "
                "(training.fresh_optimizer_callback); the rate's schedule stays the run's (cosine_with_restarts with "
                "num_cycles = rounds restarts it each round). Off: the moments carry over."})
    verified_keep: float = field(default=1.0, metadata={
        "help": "With a verified_bonus and skip_zero_advantage: the loss keeps each row whose only term is the "
                "verified SFT term (a verified completion in a group that scored alike: a state the agent already "
                "solves) with this probability, its advantage divided by it (training.subsample_sft_rows): the "
                "same expected gradient from fewer rows. 1: every row."})
    merge_identical: bool = field(default=False, metadata={
        "help": "The loss's forward and backward passes take each set of identical completions of a prompt (same "
                "tokens, same advantages) once, its advantage times the set's size (training.merge_identical_rows): "
                "the same gradient for less compute, under skip_zero_advantage's conditions. Every verified "
                "completion of a prompt is the rules' one trace, so with the verified bonus most kept groups are "
                "one row, not two."})

    loss_buckets: int = field(default=1, metadata={
        "help": "The loss's rows (after skip_zero_advantage, verified_keep and merge_identical) sorted by length and "
                "run through the model in this many batches, each cut to its own longest row "
                "(training.length_buckets): the same loss and gradient for fewer padded tokens, under "
                "skip_zero_advantage's conditions. The logged entropy and clip ratios are then the mean of the "
                "buckets'. 1: one batch (trl's)."})

    def __post_init__(self) -> None:
        super().__post_init__()
        from ..training import TOKEN_CREDITS

        if not (isinstance(self.loss_buckets, int) and self.loss_buckets >= 1):
            raise ValueError(f"loss_buckets={self.loss_buckets!r}; allowed: an integer >= 1 (1: one batch)")

        if not 0 < self.verified_keep <= 1:
            raise ValueError(f"verified_keep={self.verified_keep!r}; allowed: a number in (0, 1] (1: every row)")
        if self.verified_keep < 1 and not (self.verified_bonus and self.skip_zero_advantage):
            raise ValueError(f"verified_keep={self.verified_keep} subsamples the verified SFT term's rows; allowed: "
                             "verified_bonus > 0 and skip_zero_advantage=true with it, or verified_keep=1")
        if not (isinstance(self.sampler_refresh_steps, int) and self.sampler_refresh_steps >= 0):
            raise ValueError(f"sampler_refresh_steps={self.sampler_refresh_steps!r}; allowed: an integer >= 0 "
                             "(0: on-policy sampling)")
        for name in ("sampler_reuse", "sampler_greedy_first", "sampler_ratio", "sampler_fresh_pool",
                     "round_fresh_optimizer"):
            if getattr(self, name) and not self.sampler_refresh_steps:
                raise ValueError(f"{name}=true needs a lagged sampler; allowed: sampler_refresh_steps >= 1 with it, "
                                 f"or {name}=false (sampler_refresh_steps={self.sampler_refresh_steps})")
        if self.sampler_fresh_pool and self.pass_rate_filter:
            raise ValueError("sampler_fresh_pool=true draws each round's prompts from its own block of the pool; "
                             "pass_rate_filter=true would select across the blocks; allowed: pass_rate_filter=false "
                             "with it, or sampler_fresh_pool=false")
        if self.token_credit not in TOKEN_CREDITS:
            raise ValueError(f"token_credit={self.token_credit!r}; allowed: {list(TOKEN_CREDITS)}")
        if not self.verified_bonus >= 0:
            raise ValueError(f"verified_bonus={self.verified_bonus!r}; allowed: a number >= 0 (0: off)")
        from ..teachers import check_hinted_completion

        check_hinted_completion(self.hinted_completion)
        if not 0.0 <= self.hinted_prompt_share <= 1.0:
            raise ValueError(f"hinted_prompt_share={self.hinted_prompt_share!r}; allowed: a number in [0, 1]")


def check_skip_zero_advantage(args: Any, option: str = "skip_zero_advantage=true", off: str = "") -> None:
    """`skip_zero_advantage` (and `merge_identical`) leave the gradient as it is only where a row's loss is linear in
    its advantage (a completion of advantage 0 adds exactly 0, k copies add k times one) and the normaliser does not
    count the batch's rows: refuse the trl settings where it would not."""
    entropy = getattr(args, "entropy_coef", 0.0)
    for name, value, fine, allowed in (
            ("beta", args.beta, args.beta == 0, "0"),
            ("loss_type", args.loss_type, args.loss_type in ("dapo", "cispo"), "'dapo' or 'cispo'"),
            ("entropy_coef", entropy, not entropy and not getattr(args, "use_adaptive_entropy", False), "0"),
            ("top_entropy_quantile", args.top_entropy_quantile, args.top_entropy_quantile >= 1.0, "1.0")):
        if not fine:
            raise ValueError(f"grpo: {option} changes the gradient with {name}={value!r}; allowed: "
                             f"{name} {allowed} with it, or {off or option.replace('=true', '=false')}")


def _table(script_args: GRPOScriptArguments) -> dict[str, float] | None:
    t = script_args.reward_table
    if isinstance(t, str):
        import json

        t = json.loads(t)
    return t


def _sharded_counts(rows: list[dict[str, Any]], count: Any) -> np.ndarray:
    """`count(my_rows, rank)` -> one number per row, computed on each process's share of the rows under
    `accelerate launch` and gathered, so every rank gets every row's number (N processes take 1/N the time)."""
    from accelerate import PartialState
    from accelerate.utils import gather_object

    state = PartialState()
    idx = np.array_split(np.arange(len(rows)), state.num_processes)[state.process_index]
    mine = [rows[i] for i in idx]
    local = np.asarray(count(mine, state.process_index) if mine else [], dtype=float)
    if state.num_processes == 1:
        return local
    out = np.zeros(len(rows))
    for i, h in gather_object([(int(i), float(h)) for i, h in zip(idx, local)]):
        out[i] = h
    return out


def _sampled_hits(agent: Any, rows: list[dict[str, Any]], samples: int, seed: int) -> np.ndarray:
    """Correct sampled answers per row (sharded over processes, `_sharded_counts`)."""
    def count(mine, rank):
        hits = np.zeros(len(mine))
        for k in range(samples):
            dec = agent.act(mine, do_sample=True, seed=seed + k + 1009 * rank)
            hits += np.array([d.action == r["expert_action"] for d, r in zip(dec, mine)])
        return hits

    return _sharded_counts(rows, count)


def _greedy_wrong(agent: Any, rows: list[dict[str, Any]]) -> np.ndarray:
    """Rows the greedy agent answers wrong (sharded over processes, `_sharded_counts`)."""
    return _sharded_counts(rows, lambda mine, rank: [d.action != r["expert_action"] for d, r in
                                                     zip(agent.act(mine, do_sample=False), mine)]).astype(bool)


def build_grpo_prompts(script_args: GRPOScriptArguments, model: Any, tok: Any, seed: int,
                       rounds: int = 1) -> tuple[Any, dict]:
    """GRPO prompts from the training states (never the held-out split): `rounds` blocks of `prompt_pool` prompts
    (`sampler_fresh_pool`: round r trains on block r)."""
    from datasets import load_from_disk

    from ..agents import ActionAgent, TransformersBackend

    rng = np.random.default_rng(seed)
    if script_args.prompt_source == "near_threshold":
        from datasets import Dataset

        from ..states import draw_units, mixed_states, states_to_columns

        n = script_args.prompt_pool * rounds
        arr = mixed_states(n, seed + 101, "train", script_args.prompt_spec_fraction, threshold_fraction=0.9,
                           kinds=("paper", "feasible", "hard"))
        units = draw_units(n, seed, ["Q"], script_args.prompt_pool_unit_share)
        pool = Dataset.from_dict(states_to_columns(arr, ["Q"], script_args.prompt_style, seed, units))
    elif script_args.prompt_source == "train_data":
        src = load_from_disk(script_args.train_data, keep_in_memory=True)["train"]
        if rounds > 1 and len(src) < script_args.prompt_pool * rounds:
            raise ValueError(f"grpo: sampler_fresh_pool=true needs prompt_pool x rounds = {script_args.prompt_pool} x "
                             f"{rounds} training states; train_data={script_args.train_data!r} has {len(src)}; "
                             "allowed: a smaller prompt_pool, fewer rounds (max_steps / sampler_refresh_steps), or "
                             "more states (`rulealign states --n`)")
        idx = rng.permutation(len(src))[: min(script_args.prompt_pool * rounds, len(src))]
        pool = src.select(idx.tolist())
    else:
        raise ValueError(f"prompt_source={script_args.prompt_source!r}; allowed: ['train_data', 'near_threshold']")
    stats: dict[str, Any] = {"pool": len(pool)}
    samples = script_args.pass_rate_samples
    if script_args.pass_rate_filter and (samples < 0 or (samples == 0 and not script_args.pass_rate_greedy)):
        raise ValueError(f"grpo: pass_rate_samples={samples} selects no prompts; allowed: an integer >= 1, or 0 "
                         "together with pass_rate_greedy=true (the greedy errors alone select the prompts)")
    if script_args.pass_rate_filter and len(pool):
        rows = pool.select_columns([*PROMPT_KEYS, "expert_action"]).to_list()
        backend = TransformersBackend(model, tok, max_new_tokens=script_args.max_new_tokens,
                                      batch_size=script_args.eval_batch_size, do_sample=True,
                                      temperature=script_args.pass_rate_temperature)
        agent = ActionAgent(backend)
        t0 = time.perf_counter()
        was_training = model.training
        model.eval()
        rate = _sampled_hits(agent, rows, samples, seed) / samples if samples else None
        greedy_wrong = _greedy_wrong(agent, rows) if script_args.pass_rate_greedy else np.zeros(len(rows), bool)
        if was_training:
            model.train()
        # no sampled pass: no prompt counts as unsure by its pass rate, the greedy errors alone are kept
        unsure = rate <= script_args.pass_rate_max if samples else np.zeros(len(rows), bool)
        keep = np.flatnonzero(unsure | greedy_wrong)
        stats["unsure"] = int(len(keep))
        if script_args.pass_rate_greedy:
            stats["greedy_wrong"] = int(greedy_wrong.sum())
        if len(keep) < script_args.min_prompts:
            rest = np.setdiff1d(np.arange(len(rows)), keep)
            keep = np.concatenate([keep, rng.permutation(rest)[: script_args.min_prompts - len(keep)]])
        stats.update(kept=int(len(keep)), mean_pass_rate=float(rate.mean()) if samples else None,
                     filter_seconds=round(time.perf_counter() - t0, 1))
        pool = pool.select(sorted(keep.tolist()))
        logger.info("grpo: pass-rate filter: %d of %d prompts unsure (%s%s); training on %d",
                    stats["unsure"], len(rows),
                    f"mean sampled pass rate {rate.mean():.3f}" if samples else "greedy errors only",
                    f", {stats['greedy_wrong']} wrong greedily" if "greedy_wrong" in stats else "", len(keep))
    if script_args.hinted_prompt_share > 0 and len(pool):
        pool = _with_hints(pool, script_args.hinted_prompt_share, seed, script_args.hinted_completion)
        stats["hinted"] = int(sum(pool["hinted"]))
    # the state beside the prompt: rewards that check the reasoning lines (rewards.reasoning_reward) read it
    cols = ["prompt", "expert_action", "rule", "unit",
            *(k for k in PROMPT_KEYS if k != "unit" and k in pool.column_names)]
    extra = [c for c in ("hinted", "hint_rule", "hinted_completion") if c in pool.column_names]
    return pool.select_columns(cols + extra), stats


def _with_hints(pool: Any, share: float, seed: int, mode: str = "same") -> Any:
    """A seeded `share` of the prompts get a rule-teacher hint at the end of the user turn (`hinted` column); under
    a `mode` other than 'same' the hints name a wrong rule too, `hint_rule` holds the rule a hinted answer opens
    with ('' when unhinted) and `hinted_completion` the mode."""
    from ..teachers import RuleTeacher, with_wrong_rules
    from ..text import with_hint

    k = int(round(share * len(pool)))
    pick = set(np.random.default_rng(seed + 7).permutation(len(pool))[:k].tolist())
    rows = pool.select_columns(list(PROMPT_KEYS) + ["expert_action"]).to_list()
    marked = mode != "same"
    if marked:
        rows = with_wrong_rules(rows, seed + 8)
    hints = RuleTeacher().hints(rows, seed)

    def add(row, i):
        hinted = i in pick
        out = {"prompt": with_hint(row["prompt"], hints[i]) if hinted else row["prompt"], "hinted": hinted}
        if marked:
            out["hint_rule"] = row["rule"] if hinted else ""
            out["hinted_completion"] = mode
        return out

    return pool.map(add, with_indices=True)


def run_grpo(script_args: GRPOScriptArguments, training_args: Any, model_args: Any) -> Path:
    from trl import GRPOTrainer

    from ..artifacts import write_manifest
    from ..models import load_model
    from ..rewards import get_reward_funcs

    if script_args.sampler_refresh_steps and training_args.use_vllm:
        raise ValueError(f"grpo: sampler_refresh_steps={script_args.sampler_refresh_steps} samples with transformers' "
                         "generate on a frozen copy of the policy; use_vllm=true; allowed: use_vllm=false, or "
                         "sampler_refresh_steps=0")
    if script_args.skip_zero_advantage:
        check_skip_zero_advantage(training_args)
    if script_args.merge_identical:
        check_skip_zero_advantage(training_args, "merge_identical=true")
    if script_args.loss_buckets > 1:
        check_skip_zero_advantage(training_args, f"loss_buckets={script_args.loss_buckets}", "loss_buckets=1")
    out, key, fresh = trainer_stage_start("grpo", script_args, training_args, model_args,
                                          (model_args.model_name_or_path, script_args.train_data,
                                           script_args.eval_states))
    if fresh:
        return out
    name = model_args.model_name_or_path
    local = looks_local(name)
    if local and not Path(name).exists():
        raise FileNotFoundError(f"grpo: model_name_or_path={name!r} does not exist; train it first, e.g. "
                                "`rulealign run recipes/tiny-cpu --only states traces sft` (about 6 minutes on CPU)")
    if not Path(script_args.train_data).exists():
        raise FileNotFoundError(f"grpo: train_data={script_args.train_data!r} does not exist; run "
                                "`rulealign run recipes/tiny-cpu --only states` (or `rulealign states`)")
    reward_funcs = get_reward_funcs(script_args.reward_funcs, _table(script_args))
    model, tok = load_model(model_args)
    symbols = read_symbol_marker(name) if local else None
    callbacks = []
    if script_args.symbol_shuffle and not symbols:
        raise ValueError(f"grpo: symbol_shuffle=true needs a checkpoint trained with symbol_embeddings: shuffled (a "
                         f"{SYMBOL_FILE} beside its config); model_name_or_path={name!r} has none; allowed: false")
    if symbols and script_args.symbol_shuffle:  # SFT's deal per step (its callback freezes the rows too)
        if training_args.steps_per_generation != 1 or training_args.num_iterations != 1:
            raise ValueError(f"grpo: symbol_shuffle needs a generation every step; steps_per_generation="
                             f"{training_args.steps_per_generation}, num_iterations={training_args.num_iterations}; "
                             "allowed: 1 and 1 (generation_batch_size = per_device_train_batch_size x processes)")
        from ..models import symbol_embedding_callback

        callbacks.append(symbol_embedding_callback(tok, symbols["std"], symbols["seed"]))
    elif symbols:  # the letter rows stay the random draw the SFT stage left (an unseen symbol stays like a seen one)
        freeze_symbol_rows(model, symbols["token_ids"])
    if script_args.round_fresh_optimizer:
        from ..training import fresh_optimizer_callback

        callbacks.append(fresh_optimizer_callback(script_args.sampler_refresh_steps))
    rows = heldout_rows(script_args.eval_states, script_args.eval_n) if script_args.eval_n else []
    before = fam_before = None
    if rows and training_args.process_index == 0:  # the main process scores; the others only train
        # the SFT stage scored these very states with this very checkpoint: reuse its saved decisions
        reused = reuse_heldout(name, script_args, rows) if local else None
        if reused is not None:
            before, fam_before = reused
        else:
            before = evaluate_heldout(model, tok, rows, script_args.eval_batch_size, script_args.max_new_tokens,
                                      script_args.prompt_style)
            fam_before = evaluate_families(model, tok, script_args)
        print(f"grpo: held-out greedy accuracy before GRPO {before['accuracy']:.4f} on {before['n']} states"
              + (" (the input checkpoint's saved decisions)" if reused is not None else ""))
    rounds = (-(-training_args.max_steps // script_args.sampler_refresh_steps)
              if script_args.sampler_fresh_pool else 1)
    train, prompt_stats = build_grpo_prompts(script_args, model, tok, training_args.seed, rounds)
    if rounds > 1:
        prompt_stats["rounds"] = rounds
    round_pool = (script_args.prompt_pool, script_args.sampler_refresh_steps) if rounds > 1 else None
    trainer_class = (GRPOTrainer if script_args.token_credit == "sequence" and not script_args.verified_bonus
                     and not script_args.sampler_ratio and not script_args.skip_zero_advantage and not round_pool
                     and not script_args.merge_identical and script_args.loss_buckets == 1
                     else rule_credit_grpo_class(script_args.token_credit, script_args.verified_bonus,
                                                 script_args.sampler_ratio, script_args.skip_zero_advantage,
                                                 round_pool, script_args.merge_identical,
                                                 script_args.verified_keep, training_args.seed,
                                                 script_args.loss_buckets))
    extra_kw: dict[str, Any] = {}
    if script_args.sampler_refresh_steps:
        from ..training import LaggedSampler

        extra_kw["rollout_func"] = LaggedSampler(model, script_args.sampler_refresh_steps,
                                                 reuse=script_args.sampler_reuse,
                                                 greedy_first=script_args.sampler_greedy_first)
    trainer = trainer_class(model=model, reward_funcs=reward_funcs, args=training_args, train_dataset=train,
                            processing_class=tok, callbacks=callbacks or None, **extra_kw)
    _, train_seconds = train_resumable(trainer, tok, training_args, "grpo", key)
    extra: dict[str, Any] = {"train_seconds": round(train_seconds, 1), "global_step": trainer.state.global_step,
                             "prompts": prompt_stats, "log_history": trainer.state.log_history}
    if "rollout_func" in extra_kw:  # how much of the training the lagged sampler wrote (the rest reused)
        extra["sampler"] = {"completions_written": extra_kw["rollout_func"].generated,
                            "completions_served": extra_kw["rollout_func"].served}
        if script_args.sampler_ratio:  # rows whose sampler log-probs were computed (reuse: once a round)
            extra["sampler"]["logps_computed"] = extra_kw["rollout_func"].logps_computed
    if rows and trainer.is_world_process_zero():
        res = evaluate_heldout(trainer.model, tok, rows, script_args.eval_batch_size, script_args.max_new_tokens,
                               script_args.prompt_style)
        err_b, err_a = 1 - before["accuracy"], 1 - res["accuracy"]
        rel = (err_b - err_a) / err_b if err_b > 0 else None  # undefined: no error to reduce
        fam = evaluate_families(trainer.model, tok, script_args, out)
        summary = {"stage": "grpo", "checkpoint": str(out), "accuracy_before": before["accuracy"],
                   "error_rate_before": err_b, "error_rate_after": err_a, "relative_error_reduction": rel,
                   "per_rule_before": before["per_rule"], "per_family": fam, "per_family_before": fam_before}
        if fam:
            print("grpo: held-out accuracy per family, before: " + format_families(fam_before) + "; after: "
                  + format_families(fam))
        write_heldout(out, res, rows, summary)
        write_heldout(out, before, rows, {}, name="heldout_before")
        extra.update(heldout_accuracy=res["accuracy"], heldout_accuracy_before=before["accuracy"])
        change = f"{100 * (err_a - err_b) / err_b:+.1f} % relative change" if rel is not None else None
        print(f"grpo: held-out greedy accuracy {before['accuracy']:.4f} -> {res['accuracy']:.4f} "
              f"(error {err_b:.4f} -> {err_a:.4f}, {change or 'no held-out error before GRPO to reduce'})")
    if trainer.is_world_process_zero():
        if local:
            copy_spec_range(name, out)
            if symbols:
                (out / SYMBOL_FILE).write_text((Path(name) / SYMBOL_FILE).read_text())
        write_manifest(out, key, "grpo", extra)
    return out
