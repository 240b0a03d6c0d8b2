"""Reprompting (docs/method.md §5): failure records, the reprompt agents, and their comparison.

- A failure record is one wrong answer of the action agent: the state, the completion, the wrong
  action, the expert action, its rule, and the rule the wrong action points at. The loop, the error
  profile and the comparisons all build it with `failure_record`.
- Reprompt agents write a `Wait...` hint for a failure: a teacher (the rule teacher, an API model),
  the distilled model (`ModelRepromptAgent`), or nobody (`EmptyRepromptAgent`: a plain retry).
- `compare_reprompters` replays the same recorded wrong answers with every reprompt agent, greedy and
  sampled, and keeps per-failure records from which `summarize_comparison` recomputes the rates.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .rules import rule_of_action
from .states import STATE_KEYS, expert_of_row
from .teachers import hint_ok
from .text import HINT_PREFIX, INVALID_ACTION, compact_state_text

AUDIT_HEADER = "audit"
FAILURE_COLUMNS = (*STATE_KEYS, "completion", "wrong_action", "expert_action", "rule", "wrong_rule", "source")


def reprompt_prompt(f: dict[str, Any]) -> list[dict[str, str]]:
    """What the Reprompt Agent reads: the state and the action agent's wrong completion."""
    return [{"role": "user", "content": f"{AUDIT_HEADER} {compact_state_text(f)}\nagent:\n{f.get('completion') or ''}"}]


def failure_record(row: dict[str, Any], completion: str, action: int | None, source: str = "") -> dict[str, Any]:
    """The record of one rejected answer (state, completion, wrong action, truth, rule, likely wrong rule)."""
    a_star, rule = expert_of_row(row)
    return {**{k: row[k] for k in STATE_KEYS if k in row}, "completion": completion, "wrong_action": action,
            "expert_action": a_star, "rule": rule, "wrong_rule": rule_of_action(action), "source": source}


def wrong_answers(rows: Sequence[dict[str, Any]], completions: Sequence[str], actions: Sequence[int | None],
                  source: str) -> list[dict[str, Any]]:
    """Failure records of the answers that differ from the expert's."""
    records = (failure_record(r, c, a, source) for r, c, a in zip(rows, completions, actions))
    return [f for f in records if f["wrong_action"] != f["expert_action"]]


def wrong_decisions(rows: Sequence[dict[str, Any]], decisions: Sequence[Any], source: str) -> list[dict[str, Any]]:
    return wrong_answers(rows, [d.completion for d in decisions], [d.action for d in decisions], source)


def first_attempt_failures(records: Sequence[dict[str, Any]], source: str) -> list[dict[str, Any]]:
    """Failure records of the wrong first answers in per-step records (closed loop or benchmark)."""
    return wrong_answers(records, [r["attempts"][0]["completion"] for r in records],
                         [r["attempts"][0]["agent_action"] for r in records], source)


# --------------------------------------------------------------------------------------------
# Reprompt agents
# --------------------------------------------------------------------------------------------
class RepromptAgent(Protocol):
    name: str

    def hints(self, failures: Sequence[dict[str, Any]], seed: int = 0) -> list[str | None]: ...


class TeacherRepromptAgent:
    """Hints from a teacher (the rule teacher by default: docs/method.md §5's Wait... hints, written by rule)."""

    def __init__(self, teacher: Any) -> None:
        self.teacher = teacher
        self.name = f"teacher:{teacher.name}"

    def hints(self, failures, seed: int = 0):
        return self.teacher.hints(failures, seed)


class EmptyRepromptAgent:
    """Plain retry: no hint, the same prompt asked again."""

    name = "empty"

    def hints(self, failures, seed: int = 0):
        return [None] * len(failures)


class ModelRepromptAgent:
    """A trained Reprompt Agent: LM(state, wrong completion) -> hint."""

    def __init__(self, backend: Any) -> None:
        self.backend = backend
        self.name = f"model:{backend.name}"

    @classmethod
    def from_path(cls, path: str, device: str | None = None, **kw: Any) -> ModelRepromptAgent:
        from .agents import TransformersBackend

        return cls(TransformersBackend.from_path(path, device, max_new_tokens=reprompt_max_new_tokens(path), **kw))

    def hints(self, failures, seed: int = 0) -> list[str | None]:
        gens = self.backend.generate([reprompt_prompt(f) for f in failures], do_sample=False)
        return [hint_of(g.text) for g in gens]


