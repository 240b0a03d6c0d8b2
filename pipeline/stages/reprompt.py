"""Stages 5–7 (SPEC §6.5–6.7): error profiling, teacher correction with the STaR filter, and
distillation of the Reprompt Agent.

- profile: run the action agent closed-loop on hard scenarios and on states packed near thresholds,
  greedy and sampled; keep every wrong answer (state, completion, wrong action, ground truth, rule).
  A `heldout` split comes from a seed stream no training stage uses.
- hints: the teacher writes a `Wait...` hint per failure; leaked hints are dropped and counted; the
  STaR filter keeps a hint only when the action agent, re-asked with it, answers right.
- distill: SFT of a separate Reprompt Agent on (state, wrong completion) -> hint.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..artifacts import dataset_card, is_fresh, save_dataset_dir
from ..loop import LoopConfig, run_closed_loop
from ..plant import sample_scenarios
from ..rules import RULES
from ..teachers import APITeacherConfig, expert_of, hint_ok, make_teacher, state_of
from ..text import HINT_PREFIX, fmt_signed, parse_completion

logger = logging.getLogger(__name__)
STATE_KEYS = ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "T_out", "a_prev", "unit")
FAILURE_COLUMNS = (*STATE_KEYS, "completion", "wrong_action", "expert_action", "rule", "wrong_rule", "source")
AUDIT_HEADER = "audit"


def reprompt_prompt(f: dict[str, Any]) -> list[dict[str, str]]:
    """What the Reprompt Agent reads: the state and the action agent's wrong completion (SPEC §5)."""
    s = state_of(f)
    from ..text import action_text

    state = (f"T={fmt_signed(s['T'])} lo={fmt_signed(s['T_low'])} hi={fmt_signed(s['T_high'])} "
             f"slo={fmt_signed(s['T_safe_low'])} shi={fmt_signed(s['T_safe_high'])} "
             f"prev={action_text(s['a_prev'], f.get('unit', 'Q'))} unit={f.get('unit', 'Q')}")
    return [{"role": "user", "content": f"{AUDIT_HEADER} {state}\nagent:\n{f.get('completion') or ''}"}]


def _wrong_rule(action: int | None) -> str | None:
    by_action = {-2: "safety_high", 2: "safety_low", 0: "default"}
    return by_action.get(action) if action is not None else None


# --------------------------------------------------------------------------------------------
# Profile
# --------------------------------------------------------------------------------------------
@dataclass
class ProfileConfig:
    model: str = field(default="runs/tiny-cpu/grpo", metadata={"help": "Action agent checkpoint."})
    out: str = field(default="runs/tiny-cpu/profile", metadata={"help": "Output folder."})
    seed: int = field(default=7, metadata={"help": "Root seed ('profile' and 'heldout_failures' streams)."})
    episodes: int = field(default=30, metadata={"help": "Hard closed-loop scenarios."})
    steps: int = field(default=300, metadata={"help": "Steps per hard scenario."})
    threshold_states: int = field(default=20000, metadata={"help": "States packed near thresholds."})
    sample_passes: int = field(default=2, metadata={"help": "Sampled passes over the threshold states."})
    temperature: float = field(default=1.0, metadata={"help": "Sampling temperature of the sampled passes."})
    heldout_states: int = field(default=20000, metadata={"help": "Threshold states of the held-out failure set."})
    target_failures: int = field(default=5000, metadata={"help": "Stop collecting after this many failures."})
    batch_size: int = field(default=512, metadata={"help": "Generate batch size."})
    max_new_tokens: int = field(default=160, metadata={"help": "Completion budget."})
    device: str | None = field(default=None, metadata={"help": "cpu / cuda."})
    prompt_style: str = field(default="compact", metadata={"help": "Action agent prompt style (compact | full)."})
    overwrite: bool = field(default=False, metadata={"help": "Rebuild even if fresh."})


