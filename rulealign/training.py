"""Helpers every trainer stage shares: resumable training, the stage key, and greedy held-out evaluation.

The SFT, GRPO and reprompt stages (and the learning curve) use these; they live here so that no
stage imports another (open-r1 keeps the same plumbing in `utils/`).
"""

from __future__ import annotations

import functools
import json
import logging
import time
from pathlib import Path
from typing import Any

from .states import PROMPT_KEYS

logger = logging.getLogger(__name__)
HELDOUT_COLUMNS = (*PROMPT_KEYS, "expert_action", "rule")


def heldout_rows(path: str, n: int) -> list[dict[str, Any]]:
    from datasets import load_from_disk

    test = load_from_disk(path, keep_in_memory=True)["test"]
    return test.select(range(min(n, len(test)))).select_columns(list(HELDOUT_COLUMNS)).to_list()


def evaluate_heldout(model: Any, tok: Any, rows: list[dict[str, Any]], batch_size: int = 256,
                     max_new_tokens: int = 160, prompt_style: str = "compact") -> dict[str, Any]:
    from .agents import ActionAgent, TransformersBackend, greedy_accuracy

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
    from .artifacts import write_json_atomic, write_jsonl_atomic

    out_dir = Path(out_dir)
    summary = {k: v for k, v in res.items() if k != "decisions"} | extra
    write_jsonl_atomic(out_dir / f"{name}_decisions.jsonl",
                       ({**r, "completion": d.completion, "agent_action": d.action, "tokens": d.tokens}
                        for r, d in zip(rows, res["decisions"])))
    if name == "heldout":
        write_json_atomic(out_dir / "heldout_eval.json", summary)


def learning_curve_callback(tok: Any, rows: list[dict[str, Any]], every: int, out_file: Path, batch_size: int,
                            max_new_tokens: int, prompt_style: str = "compact"):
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
            res = evaluate_heldout(model, tok, rows, batch_size, max_new_tokens, prompt_style)
            self.eval_time += time.perf_counter() - t
            rec = {"step": state.global_step, "train_seconds": round(train_seconds, 2),
                   "accuracy": res["accuracy"], "format_rate": res["format_rate"]}
            with open(out_file, "a") as f:
                f.write(json.dumps(rec) + "\n")
            logger.info("learning curve: %s", rec)

    return LearningCurve()


def checkpoint_problem(folder: Path) -> str | None:
    """Why a trainer checkpoint folder cannot be resumed from (None: it is complete)."""
    for name in ("config.json", "trainer_state.json"):
        p = folder / name
        if (folder / "adapter_config.json").is_file() and name == "config.json":
            p = folder / "adapter_config.json"
        try:
            json.loads(p.read_text())
        except (OSError, ValueError):
            return f"{p.name} missing or unreadable"
    weights = [p for p in folder.glob("*.safetensors")]
    if not weights:
        return "no *.safetensors weights"
    try:
        from safetensors import safe_open

        for w in weights:
            with safe_open(str(w), framework="pt") as f:
                for k in f.keys():
                    f.get_slice(k)  # the header and every tensor's byte range must lie inside the file
            declared = _safetensors_end(w)
            if declared is not None and w.stat().st_size < declared:
                return f"{w.name} truncated"
    except Exception as e:  # noqa: BLE001  (any failure to read the weights means: incomplete)
        return f"{weights[0].name} unreadable ({type(e).__name__})"
    return None


def _safetensors_end(path: Path) -> int | None:
    import struct

    with open(path, "rb") as f:
        head = f.read(8)
        if len(head) < 8:
            return None
        n = struct.unpack("<Q", head)[0]
        meta = json.loads(f.read(n))
    ends = [v["data_offsets"][1] for k, v in meta.items() if k != "__metadata__"]
    return 8 + n + (max(ends) if ends else 0)


