"""Stage 3 (SPEC §6.3): SFT warm-up of the action agent on teacher traces (trl SFTTrainer).

Loss is on the completion only (prompt-completion rows). After training, greedy accuracy on the
held-out test split of the states dataset (overall and per rule id) is written beside the
checkpoint as `heldout_eval.json`, with the per-state decisions in `heldout_decisions.jsonl`.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


@dataclass
class ActionScriptArguments:
    """Our fields for the SFT and GRPO recipes (trl's SFTConfig/GRPOConfig and ModelConfig carry the rest)."""

    train_data: str = field(default="data/traces", metadata={"help": "Training DatasetDict (its train split)."})
    eval_states: str = field(default="data/states", metadata={"help": "States DatasetDict; its test split is "
                                                                      "the held-out set for greedy accuracy."})
    eval_n: int = field(default=2000, metadata={"help": "Held-out states to score after training (0: skip)."})
    eval_batch_size: int = field(default=256, metadata={"help": "Batch size of the greedy held-out evaluation."})
    max_new_tokens: int = field(default=160, metadata={"help": "Generation budget of the held-out evaluation."})
    build_tiny_model: bool = field(default=False, metadata={"help": "Create a tiny model at model_name_or_path "
                                                                     "when it does not exist (CPU recipe)."})
    tiny_hidden_size: int = field(default=128, metadata={"help": "Tiny model width (build_tiny_model)."})
    tiny_layers: int = field(default=4, metadata={"help": "Tiny model depth (build_tiny_model)."})
    curve_every: int = field(default=0, metadata={"help": "Every N steps, score curve_n held-out states and "
                                                           "log accuracy against wall time (0: off)."})
    curve_n: int = field(default=300, metadata={"help": "Held-out states per learning-curve point."})
    max_train_rows: int | None = field(default=None, metadata={"help": "Use at most this many training rows."})


def heldout_rows(path: str, n: int) -> list[dict[str, Any]]:
    from datasets import load_from_disk

    test = load_from_disk(path)["test"]
    cols = ["T", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev", "action", "rule", "unit"]
    return test.select(range(min(n, len(test)))).select_columns(cols).to_list()


def evaluate_heldout(model: Any, tok: Any, rows: list[dict[str, Any]], batch_size: int = 256,
                     max_new_tokens: int = 160, prompt_style: str = "compact") -> dict[str, Any]:
    from ..agents import ActionAgent, TransformersBackend, greedy_accuracy

    was_training = model.training
    model.eval()
    agent = ActionAgent(TransformersBackend(model, tok, max_new_tokens=max_new_tokens, batch_size=batch_size),
                        prompt_style)
    res = greedy_accuracy(agent, rows)
    if was_training:
        model.train()
    return res


def write_heldout(out_dir: str | Path, res: dict[str, Any], rows: list[dict[str, Any]], extra: dict,
                  name: str = "heldout") -> None:
    from ..artifacts import write_json_atomic

    out_dir = Path(out_dir)
    summary = {k: v for k, v in res.items() if k != "decisions"} | extra
    with open(out_dir / f"{name}_decisions.jsonl", "w") as f:
        for r, d in zip(rows, res["decisions"]):
            f.write(json.dumps({**r, "completion": d.completion, "predicted": d.action, "tokens": d.tokens}) + "\n")
    if name == "heldout":
        write_json_atomic(out_dir / "heldout_eval.json", summary)


def learning_curve_callback(tok: Any, rows: list[dict[str, Any]], every: int, out_file: Path, batch_size: int,
                            max_new_tokens: int):
    from transformers import TrainerCallback

    class LearningCurve(TrainerCallback):
        """Held-out greedy accuracy against wall time (training time only; evaluation time excluded)."""

        def __init__(self) -> None:
            self.t0 = None
            self.eval_time = 0.0

        def on_train_begin(self, args, state, control, **kw):
            self.t0 = time.perf_counter()

        def on_step_end(self, args, state, control, model=None, **kw):
            if state.global_step % every or not state.is_world_process_zero:
                return
            t = time.perf_counter()
            train_seconds = t - self.t0 - self.eval_time
            res = evaluate_heldout(model, tok, rows, batch_size, max_new_tokens)
            self.eval_time += time.perf_counter() - t
            rec = {"step": state.global_step, "train_seconds": round(train_seconds, 2),
                   "accuracy": res["accuracy"], "format_rate": res["format_rate"]}
            with open(out_file, "a") as f:
                f.write(json.dumps(rec) + "\n")
            logger.info("learning curve: %s", rec)

    return LearningCurve()


def last_checkpoint(output_dir: str) -> str | None:
    from transformers.trainer_utils import get_last_checkpoint

    return get_last_checkpoint(output_dir) if Path(output_dir).is_dir() else None


def train_resumable(trainer: Any, tok: Any, training_args: Any, stage: str) -> tuple[Any, float]:
    """Train from the last checkpoint in output_dir (if any), save model + tokenizer there.
    Returns trl's TrainOutput and the training wall time in seconds."""
    out = str(training_args.output_dir)
    resume = last_checkpoint(out) if training_args.resume_from_checkpoint is None else \
        training_args.resume_from_checkpoint
    if resume:
        logger.info("%s: resuming from %s", stage, resume)
    t0 = time.perf_counter()
    result = trainer.train(resume_from_checkpoint=resume)
    seconds = time.perf_counter() - t0
    trainer.save_model(out)
    tok.save_pretrained(out)
    return result, seconds


def ensure_tiny_model(script_args: ActionScriptArguments, model_args: Any) -> None:
    if script_args.build_tiny_model and not Path(model_args.model_name_or_path).exists():
        from ..models import TinyModelConfig, build_tiny_model

        build_tiny_model(TinyModelConfig(out=model_args.model_name_or_path, hidden_size=script_args.tiny_hidden_size,
                                         num_hidden_layers=script_args.tiny_layers))


def run_sft(script_args: ActionScriptArguments, training_args: Any, model_args: Any) -> Path:
    from datasets import load_from_disk
    from trl import SFTTrainer

    from ..artifacts import config_hash, is_fresh, write_manifest
    from ..models import load_model

    out = Path(training_args.output_dir)
    key = {"script": script_args, "model": model_args, "train": _train_key(training_args)}
    if is_fresh(out, key):
        logger.info("sft: %s is up to date, skipping", out)
        return out
    ensure_tiny_model(script_args, model_args)
    data_path = Path(script_args.train_data)
    if not data_path.exists():
        raise FileNotFoundError(f"sft: train_data={str(data_path)!r} does not exist; run `rulealign traces` first")
    train = load_from_disk(str(data_path))["train"]
    if script_args.max_train_rows:
        train = train.select(range(min(script_args.max_train_rows, len(train))))
    train = train.select_columns(["prompt", "completion"])
    model, tok = load_model(model_args)
    rows = heldout_rows(script_args.eval_states, script_args.eval_n) if script_args.eval_n else []
    callbacks = []
    if script_args.curve_every and rows:
        out.mkdir(parents=True, exist_ok=True)
        curve = out / "learning_curve.jsonl"
        if not last_checkpoint(str(out)):
            curve.unlink(missing_ok=True)
        callbacks.append(learning_curve_callback(tok, rows[: script_args.curve_n], script_args.curve_every, curve,
                                                 script_args.eval_batch_size, script_args.max_new_tokens))
    trainer = SFTTrainer(model=model, args=training_args, train_dataset=train, processing_class=tok,
                         callbacks=callbacks)
    result, train_seconds = train_resumable(trainer, tok, training_args, "sft")
    extra: dict[str, Any] = {"train_seconds": round(train_seconds, 1), "train_loss": result.training_loss,
                             "train_rows": len(train), "global_step": trainer.state.global_step,
                             "log_history": trainer.state.log_history}
    if rows and trainer.is_world_process_zero():
        res = evaluate_heldout(trainer.model, tok, rows, script_args.eval_batch_size, script_args.max_new_tokens)
        write_heldout(out, res, rows, {"stage": "sft", "checkpoint": str(out)})
        extra["heldout_accuracy"] = res["accuracy"]
        print(f"sft: held-out greedy accuracy {res['accuracy']:.4f} on {res['n']} states "
              f"(format {res['format_rate']:.4f}); per rule: "
              + ", ".join(f"{k} {v:.3f}" for k, v in res["per_rule"].items()))
    if trainer.is_world_process_zero():
        write_manifest(out, key, "sft", extra)
        logger.info("sft: done in %.0f s (config %s)", train_seconds, config_hash(key))
    return out


def _train_key(training_args: Any) -> dict[str, Any]:
    """The training arguments that change the result (not logging, paths of resumption, or reporting)."""
    keep = ("learning_rate", "num_train_epochs", "max_steps", "per_device_train_batch_size",
            "gradient_accumulation_steps", "lr_scheduler_type", "warmup_steps", "warmup_ratio", "weight_decay",
            "seed", "max_length", "bf16", "beta", "num_generations", "temperature", "max_completion_length",
            "loss_type", "epsilon", "scale_rewards", "reward_weights")
    return {k: getattr(training_args, k, None) for k in keep}
