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

from ..heldout import (
    evaluate_families,
    evaluate_heldout,
    format_families,
    heldout_rows,
    reuse_heldout,
    table_of,
    write_heldout,
)
from ..models import SYMBOL_FILE, freeze_symbol_rows, looks_local, read_symbol_marker
from ..ruletable import copy_table
from ..scenarios import rng_for
from ..spec import copy_spec_range
from ..training import train_resumable, trainer_stage_start
from .sft import ActionScriptArguments

logger = logging.getLogger(__name__)


@dataclass
class GRPOScriptArguments(ActionScriptArguments):
    """The GRPO stage's data and reward fields; the trainer's own are `RuleGRPOConfig`'s (rulealign.grpo)."""

    reward_funcs: list[str] = field(default_factory=lambda: ["action", "format"],
                                    metadata={"help": "Reward functions by registry name."})
    reward_table: dict[str, float] | str | None = field(
        default=None, metadata={"help": "Scores of the docs/method.md §4 cases (correct, latch_early_exit, "
                                        "polarity_inversion, invalid, other); unset keys keep the table's."})
    prompt_pool: int = field(default=4000, metadata={
        "help": "Training states considered for GRPO prompts (a round's block with sampler_fresh_pool)."})
    prompt_source: str = field(default="train_data", metadata={
        "help": "'train_data' (rows of train_data's train split) or 'near_threshold' (fresh states from the train "
                "seed stream, 90 % on or near a threshold, where the remaining errors live)."})
    pass_rate_filter: bool = field(default=True, metadata={"help": "Keep only prompts the model is unsure of."})
    pass_rate_samples: int = field(default=4, metadata={"help": "Sampled completions per prompt for the filter."})
    pass_rate_temperature: float = field(default=1.0, metadata={"help": "Sampling temperature for the filter."})
    pass_rate_max: float = field(default=0.99, metadata={"help": "Drop prompts whose sampled pass rate exceeds this."})
    min_prompts: int = field(default=64, metadata={"help": "Pad the filtered set with random prompts to this size."})
    prompt_spec_fraction: float = field(default=0.0, metadata={
        "help": "near_threshold source: share of the pool drawn over the whole supported spec range."})
    prompt_shift_fraction: float = field(default=0.0, metadata={
        "help": "near_threshold source: share of the pool's states (of its spec-range share, for the default table) "
                "whose reading is one integer digit off a threshold (the states stage's shift_fraction), where a "
                "tiny model's digit alignment fails."})
    prompt_state_draws: bool = field(default=False, metadata={
        "help": "near_threshold source, a rule table: the pool also takes the rare-case draws of the states stage "
                "that wrote train_data (its manifest's end_fraction, reading_end_fraction, digit_boundary_fraction, "
                "param_end_fraction, prev_gate_fraction, digit_strata), so GRPO meets the range ends and digit "
                "boundaries SFT trained on and does not unlearn them."})
    prompt_pool_unit_share: float = field(default=0.0, metadata={
        "help": "near_threshold source: share of prompts whose unit comes from the training pool (never F)."})
    select_round: bool = field(default=False, metadata={
        "help": "With rounds (sampler_fresh_pool, save_steps = sampler_refresh_steps): after training, score each "
                "round's checkpoint greedily on select_states' test split and ship the one with the fewest errors "
                "(the later on a tie) as the stage's model: early stopping on a validation split."})
    select_states: str = field(default="", metadata={
        "help": "select_round: a states dataset whose test split is the validation set; never eval_states (the "
                "judged held-out set)."})
    select_n: int = field(default=2000, metadata={"help": "select_round: validation states scored per round."})
    symbol_shuffle: bool = field(default=False, metadata={
        "help": "For a checkpoint trained with symbol_embeddings: shuffled: deal the letter vectors anew every step, "
                "as its SFT did, instead of training on the one deal it saved (needs steps_per_generation 1 and "
                "num_iterations 1, so a step's samples and its loss see the same deal)."})

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.extra_train_data:
            raise ValueError(f"grpo: extra_train_data={self.extra_train_data!r} joins SFT rows; GRPO's prompts come "
                             "from train_data (prompt_source); allowed: []")
        if self.pass_rate_filter and not (isinstance(self.pass_rate_samples, int) and self.pass_rate_samples >= 1):
            raise ValueError(f"grpo: pass_rate_samples={self.pass_rate_samples!r} selects no prompts; allowed: an "
                             "integer >= 1, or pass_rate_filter=false")
        for name in ("prompt_spec_fraction", "prompt_shift_fraction", "prompt_pool_unit_share"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"grpo: {name}={v!r}; allowed: a number in [0, 1]")
        if self.select_round:
            if not self.select_states:
                raise ValueError("grpo: select_round=true scores each round on a validation split; select_states="
                                 "'' names none; allowed: a states dataset with a test split (e.g. the grpo_states "
                                 "stage's, written with --n_test)")
            if Path(self.select_states).resolve() == Path(self.eval_states).resolve():
                raise ValueError(f"grpo: select_states={self.select_states!r} is eval_states, the judged held-out "
                                 "set; allowed: another states dataset (a validation split drawn apart)")
            if not (isinstance(self.select_n, int) and self.select_n >= 1):
                raise ValueError(f"grpo: select_n={self.select_n!r}; allowed: an integer >= 1")