def last_checkpoint(output_dir: str) -> str | None:
    """The newest *complete* checkpoint-N folder (a kill during a save leaves an incomplete one: skipped)."""
    out = Path(output_dir)
    if not out.is_dir():
        return None
    cands = sorted((p for p in out.glob("checkpoint-*") if p.is_dir() and p.name.split("-")[-1].isdigit()),
                   key=lambda p: int(p.name.split("-")[-1]), reverse=True)
    for c in cands:
        why = checkpoint_problem(c)
        if why is None:
            return str(c)
        moved = c.with_name(f"incomplete-{c.name}-{int(time.time())}")
        c.rename(moved)  # kept for inspection, out of the trainer's way (it would save into it again)
        logger.warning("resume: %s is incomplete (%s), moved to %s; resuming from an earlier one", c, why, moved.name)
    return None


RUN_KEY = "run_key.json"


def set_aside_stale_checkpoints(out: Path, key: Any) -> list[Path]:
    """Checkpoints in `out` left by a run with another stage key are moved aside (`stale-checkpoint-N-<time>`), so
    a changed config never resumes from them; the current key is recorded for the next resume."""
    from .artifacts import config_hash, write_json_atomic

    out.mkdir(parents=True, exist_ok=True)
    if isinstance(key, dict) and isinstance(key.get("train"), dict):  # training longer is a resume, not a new run
        key = {**key, "train": {k: v for k, v in key["train"].items() if k not in ("max_steps", "num_train_epochs")}}
    h = config_hash(key)
    f = out / RUN_KEY
    old = json.loads(f.read_text()).get("config_hash") if f.is_file() else None
    moved = []
    if old != h:
        for c in sorted(out.glob("checkpoint-*")):
            dst = c.with_name(f"stale-{c.name}-{int(time.time())}")
            c.rename(dst)
            moved.append(dst)
        if moved:
            logger.warning("%s: %d checkpoint(s) of a run with another config moved aside (%s); training starts "
                           "fresh", out, len(moved), ", ".join(p.name for p in moved))
    write_json_atomic(f, {"config_hash": h})
    return moved


_FIND = object()


def train_resumable(trainer: Any, tok: Any, training_args: Any, stage: str, key: Any = None,
                    resume: Any = _FIND) -> tuple[Any, float]:
    """Train from the last complete checkpoint in output_dir made with the same stage key (if any), save model +
    tokenizer there. Returns trl's TrainOutput and the training wall time in seconds. `resume`: the checkpoint
    `resume_checkpoint` already chose for this run (None: start fresh); by default it is looked up here."""
    out = str(training_args.output_dir)
    if resume is _FIND:
        resume = resume_checkpoint(out, key, training_args.resume_from_checkpoint)
    before = 0.0
    if resume:
        logger.info("%s: resuming from %s", stage, resume)
        before = checkpoint_seconds(resume)
        if before is None:
            logger.warning("%s: %s does not record the seconds its steps took (made before checkpoints did): the "
                           "stage's train_seconds counts this run's steps only", stage, resume)
            before = 0.0
    trainer.add_callback(train_clock(before))
    t0 = time.perf_counter()
    result = trainer.train(resume_from_checkpoint=resume)
    seconds = before + time.perf_counter() - t0
    trainer.save_model(out)  # the main process writes (trainer.save_model knows the ranks)
    if trainer.is_world_process_zero():
        tok.save_pretrained(out)
    return result, seconds


SECONDS_FILE = "train_seconds.json"


