"""The generalization protocol: greedy first answers on the held-out families of the supported spec range
(`data/generalization`), per family. A checkpoint whose own stage already scored these states the same way is not
asked again: its saved decisions make the records."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from ..loop import run_static

logger = logging.getLogger(__name__)


def runs(cfg: Any, spec: str) -> list[tuple[str, dict[str, Any]]]:
    return [("generalization", {"validator": "rules", "fallback": "expert", "unit": "Q", "reprompt": "none",
                                "n_max": 1})]


def data_files(cfg: Any) -> list[Any]:
    from ..data import eval_set_file

    return [eval_set_file(f"generalization/{fam}") for fam in cfg.families]


def records(run: str, spec: str, agent: Any, loop_cfg: Any, reprompt: Any, cfg: Any,
            ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    recs, source = _records(spec, agent, loop_cfg, reprompt, cfg)
    return recs, {"decisions_from": source}


def _records(spec: str, agent: Any, loop_cfg: Any, reprompt: Any, cfg: Any,
             ) -> tuple[list[dict[str, Any]], str | None]:
    """Greedy first answers per family, and where they came from (None: generated now). A local checkpoint whose
    own stage saved its decisions on these very states, scored the same way, is not asked again (with
    decision_cache): its records are built from those decisions, marked cached."""
    from ..data import load_eval_set
    from ..heldout import FAMILY_DECISIONS, saved_family_decisions
    from ..records import step_record

    saved = None
    if Path(spec).is_dir() and cfg.decision_cache:
        saved = saved_family_decisions(spec, list(cfg.families), cfg.family_n, cfg.prompt_style, cfg.max_new_tokens)
    if saved is None:
        rows, names = [], []
        for fam in cfg.families:
            part = load_eval_set(f"generalization/{fam}")[: cfg.family_n]
            rows += part
            names += [fam] * len(part)
        return run_static(rows, agent, loop_cfg, reprompt, protocol="generalization", seed=cfg.seed,
                          scenario_sets=names), None
    logger.info("evaluate: generalization of %s from its stage's saved decisions (%s)", spec, FAMILY_DECISIONS)
    records, i = [], 0
    for fam in cfg.families:
        for r in saved[fam]:
            a = r["agent_action"]
            ok = a is not None and a == r["expert_action"]
            res = {"attempts": [{"completion": r["completion"], "agent_action": a, "hint": None, "valid": ok,
                                 "tokens": int(r["tokens"])}],
                   "outcome": "pass" if ok else "failure", "latency_s": float(r.get("latency_s", 0.0)),
                   "tokens": int(r["tokens"]), "leaked_hints": 0, "cached": True}
            a_star = r["expert_action"]
            executed = a if ok else a_star  # expert fallback, as the generated run does
            records.append(step_record("generalization", fam, 0, i, r, a_star, r["rule"], res, executed,
                                       batch_size=int(r.get("batch_size", 1))))
            i += 1
    return records, str(Path(spec) / FAMILY_DECISIONS)
