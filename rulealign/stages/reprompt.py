"""Stage 7 (docs/method.md §6): distillation of the Reprompt Agent.

SFT of a separate model on (state, wrong completion) -> kept hint, then its hint quality and the
comparison of reprompt agents on the held-out failures (`rulealign.reprompting.compare_reprompters`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..reprompting import (
    HINT_MAX_NEW_TOKENS,
    REASONED_HINT_MAX_NEW_TOKENS,
    REPROMPT_AGENT_FILE,
    EmptyRepromptAgent,
    ModelRepromptAgent,
    TeacherRepromptAgent,
    compare_reprompters,
    format_comparison,
    hint_quality,
    save_comparison,
)
from ..sft_trainer import sft_trainer
from ..training import train_resumable, trainer_stage_start

logger = logging.getLogger(__name__)


@dataclass
class RepromptScriptArguments:
    hints: str = field(default="runs/tiny-cpu/hints", metadata={"help": "Kept hints (from `rulealign hints`)."})
    profile: str = field(default="runs/tiny-cpu/profile", metadata={"help": "Error profile (its heldout split "
                                                                             "scores the distilled agent)."})
    action_model: str = field(default="runs/tiny-cpu/grpo", metadata={"help": "Action agent for the comparison."})
    compare_n: int = field(default=500, metadata={"help": "Held-out failures for the reprompt comparison (0: off)."})
    n_max: int = field(default=3, metadata={"help": "Attempts in the comparison."})
    retry_temperatures: list[float] = field(default_factory=lambda: [0.0, 1.0], metadata={
        "help": "Retry decodings of the comparison, each run for every arm (0: greedy)."})
    eval_batch_size: int = field(default=256, metadata={"help": "Generate batch size."})


def run_reprompt(script_args: RepromptScriptArguments, training_args: Any, model_args: Any) -> Path:
    """SFT of the Reprompt Agent on the kept hints, then its hint quality and the reprompt comparison."""
    from datasets import load_from_disk

    from ..artifacts import write_json_atomic, write_manifest
    from ..models import load_model
    from ..teachers import RuleTeacher

    out, key, fresh = trainer_stage_start("reprompt", script_args, training_args, model_args,
                                          (script_args.hints, script_args.profile, script_args.action_model,
                                           model_args.model_name_or_path))
    if fresh:
        return out
    if not Path(script_args.hints).exists():
        raise FileNotFoundError(f"reprompt: hints={script_args.hints!r} does not exist; run `rulealign hints` first")
    train = load_from_disk(script_args.hints, keep_in_memory=True)["train"]
    if len(train) == 0:
        raise ValueError(f"reprompt: {script_args.hints} holds no kept hints (the STaR filter kept none); see its "
                         "card. The action agent cannot use hints zero-shot: train it to read them "
                         "(traces.hinted_fraction > 0 in SFT, grpo.hinted_prompt_share > 0 to keep them read through "
                         "GRPO), or hints.star_filter: false")
    train = train.select_columns(["prompt", "completion"])
    # hints.reasoning: the agent writes the rules' lines before the hint, so it needs a longer completion
    reasoning = any("</think>" in c[0]["content"] for c in train["completion"])
    max_new = REASONED_HINT_MAX_NEW_TOKENS if reasoning else HINT_MAX_NEW_TOKENS
    model, tok = load_model(model_args)
    trainer = sft_trainer(model=model, args=training_args, train_dataset=train, processing_class=tok)
    _, seconds = train_resumable(trainer, tok, training_args, "reprompt", key)
    extra: dict[str, Any] = {"train_seconds": round(seconds, 1), "train_rows": len(train),
                             "log_history": trainer.state.log_history}
    if trainer.is_world_process_zero():
        write_json_atomic(out / REPROMPT_AGENT_FILE, {"reasoning": reasoning, "max_new_tokens": max_new})
        held = load_from_disk(script_args.profile)["heldout"].to_list()
        from ..agents import TransformersBackend

        distilled = ModelRepromptAgent(TransformersBackend(trainer.model.eval(), tok,
                                                           max_new_tokens=max_new,
                                                           batch_size=script_args.eval_batch_size))
        quality = hint_quality(distilled, held[:2000]) if held else {}
        summary: dict[str, Any] = {"hint_quality_heldout": quality}
        if script_args.compare_n and held:
            comp, comp_records = compare_reprompters(
                script_args.action_model,
                {"distilled": distilled, "rule_teacher": TeacherRepromptAgent(RuleTeacher()),
                 "empty": EmptyRepromptAgent()},
                held[: script_args.compare_n], script_args.n_max, script_args.retry_temperatures,
                script_args.eval_batch_size)
            summary["comparison_heldout"] = comp
            save_comparison(out / "comparison_heldout", comp, comp_records, key)
        write_json_atomic(out / "reprompt_eval.json", summary)
        extra.update(summary)
        print(f"reprompt: held-out hints start with Wait... {quality.get('starts_with_wait', float('nan')):.4f}, "
              f"leak rate {quality.get('leak_rate', float('nan')):.4f}")
        if "comparison_heldout" in summary:
            print("reprompt: success rate on held-out failures: " + format_comparison(summary["comparison_heldout"]))
        write_manifest(out, key, "reprompt", extra)
    return out