def checkpoint_seconds(folder: str | Path) -> float | None:
    """The training seconds a checkpoint's steps took, all runs that made them together (None: not recorded)."""
    try:
        return float(json.loads((Path(folder) / SECONDS_FILE).read_text())["train_seconds"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def train_clock(before: float = 0.0) -> Any:
    """A trainer callback that writes into every checkpoint the training seconds its steps took (those of the run
    it resumed from included), so a resumed stage reports the time of all its steps, not of its last run's only
    (the budget benchmark turns a stage's seconds per step into another arm's "same minutes")."""
    from transformers import TrainerCallback

    class TrainClock(TrainerCallback):
        def __init__(self) -> None:
            self.t0 = time.perf_counter()

        def on_train_begin(self, args, state, control, **kwargs):
            self.t0 = time.perf_counter()

        def on_save(self, args, state, control, **kwargs):
            folder = Path(args.output_dir) / f"checkpoint-{state.global_step}"
            if state.is_world_process_zero and folder.is_dir():
                from .artifacts import write_json_atomic

                write_json_atomic(folder / SECONDS_FILE, {"train_seconds": before + time.perf_counter() - self.t0,
                                                          "global_step": state.global_step})

    return TrainClock()


def resume_checkpoint(out: str, key: Any = None, explicit: str | None = None) -> str | None:
    """The checkpoint a (possibly multi-process) run resumes from. The main process sets stale checkpoints aside and
    moves incomplete ones away first; the other ranks look after it has, so every rank sees the same folder."""
    from accelerate import PartialState

    state = PartialState()
    with state.main_process_first():
        if key is not None and state.is_main_process:
            set_aside_stale_checkpoints(Path(out), key)
        return last_checkpoint(out) if explicit is None else explicit


def ensure_tiny_model(script_args: Any, model_args: Any) -> None:
    """Build the tiny model at model_name_or_path when the recipe asks for it: when the path is absent, or holds a
    tiny model built with other sizes (rebuilt, so a changed `tiny_*` field never trains the old architecture). A
    folder that is not a tiny-model artifact (a user's model) is used as it is."""
    from accelerate import PartialState

    from .artifacts import read_manifest

    with PartialState().main_process_first():  # one process builds it, the others load what it wrote
        if not script_args.build_tiny_model:
            return
        path = Path(model_args.model_name_or_path)
        if path.exists() and (read_manifest(path) or {}).get("stage") != "tiny-model":
            return  # a user's model folder: used as it is
        from .models import TinyModelConfig, build_tiny_model

        build_tiny_model(TinyModelConfig(out=model_args.model_name_or_path, hidden_size=script_args.tiny_hidden_size,
                                         num_hidden_layers=script_args.tiny_layers,
                                         intermediate_size=script_args.tiny_intermediate_size,
                                         tokenizer=script_args.tiny_tokenizer))


def train_key(training_args: Any) -> dict[str, Any]:
    """The training arguments that change the result (not logging, paths of resumption, or reporting)."""
    keep = ("learning_rate", "num_train_epochs", "max_steps", "per_device_train_batch_size",
            "gradient_accumulation_steps", "lr_scheduler_type", "warmup_steps", "warmup_ratio", "weight_decay",
            "seed", "max_length", "bf16", "beta", "num_generations", "temperature", "max_completion_length",
            "loss_type", "epsilon", "scale_rewards", "reward_weights", "train_sampling_strategy", "packing",
            "packing_strategy", "padding_free")
    return {k: getattr(training_args, k, None) for k in keep}


def stage_key(script_args: Any, training_args: Any, model_args: Any, inputs: tuple[str, ...] = ()) -> dict[str, Any]:
    """What makes a trainer stage's result: its script arguments, the model, the training arguments that matter,
    and the identity of its input artifacts (so a rebuilt input makes the stage stale)."""
    from .artifacts import input_identity

    return {"script": script_args, "model": model_args, "train": train_key(training_args),
            "inputs": input_identity(*inputs)}


def trainer_stage_start(stage: str, script_args: Any, training_args: Any, model_args: Any,
                        inputs: tuple[str, ...] = ()) -> tuple[Path, dict[str, Any], bool]:
    """The prologue of every trainer stage: (output folder, stage key, fresh?). A fresh stage is logged and skipped."""
    from .artifacts import is_fresh

    out = Path(training_args.output_dir)
    # set up the (possibly distributed) process state first, the trainer's way (use_cpu included), so the helpers
    # that ask accelerate's PartialState which rank they are see the same state the trainer will
    _ = training_args.device
    steps, epochs = getattr(training_args, "max_steps", -1), getattr(training_args, "num_train_epochs", 1)
    if steps == 0 or (steps < 0 and not epochs > 0):
        raise ValueError(f"{stage}: max_steps={steps}, num_train_epochs={epochs}; allowed: max_steps >= 1, or "
                         "max_steps -1 with num_train_epochs > 0")
    if not getattr(training_args, "learning_rate", 1.0) > 0:
        raise ValueError(f"{stage}: learning_rate={training_args.learning_rate}; allowed: a number > 0")
    key = stage_key(script_args, training_args, model_args, inputs)
    fresh = is_fresh(out, key)
    if fresh:
        logger.info("%s: %s is up to date, skipping", stage, out)
    else:
        compile_or_eager(stage, training_args)
    return out, key, fresh


def cpu_compiler() -> str | None:
    """The C++ compiler torch.compile's CPU backend (inductor) builds its kernels with, or None."""
    import os
    import shutil

    found = (shutil.which(name) for name in (os.environ.get("CXX"), "g++", "c++", "clang++") if name)
    return next((path for path in found if path), None)


def compile_or_eager(stage: str, training_args: Any) -> None:
    """`torch_compile: true` on a CPU without a C++ compiler would fail at the first step: train eagerly instead,
    with a warning (the same updates, slower: on the 2-core CPU the demo's trace steps ran about 1.3x faster
    compiled; docs/method.md §8 says why the recipes still train eagerly)."""
    if not getattr(training_args, "torch_compile", False) or training_args.device.type != "cpu" or cpu_compiler():
        return
    logger.warning("%s: torch_compile=True needs a C++ compiler on CPU (g++, c++ or clang++; or set CXX) and none "
                   "was found: training eagerly (slower, same updates)", stage)
    # the trainer hands torch_compile_backend to accelerate whatever torch_compile says: clear both
    training_args.torch_compile = False
    training_args.torch_compile_backend = training_args.torch_compile_mode = None


def release_model(model: Any) -> None:
    """Let a later trainer prepare `model` again (the SFT stage trains the drills, then the traces). accelerate marks
    what it prepared with `_is_accelerate_prepared`, and torch.compile's wrapper passes attribute writes on to the
    module it wraps: so after a compiled trainer the bare model counted as prepared, the next trainer skipped
    `torch.compile`, and the traces trained at eager speed (docs/method.md §8)."""
    if "_is_accelerate_prepared" in vars(model):
        del model._is_accelerate_prepared


def family_rows(name: str, n: int, seed: int = 7) -> list[dict[str, Any]]:
    """Held-out rows of a generalization family (published in data/generalization when it is there)."""
    from .data import FAMILY_SEED, eval_set_path, load_eval_set
    from .states import family_states, rows_from_columns

    p = eval_set_path(f"generalization/{name}")
    if p.is_file() and seed == FAMILY_SEED:
        return load_eval_set(str(p))[:n]
    return rows_from_columns(family_states(name, n, seed), (*HELDOUT_COLUMNS, "T_set", "T_out"))


FAMILY_DECISIONS = "family_decisions.jsonl"


def same_states(saved: list[dict[str, Any]], rows: list[dict[str, Any]]) -> bool:
    """Saved decision records are of exactly these labelled states, in this order (what a reuse requires)."""
    return len(saved) == len(rows) and all(all(r[k] == s[k] for k in HELDOUT_COLUMNS) for r, s in zip(saved, rows))


def evaluate_families(model: Any, tok: Any, script_args: Any, out_dir: str | Path | None = None,
                      ) -> dict[str, dict[str, Any]]:
    """Greedy accuracy and format rate per generalization family (script_args.eval_families). With `out_dir`, the
    per-state decisions go to its family_decisions.jsonl (the eval stage's generalization protocol reuses them)."""
    out, saved = {}, []
    for name in getattr(script_args, "eval_families", []) or []:
        rows = family_rows(name, script_args.eval_family_n)
        res = evaluate_heldout(model, tok, rows, script_args.eval_batch_size, script_args.max_new_tokens,
                               getattr(script_args, "prompt_style", "compact"))
        out[name] = {"n": res["n"], "accuracy": res["accuracy"], "format_rate": res["format_rate"],
                     "errors": res["errors"], "mean_tokens": res["mean_tokens"]}
        saved += [{**r, "family": name, "completion": d.completion, "agent_action": d.action, "tokens": d.tokens,
                   "latency_s": d.latency_s, "batch_size": min(len(rows), script_args.eval_batch_size)}
                  for r, d in zip(rows, res["decisions"])]
    if out_dir is not None and out:
        from .artifacts import write_jsonl_atomic

        write_jsonl_atomic(Path(out_dir) / FAMILY_DECISIONS, saved)
    return out


def saved_family_decisions(model_dir: str, families: list[str], n: int, prompt_style: str, max_new_tokens: int,
                           ) -> dict[str, list[dict[str, Any]]] | None:
    """The greedy decisions a checkpoint's own stage saved on the first n states of each family, when it scored
    them the same way (prompt style, completion budget) and the states are today's published ones; else None."""
    from .artifacts import read_manifest

    d = Path(model_dir)
    m, f = read_manifest(d), d / FAMILY_DECISIONS
    if m is None or not f.is_file():
        return None
    old = (m.get("config") or {}).get("script") or {}
    if (old.get("prompt_style", "compact") != prompt_style or old.get("max_new_tokens") != max_new_tokens
            or int(old.get("eval_family_n") or 0) < n or not set(families) <= set(old.get("eval_families") or [])):
        return None
    by: dict[str, list[dict[str, Any]]] = {}
    for line in f.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            by.setdefault(r["family"], []).append(r)
    out = {}
    for name in families:
        recs, rows = by.get(name, [])[:n], family_rows(name, n)
        if not same_states(recs, rows):
            return None
        out[name] = recs
    return out


def format_families(fam: dict[str, dict[str, Any]]) -> str:
    return ", ".join(f"{k} {v['accuracy']:.4f} (format {v['format_rate']:.4f})" for k, v in fam.items())


def reuse_heldout(model_dir: str, script_args: Any, rows: list[dict[str, Any]],
                  ) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """The held-out evaluation a checkpoint's own stage already saved (decisions and per-family numbers), when it
    scored the same states the same way: (result, per_family). None when anything differs (then re-evaluate)."""
    from .agents import Decision, score_decisions
    from .artifacts import read_manifest

    d = Path(model_dir)
    m, f, ev = read_manifest(d), d / "heldout_decisions.jsonl", d / "heldout_eval.json"
    if m is None or not f.is_file() or not ev.is_file():
        return None
    old = (m.get("config") or {}).get("script") or {}
    same = ("eval_states", "eval_n", "prompt_style", "max_new_tokens", "eval_families", "eval_family_n")
    if any(old.get(k) != getattr(script_args, k, None) for k in same):
        return None
    recs = [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
    if not same_states(recs, rows):
        return None
    dec = [Decision(r["completion"], r["agent_action"], int(r["tokens"]), 0.0) for r in recs]
    return score_decisions(recs, dec), json.loads(ev.read_text()).get("per_family") or {}


def sft_trainer(**kwargs: Any) -> Any:
    """trl's SFTTrainer; on CPU, with the plain NLL loss, its subclass `LogitsLossSFTTrainer` (the same loss and
    metrics from the model's logits). trl's fused LM head (chunked log-probs, no full logits) saves GPU memory on a
    large vocabulary, but off Triton it scores every position, prompt tokens included, in Python-level chunks: on
    the 2-core CPU a tiny-model step of 64 traces took 0.693 s with it and 0.612 s without (benchmarks/sft_loss.py,
    docs/method.md §8)."""
    from trl import SFTTrainer

    args = kwargs["args"]
    plain = (args.loss_type == "nll" and not args.label_smoothing_factor and kwargs.get("compute_loss_func") is None
             and args.device.type == "cpu")
    return (_logits_loss_class() if plain else SFTTrainer)(**kwargs)


@functools.cache
def _logits_loss_class() -> type:
    """The subclass, defined on first use (trl and torch load lazily)."""
    import torch
    from trl import SFTTrainer

    class LogitsLossSFTTrainer(SFTTrainer):
        """SFTTrainer whose training loss is the token-summed NLL of the model's own logits (divided, as trl does,
        by the batch's completion tokens), with trl's `entropy`, `mean_token_accuracy` and `num_tokens` metrics."""

        def compute_loss(self, model, inputs, return_outputs=False, num_items_in_batch=None):
            if self.aux_loss_enabled:
                return super().compute_loss(model, inputs, return_outputs, num_items_in_batch)
            mode = "train" if self.model.training else "eval"
            labels = inputs["labels"]
            outputs = model(**{k: v for k, v in inputs.items() if k != "labels"}, use_cache=False)
            logits = outputs.logits[:, :-1].float()
            target = labels[:, 1:]
            mask = target != -100
            logp = torch.log_softmax(logits, dim=-1)
            token_logp = logp.gather(-1, target.clamp(min=0).unsqueeze(-1)).squeeze(-1) * mask
            n = mask.sum() if num_items_in_batch is None else num_items_in_batch
            loss = -token_logp.sum() / torch.as_tensor(n).clamp(min=1)
            if self.args.average_tokens_across_devices and num_items_in_batch is not None:
                loss = loss * (self.accelerator.num_processes // self.get_tp_size())
            with torch.no_grad():
                lp = logp[mask]
                num_valid = self.accelerator.gather_for_metrics(mask.sum()).sum()
                entropy_sum = self.accelerator.gather_for_metrics(-(lp.exp() * lp).sum()).sum()
                correct = self.accelerator.gather_for_metrics((lp.argmax(-1) == target[mask]).sum()).sum()
            valid = num_valid.item()
            self._metrics[mode]["entropy"].append((entropy_sum / num_valid).item() if valid else 0.0)
            self._metrics[mode]["mean_token_accuracy"].append((correct / num_valid).item() if valid else 0.0)
            if mode == "train":
                seen = inputs["attention_mask"].sum() if "attention_mask" in inputs else torch.tensor(
                    inputs["position_ids"].numel(), device=inputs["position_ids"].device)  # padding-free rows
                tokens = self.accelerator.gather_for_metrics(seen).sum().item()
                self._total_train_tokens += tokens // self._tp_size
            self._metrics[mode]["num_tokens"] = [self._total_train_tokens]
            return (loss, outputs) if return_outputs else loss

    return LogitsLossSFTTrainer


# ----------------------------------------------------------------------------------------------------------------
# GRPO credit per token: where a completion leaves the rules' own trace
# ----------------------------------------------------------------------------------------------------------------
TOKEN_CREDITS = ("sequence", "rule_prefix", "verified_positive")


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


def credit_advantages(advantages: Any, length: int, divergence: list[int | None], mode: str = "rule_prefix",
                      verified_bonus: float = 0.0) -> Any:
    """Per-token advantages (B, length) from per-completion ones (B,).

    'sequence': every token keeps its completion's advantage (trl's own credit; only with a `verified_bonus`).
    'rule_prefix': a completion that follows the rules' trace to its end keeps its advantage on every token; one
    that leaves it at token j keeps max(A, 0) before j (its right steps are never pushed down) and min(A, 0) from j
    on (its first wrong step and what follows are never pushed up).
    'verified_positive': only a completion that is the rules' trace to its end is pushed up, by max(A, 0) on every
    token; every other completion gets 0 (nothing is pushed down): the reward's own filter, online, as rejection
    sampling fine-tuning weighted by the group-relative advantage.

    `verified_bonus` b is then added on every token of each completion that is the rules' trace to its end, in every
    group, the groups whose completions all scored alike (advantage 0) included. With one optimisation pass per
    generation batch (ratio 1) the policy-gradient term b * ratio has the gradient of b times the completion's NLL,
    so the loss becomes GRPO's plus b x the SFT loss on the batch's verified completions (normalised as trl
    normalises the rest): the self-training that halved the warm-up's error (benchmarks/self_train_rounds.py), online
    and inside GRPO's step."""
    if mode not in TOKEN_CREDITS or (mode == "sequence" and not verified_bonus):
        raise ValueError(f"credit mode {mode!r}; allowed: {list(TOKEN_CREDITS[1:])}, or 'sequence' with a "
                         "verified_bonus other than 0")
    out = advantages.unsqueeze(1).expand(-1, length).clone()
    for i, j in enumerate(divergence):
        if mode == "verified_positive":
            out[i] = advantages[i].clamp(min=0) if j is None else 0.0
        elif mode == "rule_prefix" and j is not None:
            out[i, :j] = advantages[i].clamp(min=0)
            out[i, j:] = advantages[i].clamp(max=0)
        if j is None and verified_bonus:
            out[i] += verified_bonus
    return out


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
    """A batch cut to the completions whose advantage is not 0 on some token (GRPO stage, `skip_zero_advantage`).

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


def subsample_sft_rows(inputs: dict[str, Any], bonus: float, keep: float, generator: Any) -> dict[str, Any]:
    """A batch whose rows that carry nothing but the verified SFT term (every completion token's advantage exactly
    `bonus`: a verified completion in a group whose completions all scored alike) are each kept with probability
    `keep`, their advantages divided by it (GRPO stage, `verified_keep`). trl's per-token loss is linear in a positive
    scale of the advantage, so the expected gradient is the batch's, from fewer rows: at the paper-budget warm-up
    these rows (the states the agent already solves) are most of a step's. Rows with a policy-gradient term are all
    kept; a batch keeps at least one row."""
    import torch

    adv, cmask = inputs["advantages"], inputs["completion_mask"].bool()
    if adv.dim() != 2 or keep >= 1.0:
        return inputs
    w = min(adv.size(1), cmask.size(1))
    a, m = adv[:, :w], cmask[:, :w]
    sft_only = ((a == bonus) | ~m).all(dim=1) & m.any(dim=1)
    draw = torch.rand(adv.size(0), generator=generator) < keep
    rows = ~sft_only | draw.to(sft_only.device)
    if not rows.any():
        rows[0] = True
    scale = torch.where(sft_only, torch.full_like(adv[:, 0], 1.0 / keep), torch.ones_like(adv[:, 0]))
    return take_rows({**inputs, "advantages": adv * scale[:, None]}, rows)


def merge_identical_rows(inputs: dict[str, Any]) -> dict[str, Any]:
    """A batch with each set of identical rows (same prompt, same completion, same advantages) cut to its first row,
    whose advantages are multiplied by the set's size (GRPO stage, `merge_identical`).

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
    their prompt's), each trimmed of the columns that are padding in all its rows (`take_rows`; GRPO stage,
    `loss_buckets`). trl pads a batch to its longest completion: at the paper-budget warm-up a kept batch is ~90 rows
    128 columns wide with 25 % of its cells padding, most of it after the short answers. With dapo (or cispo) the
    loss is a sum over tokens divided by the generation batch's token count (`num_items_in_batch`, which the buckets
    keep), so the buckets' losses add up to the batch's loss and their gradients to its gradient (up to rounding).
    A batch of fewer than two rows a bucket comes back whole."""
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


class LaggedSampler:
    """trl `rollout_func` for GRPO whose completions come from a frozen copy of the policy, refreshed from it every
    `refresh_steps` optimizer steps (GRPO stage, `sampler_refresh_steps`). Sampling is the trainer's own: its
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

        from .decoding import greedy_generate, through_first_end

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
            from .kvcache import growing_cache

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
    1 - epsilon of the sampler's probability (GRPO stage, `sampler_ratio`)."""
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
    steps after the first (GRPO stage, `round_fresh_optimizer`): AdamW's moments and step count start anew, as in a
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
    """trl's RepeatSampler by rounds (GRPO stage, `sampler_fresh_pool`): the dataset is blocks of `pool` prompts, and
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


@functools.cache
def rule_credit_grpo_class(credit: str = "rule_prefix", verified_bonus: float = 0.0,
                           sampler_ratio: bool = False, skip_zero_advantage: bool = False,
                           round_pool: tuple[int, int] | None = None, merge_identical: bool = False,
                           verified_keep: float = 1.0, seed: int = 0, loss_buckets: int = 1) -> type:
    """GRPOTrainer with `credit_advantages`: the rules' `digits` trace of each prompt's state (the rule teacher's,
    computed, never a teacher call) locates the first token where a sampled completion goes wrong. A miscopied
    digit is one token of ~45; with one advantage per completion, GRPO pushes the whole completion up or down
    alike, so a right answer after a miscopy (or a wrong one after right steps) teaches little."""
    from trl import GRPOTrainer

    from .teachers import RuleTeacher, with_hint_line
    from .text import unit_of_prompt

    teacher = RuleTeacher("digits")

    def expected(row: dict) -> str:  # a hinted prompt (grpo.hinted_completion): the answer opens with the hint's rule
        trace = teacher.trace(row)
        return with_hint_line(trace, row["hint_rule"], row["hinted_completion"]) if row.get("hint_rule") else trace

    class RuleCreditGRPOTrainer(GRPOTrainer):
        def _generate_and_score_completions(self, inputs):
            out = super()._generate_and_score_completions(inputs)
            if credit != "sequence" or verified_bonus:
                out = self._credit(inputs, out)
            if sampler_ratio:
                out["old_per_token_logps"] = sampler_logps(self, out, skip_zero_advantage)
            return out

        def _credit(self, inputs, out):
            ids, mask = out["completion_ids"], out["completion_mask"]
            tok = self.processing_class
            divergence: list[int | None] = []
            for row, seq, m in zip(inputs, ids, mask):
                toks = seq[m.bool()].tolist()
                unit = row.get("unit") or unit_of_prompt(row["prompt"])
                d = rule_divergence(tok.decode(toks, skip_special_tokens=True), expected({**row, "unit": unit}))
                divergence.append(None if d is None or not toks else token_at(tok, toks, d))
            out["advantages"] = credit_advantages(out["advantages"], ids.size(1), divergence, credit, verified_bonus)
            mode = "train" if self.model.training else "eval"
            left = [j for j in divergence if j is not None]
            self._metrics[mode]["credit/off_trace"].append(len(left) / max(len(divergence), 1))
            if left:
                self._metrics[mode]["credit/first_wrong_token"].append(sum(left) / len(left))
            return out

        def _get_train_sampler(self, dataset=None):
            if round_pool is None:
                return super()._get_train_sampler(dataset)
            args = self.args
            pool, steps = round_pool
            return RoundSampler(dataset if dataset is not None else self.train_dataset, pool, steps,
                                mini_repeat_count=self.num_generations,
                                batch_size=args.generation_batch_size // self.num_generations,
                                repeat_count=self.num_iterations * args.steps_per_generation,
                                steps_per_chunk=self.num_iterations * args.steps_per_generation
                                / args.gradient_accumulation_steps, seed=args.seed)

        def _compute_loss(self, model, inputs):
            inputs = fit_advantages(inputs)
            if skip_zero_advantage and self.model.training:
                inputs = rows_with_gradient(inputs)
            if verified_keep < 1.0 and self.model.training:
                import torch

                # seeded by the step: a resumed run draws what the uninterrupted run drew
                rng = torch.Generator().manual_seed(seed * 1_000_003 + self.state.global_step)
                inputs = subsample_sft_rows(inputs, verified_bonus, verified_keep, rng)
            if merge_identical and self.model.training:
                inputs = merge_identical_rows(inputs)
            if loss_buckets > 1 and self.model.training:
                parts = length_buckets(inputs, loss_buckets)
                return sum(super(RuleCreditGRPOTrainer, self)._compute_loss(model, part) for part in parts)
            return super()._compute_loss(model, inputs)

    return RuleCreditGRPOTrainer