# a hint is ~25 tokens; an agent trained with `hints.reasoning` writes the rules' lines (~50) before it
HINT_MAX_NEW_TOKENS, REASONED_HINT_MAX_NEW_TOKENS = 48, 128
REPROMPT_AGENT_FILE = "reprompt_agent.json"  # beside a distilled Reprompt Agent: {"reasoning", "max_new_tokens"}


def reprompt_max_new_tokens(path: str | Path) -> int:
    """The completion budget a distilled Reprompt Agent was trained for (its REPROMPT_AGENT_FILE; 48 without)."""
    import json

    f = Path(path) / REPROMPT_AGENT_FILE
    return int(json.loads(f.read_text())["max_new_tokens"]) if f.is_file() else HINT_MAX_NEW_TOKENS


def hint_of(text: str) -> str | None:
    """The hint in a Reprompt Agent's output: what follows its reasoning (`</think>`), or all of it."""
    head, sep, tail = text.rpartition("</think>")
    return (tail if sep else text).strip() or None


def hint_quality(agent: ModelRepromptAgent, failures: list[dict[str, Any]]) -> dict[str, float]:
    hints = agent.hints(failures)
    starts = [bool(h) and h.startswith(HINT_PREFIX) for h in hints]
    leaks = [bool(h) and not hint_ok(h, f["expert_action"], f["unit"]) and h.startswith(HINT_PREFIX)
             for h, f in zip(hints, failures)]
    return {"n": len(failures), "starts_with_wait": float(np.mean(starts)) if hints else float("nan"),
            "leak_rate": float(np.mean(leaks)) if hints else float("nan")}


def make_reprompt(spec: str, device: str | None = None, batch_size: int = 256) -> Any:
    """A reprompt agent by name: 'rule', 'empty', 'none' (no retry), 'api', or a checkpoint path."""
    from .api_teacher import APITeacher, APITeacherConfig
    from .teachers import RuleTeacher

    if spec == "rule":
        return TeacherRepromptAgent(RuleTeacher())
    if spec == "empty":
        return EmptyRepromptAgent()
    if spec == "none":
        return None
    if spec == "api":
        return TeacherRepromptAgent(APITeacher(APITeacherConfig()))
    if Path(spec).exists():
        return ModelRepromptAgent.from_path(spec, device, batch_size=batch_size)
    raise ValueError(f"reprompt={spec!r}; allowed: 'rule', 'empty', 'none', 'api', or a checkpoint path")


# --------------------------------------------------------------------------------------------
# The comparison of reprompt agents on the same recorded failures
# --------------------------------------------------------------------------------------------
def arm_name(spec: str, specs: list[str]) -> str:
    fixed = {"rule": "rule_teacher", "empty": "empty", "api": "api_teacher"}
    if spec in fixed:
        return fixed[spec]
    paths = [s for s in specs if s not in fixed]
    return "distilled" if len(paths) == 1 else f"distilled:{Path(spec).name}"


def compare_reprompters(action_model: str | Any, reprompters: dict[str, Any], failures: list[dict[str, Any]],
                        n_max: int = 3, retry_temperatures: Sequence[float] = (0.0,), batch_size: int = 256,
                        device: str | None = None, source: str = "heldout",
                        ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Reprompt success rate per reprompt agent and retry temperature, in one run.

    Each recorded failure (its wrong completion is attempt 1) gets up to n_max - 1 retries, each after a
    hint written for the latest wrong answer. Every arm sees the same failures and, when sampled, the same
    seeds. Returns (summary, per-failure records); the summary is recomputable from the records
    (`summarize_comparison`)."""
    from .agents import ActionAgent, TransformersBackend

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
                    fails = [failure_record(rows[i], last[i][0], last[i][1]) for i in todo]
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

    from .artifacts import atomic_dir, write_json_atomic, write_manifest

    with atomic_dir(folder, "reprompt_compare") as tmp:
        rows = [{**r, "hints": [h or "" for h in r["hints"]],
                 "actions": [INVALID_ACTION if a is None else int(a) for a in r["actions"]]} for r in records]
        if rows:  # no failure to replay: summary and manifest only
            Dataset.from_list(rows).save_to_disk(str(tmp / "comparison"))
        write_json_atomic(tmp / "summary.json", summary)
        write_manifest(tmp, key, "reprompt_compare", {"n": len(records)})


def format_comparison(summary: dict[str, Any]) -> str:
    many = len({r["source"] for r in summary["results"]}) > 1
    return "; ".join(f"{r['source'] + ' ' if many else ''}{r['arm']} @T={r['retry_temperature']:g} "
                     f"{r['reprompt_success_rate']:.3f} ({r['fixed']}/{r['wrong_first']})" for r in summary["results"])