def _threshold_rows(n: int, seed: int, stream: str) -> list[dict[str, Any]]:
    from .states import sample_states, states_to_columns

    arr = sample_states(n, seed, stream, threshold_fraction=0.9, on_threshold_share=0.3)
    cols = states_to_columns(arr, ["Q"], "compact", seed)
    keys = ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "T_out", "a_prev", "unit")
    return [{**{k: cols[k][i] for k in keys}, "a_prev": int(cols["a_prev"][i])} for i in range(n)]


def _failure(row: dict[str, Any], completion: str, action: int | None, source: str) -> dict[str, Any] | None:
    """The failure record of one wrong answer (None when the answer is right)."""
    a_star, rule = expert_of(state_of(row))
    if action == a_star:
        return None
    return {**{k: row[k] for k in STATE_KEYS},
            "completion": completion, "wrong_action": action, "expert_action": a_star, "rule": rule,
            "wrong_rule": _wrong_rule(action), "source": source}


def _failures(rows, decisions, source: str) -> list[dict[str, Any]]:
    found = (_failure(r, d.completion, d.action, source) for r, d in zip(rows, decisions))
    return [f for f in found if f is not None]


def run_profile(cfg: ProfileConfig) -> Path:
    from datasets import Dataset, DatasetDict

    from ..agents import ActionAgent, TransformersBackend

    out = Path(cfg.out)
    if not cfg.overwrite and is_fresh(out, cfg):
        logger.info("profile: %s is up to date, skipping", out)
        return out
    backend = TransformersBackend.from_path(cfg.model, cfg.device, max_new_tokens=cfg.max_new_tokens,
                                            batch_size=cfg.batch_size, temperature=cfg.temperature)
    agent = ActionAgent(backend, cfg.prompt_style)
    t0 = time.perf_counter()
    fails: list[dict[str, Any]] = []
    # 1) closed loop on hard scenarios (the agent's own actions; expert fallback keeps it on track)
    scn = sample_scenarios(cfg.episodes, cfg.steps, cfg.seed, "profile", "hard")
    recs = run_closed_loop(scn, agent, LoopConfig(n_max=1), None, unit="Q", protocol="profile", seed=cfg.seed)
    for r in recs:
        f = _failure(r, r["attempts"][0]["completion"], r["attempts"][0]["action"], "closed_loop_hard")
        if f is not None:
            fails.append(f)
    # 2) states packed near thresholds, greedy then sampled
    rows = _threshold_rows(cfg.threshold_states, cfg.seed, "profile")
    fails += _failures(rows, agent.act(rows, do_sample=False), "threshold_greedy")
    for k in range(cfg.sample_passes):
        if len(fails) >= cfg.target_failures:
            break
        fails += _failures(rows, agent.act(rows, do_sample=True, seed=cfg.seed + k), f"threshold_sampled_{k}")
    fails = fails[: cfg.target_failures]
    held_rows = _threshold_rows(cfg.heldout_states, cfg.seed, "heldout_failures")
    # held-out failures: the greedy agent's own (what a deployed agent gets wrong), then sampled slips
    held = _failures(held_rows, agent.act(held_rows, do_sample=False), "heldout_greedy")
    held += _failures(held_rows, agent.act(held_rows, do_sample=True, seed=cfg.seed + 1000), "heldout_sampled")
    seconds = time.perf_counter() - t0
    by_rule = {r: sum(f["rule"] == r for f in fails) for r in RULES}
    stats = {"failures": len(fails), "heldout_failures": len(held),
             "heldout_greedy": sum(f["source"] == "heldout_greedy" for f in held), "seconds": round(seconds, 1),
             **{f"share {r}": round(c / max(len(fails), 1), 3) for r, c in by_rule.items()},
             **{f"source {s}": sum(f["source"] == s for f in fails) for s in sorted({f["source"] for f in fails})}}
    cols = list(FAILURE_COLUMNS)
    empty = {c: [] for c in cols}
    dd = DatasetDict({"train": Dataset.from_list(fails) if fails else Dataset.from_dict(empty),
                      "heldout": Dataset.from_list(held) if held else Dataset.from_dict(empty)})
    card = dataset_card("rulealign error profile", "Failures of the action agent (closed loop on hard "
                        "scenarios; near-threshold states, greedy and sampled). `heldout` comes from a seed stream "
                        "no training stage uses.", cfg, stats)
    save_dataset_dir(dd, out, cfg, "profile", card, {"stats": stats})
    print(f"profile: {len(fails)} failures ({len(held)} held out) in {seconds:.0f} s; by rule: "
          + ", ".join(f"{r} {100 * c / max(len(fails), 1):.1f} %" for r, c in by_rule.items()))
    return out


