"""Stage 3 (docs/method.md §6.3): SFT warm-up of the action agent on teacher traces (trl SFTTrainer).

Loss is on the completion only (prompt-completion rows). After training, greedy accuracy on the
held-out test split of the states dataset (overall and per rule id) is written beside the
checkpoint as `heldout_eval.json`, with the per-state decisions in `heldout_decisions.jsonl`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..heldout import (
    evaluate_families,
    evaluate_heldout,
    format_families,
    heldout_rows,
    learning_curve_callback,
    table_of,
    write_heldout,
)
from ..ruletable import copy_table
from ..sft_trainer import sft_trainer
from ..spec import copy_spec_range
from ..training import ensure_tiny_model, release_model, resume_checkpoint, train_resumable, trainer_stage_start

logger = logging.getLogger(__name__)


@dataclass
class ActionScriptArguments:
    """Our fields for the SFT and GRPO recipes (trl's SFTConfig/GRPOConfig and ModelConfig carry the rest)."""

    rules: str = field(default="thermal", metadata={
        "help": "The rule table the agent follows (a file or a shipped name): prompts, answers, held-out families."})
    train_data: str = field(default="runs/traces", metadata={"help": "Training DatasetDict (its train split)."})
    extra_train_data: list[str] = field(default_factory=list, metadata={
        "help": "SFT: more DatasetDicts whose train split (prompt, completion) joins train_data's, e.g. a visits "
                "stage's verified answers on the closed loop's states (rulealign.stages.visits)."})
    eval_states: str = field(default="runs/states", metadata={"help": "States DatasetDict; its test split is "
                                                                      "the held-out set for greedy accuracy."})
    eval_n: int = field(default=2000, metadata={"help": "Held-out states to score after training (0: skip)."})
    eval_batch_size: int = field(default=256, metadata={"help": "Batch size of the greedy held-out evaluation."})
    max_new_tokens: int = field(default=160, metadata={"help": "Generation budget of the held-out evaluation."})
    build_tiny_model: bool = field(default=False, metadata={
        "help": "Create a tiny model at model_name_or_path when it does not exist, and rebuild one built with other "
                "tiny_* sizes (CPU recipe); a folder that is not a tiny-model artifact is used as it is."})
    tiny_seed: int = field(default=0, metadata={"help": "Init and tokenizer-corpus seed of the tiny model."})
    tiny_hidden_size: int = field(default=128, metadata={"help": "Tiny model width (build_tiny_model)."})
    tiny_layers: int = field(default=4, metadata={"help": "Tiny model depth (build_tiny_model)."})
    tiny_intermediate_size: int = field(default=512, metadata={"help": "Tiny model MLP width (build_tiny_model)."})
    tiny_tokenizer: str = field(default="task", metadata={
        "help": "Tokenizer of the built tiny model: 'task' (trained on the task's text) or 'qwen2.5' (the real one, "
                "offline; needs the qwen extra)."})
    curve_every: int = field(default=0, metadata={"help": "Every N steps, score curve_n held-out states and "
                                                           "log accuracy against wall time (0: off)."})
    curve_n: int = field(default=300, metadata={"help": "Held-out states per learning-curve point."})
    max_train_rows: int | None = field(default=None, metadata={"help": "Use at most this many training rows."})
    prompt_style: str = field(default="compact", metadata={
        "help": "Prompt style of the held-out evaluation and of fresh GRPO prompts (the recipe's one style): "
                "compact | full."})
    eval_families: list[str] = field(default_factory=list, metadata={
        "help": "Generalization families (rulealign.states.FAMILIES) scored after training, per family; [] skips."})
    eval_family_n: int = field(default=500, metadata={"help": "Held-out states per generalization family."})
    symbol_embeddings: str = field(default="learned", metadata={
        "help": "'learned' (ordinary embeddings) or 'shuffled' (tiny models: the 52 letter tokens of unit symbols "
                "share a fixed set of random vectors, dealt anew every step, so the model copies whatever symbol it "
                "is shown and an unseen one (F) is copied like a seen one; later stages keep those rows frozen)."})
    symbol_embedding_std: float = field(default=0.1, metadata={"help": "Std of the random letter embeddings."})
    copy_warmup_steps: int = field(default=0, metadata={
        "help": "Steps of unit-copy drills (short synthetic rows, rulealign.teachers.unit_copy_drills) before SFT on "
                "the traces, so the copy of unseen unit symbols is learned first (0: none)."})
    copy_warmup_rows: int = field(default=20000, metadata={"help": "Drill rows for the copy warm-up."})
    copy_warmup_rule_share: float = field(default=0.0, metadata={
        "help": "Share of drill rows that copy the unit from the prompt's `unit=` field into the answer after a rule "
                "line (the rest repeat the previous action, copying the unit from just before)."})
    copy_warmup_batch_size: int | None = field(default=None, metadata={
        "help": "Drill rows per step, in one batch (default: the traces' rows per step, per_device_train_batch_size x "
                "gradient_accumulation_steps). The drills are never packed, whatever "
                "`packing` says for the traces, so with packing set this to the traces a packed batch carries."})

    def __post_init__(self) -> None:
        if not 0.0 <= self.copy_warmup_rule_share <= 1.0:
            raise ValueError(f"copy_warmup_rule_share={self.copy_warmup_rule_share}; allowed: 0 <= share <= 1")
        if self.copy_warmup_batch_size is not None and self.copy_warmup_batch_size < 1:
            raise ValueError(f"copy_warmup_batch_size={self.copy_warmup_batch_size}; allowed: an integer >= 1 or None")
        if self.symbol_embeddings not in ("learned", "shuffled"):
            raise ValueError(f"symbol_embeddings={self.symbol_embeddings!r}; allowed: ['learned', 'shuffled']")
        from ..heldout import table_of
        from ..ruletable import default_table

        table = table_of(self)
        if table is default_table():
            from ..states import FAMILIES
        else:
            from ..table_states import families

            FAMILIES = families(table)
            if self.copy_warmup_steps:
                raise ValueError(f"copy_warmup_steps={self.copy_warmup_steps}: the unit-copy drills are written for "
                                 f"the default table's layout; rule table {table.name} allowed: 0")
        bad = [f for f in self.eval_families if f not in FAMILIES]
        if bad:
            raise ValueError(f"eval_families entry {bad[0]!r}; allowed: {list(FAMILIES)}")


def copy_warmup(model: Any, tok: Any, script_args: ActionScriptArguments, training_args: Any, out: Path,
                callbacks: list[Any]) -> None:
    """The unit-copy drills: a short SFT on synthetic rows before the traces (see ActionScriptArguments)."""
    import dataclasses

    from datasets import Dataset

    from ..teachers import unit_copy_drills

    drills = Dataset.from_list(unit_copy_drills(script_args.copy_warmup_rows, training_args.seed,
                                                rule_share=script_args.copy_warmup_rule_share))
    steps = script_args.copy_warmup_steps
    args = dataclasses.replace(training_args, output_dir=str(out / "copy_warmup"), max_steps=steps,
                               warmup_steps=min(50, steps // 10), save_strategy="no", lr_scheduler_type="cosine",
                               max_length=64, packing=False, padding_free=False,
                               # one batch a step: drills are short rows of near-equal length, so micro-batches
                               # (the traces' batch_rebalance) would save no padding and only add forwards
                               gradient_accumulation_steps=1, train_sampling_strategy="random",
                               per_device_train_batch_size=script_args.copy_warmup_batch_size
                               or training_args.per_device_train_batch_size * training_args.gradient_accumulation_steps)
    logger.info("sft: %d steps of unit-copy drills first", script_args.copy_warmup_steps)
    sft_trainer(model=model, args=args, train_dataset=drills, processing_class=tok, callbacks=callbacks).train()
    release_model(model)


def with_extra_rows(train: Any, paths: list[str], seed: int) -> Any:
    """`train` (prompt, completion) with the train splits of `paths` joined and the whole shuffled (seeded), so the
    extra rows are spread over the steps like the others."""
    from datasets import concatenate_datasets, load_from_disk

    parts = [train]
    for p in paths:
        if not Path(p).exists():
            raise FileNotFoundError(f"sft: extra_train_data entry {p!r} does not exist; run the stage that writes it "
                                    "first (e.g. `rulealign visits`)")
        parts.append(load_from_disk(p, keep_in_memory=True)["train"].select_columns(["prompt", "completion"]))
    return concatenate_datasets(parts).shuffle(seed=seed)


def run_sft(script_args: ActionScriptArguments, training_args: Any, model_args: Any) -> Path:
    from datasets import load_from_disk

    from ..artifacts import config_hash, write_manifest
    from ..models import load_model

    # the model is an input like the data: built first (a tiny model), then known by its content, so an SFT stage
    # that starts from another stage's checkpoint (the paper recipe's refresh) reruns when that checkpoint changes
    _ = training_args.device  # the trainer's process state first (use_cpu included), as trainer_stage_start does
    ensure_tiny_model(script_args, model_args)
    out, key, fresh = trainer_stage_start("sft", script_args, training_args, model_args,
                                          (script_args.train_data, script_args.eval_states,
                                           model_args.model_name_or_path, *script_args.extra_train_data))
    if fresh:
        return out
    data_path = Path(script_args.train_data)
    if not data_path.exists():
        raise FileNotFoundError(f"sft: train_data={str(data_path)!r} does not exist; run `rulealign traces` first")
    train = load_from_disk(str(data_path), keep_in_memory=True)["train"]  # trainer caches stay out of artifacts
    if script_args.max_train_rows:
        train = train.select(range(min(script_args.max_train_rows, len(train))))
    train = train.select_columns(["prompt", "completion"])
    if script_args.extra_train_data:
        train = with_extra_rows(train, script_args.extra_train_data, training_args.seed)
    model, tok = load_model(model_args)
    table = table_of(script_args)
    rows = heldout_rows(script_args.eval_states, script_args.eval_n, table) if script_args.eval_n else []
    resume = resume_checkpoint(str(out), key, training_args.resume_from_checkpoint)
    resuming = resume is not None
    callbacks = []
    if script_args.symbol_embeddings == "shuffled":
        from ..models import symbol_embedding_callback

        callbacks.append(symbol_embedding_callback(tok, script_args.symbol_embedding_std, training_args.seed))
    if script_args.curve_every and rows:
        out.mkdir(parents=True, exist_ok=True)
        curve = out / "learning_curve.jsonl"
        if not resuming and training_args.process_index == 0:
            curve.unlink(missing_ok=True)
        callbacks.append(learning_curve_callback(tok, rows[: script_args.curve_n], script_args.curve_every, curve,
                                                 script_args.eval_batch_size, script_args.max_new_tokens,
                                                 script_args.prompt_style, table))
    if script_args.copy_warmup_steps and not resuming:
        copy_warmup(model, tok, script_args, training_args, out, callbacks[:1] if script_args.symbol_embeddings ==
                    "shuffled" else [])
    trainer = sft_trainer(model=model, args=training_args, train_dataset=train, processing_class=tok,
                         callbacks=callbacks)
    result, train_seconds = train_resumable(trainer, tok, training_args, "sft", key, resume=resume)
    extra: dict[str, Any] = {"train_seconds": round(train_seconds, 1), "train_loss": result.training_loss,
                             "train_rows": len(train), "global_step": trainer.state.global_step,
                             "log_history": trainer.state.log_history}
    if trainer.is_world_process_zero():
        copy_spec_range(script_args.train_data, out)
        copy_table(out, script_args.rules)
        if script_args.symbol_embeddings == "shuffled":
            from ..models import write_symbol_marker

            write_symbol_marker(out, tok, script_args.symbol_embedding_std, training_args.seed)
    if rows and trainer.is_world_process_zero():
        res = evaluate_heldout(trainer.model, tok, rows, script_args.eval_batch_size, script_args.max_new_tokens,
                               script_args.prompt_style, table)
        fam = evaluate_families(trainer.model, tok, script_args, out)
        write_heldout(out, res, rows, {"stage": "sft", "checkpoint": str(out), "per_family": fam})
        extra["heldout_accuracy"] = res["accuracy"]
        if fam:
            print("sft: held-out accuracy per family: " + format_families(fam))
        print(f"sft: held-out greedy accuracy {res['accuracy']:.4f} on {res['n']} states "
              f"(format {res['format_rate']:.4f}); per rule: "
              + ", ".join(f"{k} {v:.3f}" for k, v in res["per_rule"].items()))
    if trainer.is_world_process_zero():
        write_manifest(out, key, "sft", extra)
        logger.info("sft: done in %.0f s (config %s)", train_seconds, config_hash(key))
    return out