STATE_DRAWS = ("end_fraction", "reading_end_fraction", "digit_boundary_fraction", "param_end_fraction",
               "prev_gate_fraction", "digit_strata")


def state_draws(train_data: str) -> dict[str, Any]:
    """The rare-case draws (STATE_DRAWS) of the states stage that wrote `train_data`, from its manifest."""
    from ..artifacts import read_manifest

    manifest = read_manifest(train_data)
    if manifest is None:
        raise FileNotFoundError(f"grpo: prompt_state_draws=true reads the states stage's manifest, and "
                                f"train_data={train_data!r} has none; allowed: a states stage's output, or false")
    cfg = manifest.get("config", {})
    return {k: cfg[k] for k in STATE_DRAWS if k in cfg}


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



def select_round(trainer: Any, tok: Any, script_args: GRPOScriptArguments, out: Path, table: Any,
                 symbols: dict[str, Any] | None) -> dict[str, Any]:
    """Early stopping by rounds (`select_round`): every round's checkpoint under `out` (each a round's end) scored
    greedily on `select_n` states of select_states' test split; the one with the fewest errors (the later on a tie)
    is loaded into the trainer's model and saved as the stage's model. A checkpoint of a `symbol_shuffle` run holds
    its step's letter deal: it is scored, and shipped, with the saved model's deal (letter i gets vector i). The
    per-state decisions go to `select_decisions.jsonl` (a `checkpoint` field a row). Returns the per-round errors
    and the choice (the manifest's `round_selection`)."""
    from tqdm.auto import tqdm

    from ..artifacts import write_jsonl_atomic
    from ..models import assign_symbol_rows, load_for_inference, symbol_vectors

    if not Path(script_args.select_states).exists():
        raise FileNotFoundError(f"grpo: select_states={script_args.select_states!r} does not exist; write it with "
                                "the states stage (its test split is the validation set)")
    rows = heldout_rows(script_args.select_states, script_args.select_n, table)
    if not rows:
        raise ValueError(f"grpo: select_states={script_args.select_states!r} has no test split rows; allowed: a "
                         "states dataset written with --n_test >= 1")
    cks = sorted(out.glob("checkpoint-*"), key=lambda p: int(p.name.split("-")[1]))
    policy = trainer.accelerator.unwrap_model(trainer.model)
    device = str(next(policy.parameters()).device)
    errors: dict[str, int] = {}
    saved: list[dict[str, Any]] = []
    best = None
    for ck in tqdm(cks, desc="grpo: rounds on the validation split"):
        model, _ = load_for_inference(str(ck), device, dtype=str(next(policy.parameters()).dtype).split(".")[-1])
        if symbols and script_args.symbol_shuffle:
            ids = symbols["token_ids"]
            assign_symbol_rows(model, ids, symbol_vectors(len(ids), model.get_input_embeddings().weight.shape[1],
                                                          symbols["std"], symbols["seed"]))
        res = evaluate_heldout(model, tok, rows, script_args.eval_batch_size, script_args.max_new_tokens,
                               script_args.prompt_style, table)
        errors[ck.name] = res["errors"]
        saved += [{**r, "checkpoint": ck.name, "completion": d.completion, "agent_action": d.action,
                   "tokens": d.tokens} for r, d in zip(rows, res["decisions"])]
        if best is None or res["errors"] <= errors[best[0]]:
            best = (ck.name, model)
        else:
            del model
    write_jsonl_atomic(out / "select_decisions.jsonl", saved)
    if best is None:
        raise FileNotFoundError(f"grpo: select_round=true found no checkpoint-* under {out}; allowed: save_strategy "
                                "steps with save_steps = sampler_refresh_steps and save_total_limit >= the rounds")
    name, model = best
    last = cks[-1].name
    if name != last:  # the last checkpoint is the trained model itself
        import torch

        with torch.no_grad():
            if (out / name / "adapter_config.json").is_file():  # LoRA: the round's adapter into the policy's
                from peft import set_peft_model_state_dict
                from safetensors.torch import load_file

                set_peft_model_state_dict(policy, load_file(str(out / name / "adapter_model.safetensors")))
            else:
                policy.load_state_dict(model.state_dict())
        trainer.save_model(str(out))
    print(f"grpo: validation errors per round ({len(rows)} states of {script_args.select_states}): "
          + " ".join(f"{k.split('-')[1]}:{v}" for k, v in errors.items()) + f"; shipping {name}"
          + ("" if name != last else " (the last round)"))
    return {"errors": errors, "n": len(rows), "selected": name, "last": last}