# --------------------------------------------------------------------------------------------
# Hints + STaR filter
# --------------------------------------------------------------------------------------------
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
    overwrite: bool = field(default=False, metadata={"help": "Rebuild even if fresh."})


def run_hints(cfg: HintsConfig, api: APITeacherConfig | None = None) -> Path:
    from datasets import Dataset, DatasetDict, load_from_disk

    from ..agents import ActionAgent, TransformersBackend

    out = Path(cfg.out)
    key = {"hints": cfg, "api": api if cfg.teacher == "api" else None}
    if not cfg.overwrite and is_fresh(out, key):
        logger.info("hints: %s is up to date, skipping", out)
        return out
    if not Path(cfg.profile).exists():
        raise FileNotFoundError(f"hints: profile={cfg.profile!r} does not exist; run `rulealign profile` first")
    fails = load_from_disk(cfg.profile)["train"].to_list()[: cfg.target]
    teacher = make_teacher(cfg.teacher, api=api)
    hints = teacher.hints([{**f, "wrong_rule": f["wrong_rule"]} for f in fails], cfg.seed) if fails else []
    leaked = [not hint_ok(h, f["expert_action"], f["unit"]) for h, f in zip(hints, fails)]
    cand = [(f, h) for f, h, lk in zip(fails, hints, leaked) if not lk]
    kept_mask = [True] * len(cand)
    if cfg.star_filter and cand:
        agent = ActionAgent(TransformersBackend.from_path(cfg.action_model, cfg.device,
                                                          max_new_tokens=cfg.max_new_tokens, batch_size=cfg.batch_size),
                            cfg.prompt_style)
        dec = agent.act([f for f, _ in cand], [h for _, h in cand], do_sample=False)
        kept_mask = [d.action == f["expert_action"] for d, (f, _) in zip(dec, cand)]
    rows = [{**f, "hint": h, "prompt": reprompt_prompt(f), "completion": [{"role": "assistant", "content": h}]}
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


# --------------------------------------------------------------------------------------------
# The distilled Reprompt Agent
# --------------------------------------------------------------------------------------------
class ModelRepromptAgent:
    """A trained Reprompt Agent: LM(state, wrong completion) -> hint."""

    def __init__(self, backend: Any) -> None:
        self.backend = backend
        self.name = f"model:{backend.name}"

    @classmethod
    def from_path(cls, path: str, device: str | None = None, **kw: Any) -> ModelRepromptAgent:
        from ..agents import TransformersBackend

        return cls(TransformersBackend.from_path(path, device, max_new_tokens=48, **kw))

    def hints(self, failures, seed: int = 0) -> list[str | None]:
        gens = self.backend.generate([reprompt_prompt(f) for f in failures], do_sample=False)
        return [g.text.strip() or None for g in gens]


def hint_quality(agent: ModelRepromptAgent, failures: list[dict[str, Any]]) -> dict[str, float]:
    hints = agent.hints(failures)
    starts = [bool(h) and h.startswith(HINT_PREFIX) for h in hints]
    leaks = [bool(h) and not hint_ok(h, f["expert_action"], f["unit"]) and h.startswith(HINT_PREFIX)
             for h, f in zip(hints, failures)]
    return {"n": len(failures), "starts_with_wait": float(np.mean(starts)) if hints else float("nan"),
            "leak_rate": float(np.mean(leaks)) if hints else float("nan")}


def parse_ok(completion: str, unit: str) -> bool:
    return parse_completion(completion, unit).valid


# --------------------------------------------------------------------------------------------
# Distillation (recipes/reprompt.py)
# --------------------------------------------------------------------------------------------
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


def compare_reprompters(action_model: str | Any, reprompters: dict[str, Any], failures: list[dict[str, Any]],
                        n_max: int = 3, retry_temperatures: Sequence[float] = (0.0,), batch_size: int = 256,
                        device: str | None = None, source: str = "heldout",
                        ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Reprompt success rate per reprompt agent and retry temperature, in one run.

    Each recorded failure (its wrong completion is attempt 1) gets up to n_max - 1 retries, each after a
    hint written for the latest wrong answer. Every arm sees the same failures and, when sampled, the same
    seeds. Returns (summary, per-failure records); the summary is recomputable from the records
    (`summarize_comparison`)."""
    from ..agents import ActionAgent, TransformersBackend
    from ..loop import _failure_row

    if hasattr(action_model, "act"):  # an action agent already built (the evaluation's own)
        agent = action_model
    else:
        agent = ActionAgent(TransformersBackend.from_path(action_model, device, batch_size=batch_size))
    rows = [{k: f[k] for k in STATE_KEYS if k in f} for f in failures]
    records: list[dict[str, Any]] = []
    backend = getattr(agent, "backend", None)
    old_temp = getattr(backend, "temperature", None)
    try:
        for temp in retry_temperatures:
            if temp < 0:
                raise ValueError(f"retry_temperatures entry {temp}; allowed: >= 0 (0: greedy)")
            sample = temp > 0
            if sample and old_temp is not None:
                backend.temperature = float(temp)
            for name, rp in reprompters.items():
                last = [(f["completion"], f["wrong_action"]) for f in failures]
                fixed = np.zeros(len(rows), bool)
                leaked = np.zeros(len(rows), int)
                hints_seen: list[list[str | None]] = [[] for _ in rows]
                actions: list[list[int | None]] = [[f["wrong_action"]] for f in failures]
                for k in range(n_max - 1):
                    todo = [i for i in range(len(rows)) if not fixed[i]]
                    if not todo:
                        break
                    fails = [_failure_row(rows[i], last[i][0], last[i][1]) for i in todo]
                    hints = rp.hints(fails, seed=11 + k) if rp is not None else [None] * len(todo)
                    clean = []
                    for h, i in zip(hints, todo):
                        ok = h is None or hint_ok(h, failures[i]["expert_action"], rows[i]["unit"])
                        leaked[i] += not ok
                        clean.append(h if ok else None)
                        hints_seen[i].append(clean[-1])
                    dec = agent.act([rows[i] for i in todo], clean, do_sample=sample, seed=101 + k if sample else None)
                    for d, i in zip(dec, todo):
                        last[i] = (d.completion, d.action)
                        actions[i].append(d.action)
                        fixed[i] = d.action == failures[i]["expert_action"]
                for i, f in enumerate(failures):
                    records.append({"source": f.get("source") or source, "arm": name,
                                    "retry_temperature": float(temp), "index": i,
                                    "rule": f.get("rule"), "expert_action": int(f["expert_action"]),
                                    "actions": actions[i], "hints": hints_seen[i], "attempts": len(actions[i]),
                                    "fixed": bool(fixed[i]), "leaked_hints": int(leaked[i])})
    finally:
        if old_temp is not None:
            backend.temperature = old_temp
    return summarize_comparison(records, n_max), records


def summarize_comparison(records: list[dict[str, Any]], n_max: int | None = None) -> dict[str, Any]:
    """Per (source, arm, retry temperature): failures, fixed, reprompt success rate, leaked hints."""
    groups: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["source"], r["arm"], r["retry_temperature"]), []).append(r)
    results = [{"source": s, "arm": a, "retry_temperature": t, "wrong_first": len(g),
                "fixed": int(sum(r["fixed"] for r in g)),
                "reprompt_success_rate": float(np.mean([r["fixed"] for r in g])) if g else float("nan"),
                "leaked_hints": int(sum(r["leaked_hints"] for r in g)),
                "hints_written": int(sum(sum(bool(h) for h in r["hints"]) for r in g))}
               for (s, a, t), g in groups.items()]
    return {"n_max": n_max, "results": results}


def save_comparison(folder: Path, summary: dict[str, Any], records: list[dict[str, Any]], key: Any) -> None:
    """The comparison as a dataset (per-failure records) with its summary and manifest, written atomically."""
    from datasets import Dataset

    from ..artifacts import atomic_dir, write_json_atomic, write_manifest

    with atomic_dir(folder) as tmp:
        rows = [{**r, "hints": [h or "" for h in r["hints"]],
                 "actions": [-99 if a is None else int(a) for a in r["actions"]]} for r in records]
        if rows:  # no failure to replay: summary and manifest only
            Dataset.from_list(rows).save_to_disk(str(tmp / "comparison"))
        write_json_atomic(tmp / "summary.json", summary)
        write_manifest(tmp, key, "reprompt_compare", {"n": len(records)})


def format_comparison(summary: dict[str, Any]) -> str:
    many = len({r["source"] for r in summary["results"]}) > 1
    return "; ".join(f"{r['source'] + ' ' if many else ''}{r['arm']} @T={r['retry_temperature']:g} "
                     f"{r['reprompt_success_rate']:.3f} ({r['fixed']}/{r['wrong_first']})" for r in summary["results"])


def run_reprompt(script_args: RepromptScriptArguments, training_args: Any, model_args: Any) -> Path:
    """SFT of the Reprompt Agent on the kept hints, then its hint quality and the reprompt comparison."""
    from datasets import load_from_disk
    from trl import SFTTrainer

    from ..artifacts import is_fresh, write_json_atomic, write_manifest
    from ..loop import EmptyRepromptAgent, TeacherRepromptAgent
    from ..models import load_model
    from ..teachers import RuleTeacher
    from .sft import _train_key, train_resumable

    out = Path(training_args.output_dir)
    key = {"script": script_args, "model": model_args, "train": _train_key(training_args)}
    if is_fresh(out, key):
        logger.info("reprompt: %s is up to date, skipping", out)
        return out
    if not Path(script_args.hints).exists():
        raise FileNotFoundError(f"reprompt: hints={script_args.hints!r} does not exist; run `rulealign hints` first")
    train = load_from_disk(script_args.hints)["train"]
    if len(train) == 0:
        raise ValueError(f"reprompt: {script_args.hints} holds no kept hints (the STaR filter kept none); see its "
                         "card. The action agent cannot use hints zero-shot; consider traces.hinted_fraction.")
    train = train.select_columns(["prompt", "completion"])
    model, tok = load_model(model_args)
    trainer = SFTTrainer(model=model, args=training_args, train_dataset=train, processing_class=tok)
    _, seconds = train_resumable(trainer, tok, training_args, "reprompt")
    extra: dict[str, Any] = {"train_seconds": round(seconds, 1), "train_rows": len(train),
                             "log_history": trainer.state.log_history}
    if trainer.is_world_process_zero():
        held = load_from_disk(script_args.profile)["heldout"].to_list()
        from ..agents import TransformersBackend

        distilled = ModelRepromptAgent(TransformersBackend(trainer.model.eval(), tok, max_new_tokens=48,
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
