"""What every trainer stage shares: resumable training, checkpoints, the stage key, and the stage prologue.

The SFT, GRPO and reprompt stages use these; they live here so that no stage imports another (open-r1 keeps
the same plumbing in `utils/`).
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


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
                                         tokenizer=script_args.tiny_tokenizer,
                                         seed=getattr(script_args, "tiny_seed", 0),
                                         rules=getattr(script_args, "rules", "thermal")))


# Training arguments that cannot change a trained result: where it is written and logged, when checkpoints are
# saved (a resumed run continues the same updates), progress display, reporting, the hub, data-loading processes.
# Every other field, present or added by a later trl or transformers, is part of a trainer stage's key.
RESULT_NEUTRAL_FIELDS = frozenset({
    "output_dir", "run_name", "project", "resume_from_checkpoint", "overwrite_output_dir",
    "logging_dir", "logging_strategy", "logging_steps", "logging_first_step", "logging_nan_inf_filter",
    "log_level", "log_level_replica", "log_on_each_node", "log_completions", "log_completions_hub_repo",
    "log_multimodal", "log_unique_prompts", "num_completions_to_print", "disable_tqdm", "report_to",
    "trackio_space_id", "trackio_static_space_id", "trackio_bucket_id", "skip_memory_metrics",
    "include_num_input_tokens_seen", "save_strategy", "save_steps", "save_total_limit", "save_on_each_node",
    "save_only_model", "push_to_hub", "hub_model_id", "hub_strategy", "hub_token", "hub_private_repo",
    "hub_always_push", "hub_revision", "dataloader_num_workers", "dataloader_persistent_workers",
    "dataloader_pin_memory", "dataloader_prefetch_factor", "dataloader_multiprocessing_context",
    "dataset_num_proc", "local_rank", "ddp_timeout", "vllm_server_host", "vllm_server_port", "vllm_server_timeout",
    "vllm_server_base_url", "vllm_group_port",
})


def train_key(training_args: Any) -> dict[str, Any]:
    """The training arguments that make the result: all of them but `RESULT_NEUTRAL_FIELDS`."""
    from .artifacts import jsonable

    d = jsonable(training_args)
    return {k: v for k, v in sorted(d.items()) if k not in RESULT_NEUTRAL_FIELDS}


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