def build_grpo_prompts(script_args: GRPOScriptArguments, model: Any, tok: Any, seed: int,
                       rounds: int = 1) -> tuple[Any, dict]:
    """GRPO prompts from the training states (never the held-out split): `rounds` blocks of `prompt_pool` prompts
    (`sampler_fresh_pool`: round r trains on block r)."""
    from datasets import load_from_disk

    from ..agents import ActionAgent, TransformersBackend
    from ..heldout import heldout_columns, table_of
    from ..ruletable import default_table

    table = table_of(script_args)
    rng = np.random.default_rng(seed)
    if script_args.prompt_source == "near_threshold" and table is not default_table():
        from datasets import Dataset

        from ..ruletable.sample import sample_states
        from ..table_states import columns

        n = script_args.prompt_pool * rounds
        draws = state_draws(script_args.train_data) if script_args.prompt_state_draws else {}
        s = sample_states(table, n, rng_for(seed + 101, "train"), near_fraction=0.9, rule_fraction=0.05,
                          shift_fraction=script_args.prompt_shift_fraction, **draws)
        units = None
        if table.unit is not None:
            from ..states import draw_units

            units = draw_units(n, seed, [table.unit], script_args.prompt_pool_unit_share)
        pool = Dataset.from_dict(columns(table, s, units, script_args.prompt_style))
    elif script_args.prompt_source == "near_threshold":
        from datasets import Dataset

        from ..states import draw_units, mixed_states, states_to_columns

        n = script_args.prompt_pool * rounds
        arr = mixed_states(n, seed + 101, "train", script_args.prompt_spec_fraction, threshold_fraction=0.9,
                           shift_fraction=script_args.prompt_shift_fraction,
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
    if script_args.pass_rate_filter and len(pool):
        samples = script_args.pass_rate_samples
        rows = pool.select_columns([*heldout_columns(table)]).to_list()
        backend = TransformersBackend(model, tok, max_new_tokens=script_args.max_new_tokens,
                                      batch_size=script_args.eval_batch_size, do_sample=True,
                                      temperature=script_args.pass_rate_temperature)
        agent = ActionAgent(backend, table=table)
        t0 = time.perf_counter()
        was_training = model.training
        model.eval()
        rate = _sampled_hits(agent, rows, samples, seed) / samples
        if was_training:
            model.train()
        keep = np.flatnonzero(rate <= script_args.pass_rate_max)
        stats["unsure"] = int(len(keep))
        if len(keep) < script_args.min_prompts:
            rest = np.setdiff1d(np.arange(len(rows)), keep)
            keep = np.concatenate([keep, rng.permutation(rest)[: script_args.min_prompts - len(keep)]])
        stats.update(kept=int(len(keep)), mean_pass_rate=float(rate.mean()),
                     filter_seconds=round(time.perf_counter() - t0, 1))
        pool = pool.select(sorted(keep.tolist()))
        logger.info("grpo: pass-rate filter: %d of %d prompts unsure (mean sampled pass rate %.3f); training on %d",
                    stats["unsure"], len(rows), rate.mean(), len(keep))
    # the state beside the prompt: rewards that check the reasoning lines (rewards.reasoning_reward) read it
    keys = heldout_columns(table)
    cols = ["prompt", "expert_action", "rule", *(["unit"] if "unit" in keys else []),
            *(k for k in keys if k not in ("unit", "expert_action", "rule") and k in pool.column_names)]
    return pool.select_columns(cols), stats



def run_grpo(script_args: GRPOScriptArguments, training_args: Any, model_args: Any) -> Path:
    from ..artifacts import write_manifest
    from ..grpo import RuleGRPOConfig, RuleGRPOTrainer
    from ..models import load_model
    from ..rewards import get_reward_funcs

    if not isinstance(training_args, RuleGRPOConfig):
        raise TypeError(f"grpo: the training arguments are a {type(training_args).__name__}; allowed: "
                        "rulealign.grpo.RuleGRPOConfig (trl's GRPOConfig plus the stage's trainer fields)")
    if training_args.sampler_fresh_pool and script_args.pass_rate_filter:
        raise ValueError("sampler_fresh_pool=true draws each round's prompts from its own block of the pool; "
                         "pass_rate_filter=true would select across the blocks; allowed: pass_rate_filter=false "
                         "with it, or sampler_fresh_pool=false")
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
    table = table_of(script_args)
    reward_funcs = get_reward_funcs(script_args.reward_funcs, _table(script_args), table)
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
    rows = heldout_rows(script_args.eval_states, script_args.eval_n, table) if script_args.eval_n else []
    before = fam_before = None
    if rows and training_args.process_index == 0:  # the main process scores; the others only train
        # the SFT stage scored these very states with this very checkpoint: reuse its saved decisions
        reused = reuse_heldout(name, script_args, rows) if local else None
        if reused is not None:
            before, fam_before = reused
        else:
            before = evaluate_heldout(model, tok, rows, script_args.eval_batch_size, script_args.max_new_tokens,
                                      script_args.prompt_style, table)
            fam_before = evaluate_families(model, tok, script_args)
        print(f"grpo: held-out greedy accuracy before GRPO {before['accuracy']:.4f} on {before['n']} states"
              + (" (the input checkpoint's saved decisions)" if reused is not None else ""))
    rounds = training_args.rounds
    if script_args.select_round:
        ok = (rounds > 1 and training_args.save_strategy == "steps"
              and training_args.save_steps == training_args.sampler_refresh_steps
              and (training_args.save_total_limit is None or training_args.save_total_limit >= rounds))
        if not ok:
            raise ValueError(f"grpo: select_round=true picks among the rounds' checkpoints; rounds={rounds}, "
                             f"save_strategy={training_args.save_strategy!r}, save_steps={training_args.save_steps}, "
                             f"sampler_refresh_steps={training_args.sampler_refresh_steps}, save_total_limit="
                             f"{training_args.save_total_limit}; allowed: sampler_fresh_pool with >= 2 rounds, "
                             "save_strategy steps, save_steps = sampler_refresh_steps, save_total_limit >= rounds")
    train, prompt_stats = build_grpo_prompts(script_args, model, tok, training_args.seed, rounds)
    if rounds > 1:
        prompt_stats["rounds"] = rounds
    trainer = RuleGRPOTrainer(model=model, reward_funcs=reward_funcs, args=training_args, train_dataset=train,
                              processing_class=tok, callbacks=callbacks or None)
    _, train_seconds = train_resumable(trainer, tok, training_args, "grpo", key)
    extra: dict[str, Any] = {"train_seconds": round(train_seconds, 1), "global_step": trainer.state.global_step,
                             "prompts": prompt_stats, "log_history": trainer.state.log_history}
    if script_args.select_round and trainer.is_world_process_zero():
        extra["round_selection"] = select_round(trainer, tok, script_args, out, table, symbols)
    sampler = trainer.rollout_func
    if sampler is not None:  # how much of the training the lagged sampler wrote (the rest reused)
        extra["sampler"] = {"completions_written": sampler.generated, "completions_served": sampler.served}
        if training_args.sampler_ratio:  # rows whose sampler log-probs were computed (reuse: once a round)
            extra["sampler"]["logps_computed"] = sampler.logps_computed
    if rows and trainer.is_world_process_zero():
        res = evaluate_heldout(trainer.model, tok, rows, script_args.eval_batch_size, script_args.max_new_tokens,
                               script_args.prompt_style, table)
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
        copy_table(out, script_args.rules)
        if local:
            copy_spec_range(name, out)
            if symbols:
                (out / SYMBOL_FILE).write_text((Path(name) / SYMBOL_FILE).read_text())
        write_manifest(out, key, "grpo", extra)
    return out
