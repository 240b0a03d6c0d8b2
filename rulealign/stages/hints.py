"""Stage 6 (docs/method.md §6): teacher `Wait...` hints for the profiled failures, with the STaR filter.

The teacher writes a hint per failure; leaked hints are dropped and counted; the STaR filter keeps a
hint only when the action agent, re-asked with it, answers right.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from ..api_teacher import APITeacherConfig, TeacherError
from ..artifacts import dataset_card, input_identity, is_fresh, save_dataset_dir
from ..reprompting import reprompt_prompt
from ..teachers import hint_ok, make_teacher

logger = logging.getLogger(__name__)


@dataclass
class HintsConfig:
    profile: str = field(default="runs/tiny-cpu/profile", metadata={"help": "Error profile dataset."})
    action_model: str = field(default="runs/tiny-cpu/grpo", metadata={"help": "Action agent the STaR filter "
                                                                                "re-asks."})
    out: str = field(default="runs/tiny-cpu/hints", metadata={"help": "Output folder."})
    teacher: str = field(default="rule", metadata={"help": "'rule' or 'api'."})
    star_filter: bool = field(default=True, metadata={"help": "Keep a hint only if it makes the agent answer right."})
    target: int = field(default=5000, metadata={"help": "Corrective samples wanted (paper: ~5,000)."})
    seed: int = field(default=7, metadata={"help": "Phrasing seed."})
    batch_size: int = field(default=512, metadata={"help": "Generate batch size."})
    max_new_tokens: int = field(default=160, metadata={"help": "Completion budget."})
    device: str | None = field(default=None, metadata={"help": "cpu / cuda."})
    prompt_style: str = field(default="compact", metadata={"help": "Action agent prompt style (compact | full)."})
    reasoning: bool = field(default=False, metadata={
        "help": "The kept rows' completions work the rules out first: the rules' own `digits` lines of the "
                "failure's state in a <think> block, then the hint (computed from the state, not a teacher call). "
                "The distilled Reprompt Agent then reasons before it writes a hint; the action agent is shown the "
                "hint alone (reprompting.ModelRepromptAgent keeps what follows </think>)."})
    overwrite: bool = field(default=False, metadata={"help": "Rebuild even if fresh."})


def reasoned_hint(failure: dict, hint: str) -> str:
    """A Reprompt Agent completion that works the rules out before the hint: the rules' `digits` lines of the
    failure's state in <think>, then the hint."""
    from ..states import state_of
    from ..teachers import digits_reasoning

    return f"<think>\n{digits_reasoning(state_of(failure), failure['unit'])[0]}\n</think>\n{hint}"


def run_hints(cfg: HintsConfig, api: APITeacherConfig | None = None) -> Path:
    from datasets import Dataset, DatasetDict, load_from_disk

    from ..agents import ActionAgent, TransformersBackend

    out = Path(cfg.out)
    key = {"hints": cfg, "api": api if cfg.teacher == "api" else None,
           "inputs": input_identity(cfg.profile, cfg.action_model)}
    if not cfg.overwrite and is_fresh(out, key):
        logger.info("hints: %s is up to date, skipping", out)
        return out
    if not Path(cfg.profile).exists():
        raise FileNotFoundError(f"hints: profile={cfg.profile!r} does not exist; run `rulealign profile` first")
    fails = load_from_disk(cfg.profile)["train"].to_list()[: cfg.target]
    teacher = make_teacher(cfg.teacher, api=api)
    hints = teacher.hints([{**f, "wrong_rule": f["wrong_rule"]} for f in fails], cfg.seed) if fails else []
    if sum(h is not None for h in hints) < len(fails):
        raise TeacherError(f"hints: the {teacher.name} teacher answered {sum(h is not None for h in hints)} of "
                           f"{len(fails)} requests; nothing was written to {out}. Rerun when the endpoint is back "
                           "(answered requests are cached)")
    leaked = [not hint_ok(h, f["expert_action"], f["unit"]) for h, f in zip(hints, fails)]
    cand = [(f, h) for f, h, lk in zip(fails, hints, leaked) if not lk]
    kept_mask = [True] * len(cand)
    if cfg.star_filter and cand:
        agent = ActionAgent(TransformersBackend.from_path(cfg.action_model, cfg.device,
                                                          max_new_tokens=cfg.max_new_tokens, batch_size=cfg.batch_size),
                            cfg.prompt_style)
        dec = agent.act([f for f, _ in cand], [h for _, h in cand], do_sample=False)
        kept_mask = [d.action == f["expert_action"] for d, (f, _) in zip(dec, cand)]
    rows = [{**f, "hint": h, "prompt": reprompt_prompt(f),
             "completion": [{"role": "assistant", "content": reasoned_hint(f, h) if cfg.reasoning else h}]}
            for (f, h), k in zip(cand, kept_mask) if k]
    stats = {"failures": len(fails), "leaked": int(sum(leaked)), "candidates": len(cand), "kept": len(rows),
             "kept_fraction": round(len(rows) / max(len(cand), 1), 4), "teacher": teacher.name,
             "star_filter": cfg.star_filter}
    ds = Dataset.from_list(rows) if rows else Dataset.from_dict({"prompt": [], "completion": [], "hint": []})
    card = dataset_card("rulealign corrective hints", "Teacher `Wait...` hints for action-agent failures; leaked "
                        "hints dropped; STaR filter: kept only when the re-asked agent answers right.", key, stats)
    save_dataset_dir(DatasetDict({"train": ds}), out, key, "hints", card, {"stats": stats})
    print(f"hints: {len(fails)} failures, {sum(leaked)} leaked hints dropped, STaR kept {len(rows)} of {len(cand)} "
          f"({100 * stats['kept_fraction']:.1f} %)")
    return out
