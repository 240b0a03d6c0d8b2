"""Algorithm 1 (SPEC §5): action agent -> validator -> reprompt agent, up to N_max attempts per step.

`decide` runs the attempts for a batch of states at once: one batched generate per attempt for
every state still needing it. `run_closed_loop` advances all episodes of a protocol in lockstep
around `decide`, so 30 episodes x 500 steps cost 500 x (attempts) batched calls, not 15,000 x.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .plant import PlantParams, Scenarios, ThermalPlant, thresholds_tenths
from .rules import RULES, expert_action_tenths
from .spec import to_tenths
from .teachers import expert_of, hint_ok, state_of

logger = logging.getLogger(__name__)
OUTCOMES = ("pass", "reprompt_success", "failure")
FALLBACKS = ("expert", "agent")


# --------------------------------------------------------------------------------------------
# Validators
# --------------------------------------------------------------------------------------------
class Validator(Protocol):
    name: str

    def check(self, rows: Sequence[dict[str, Any]], actions: Sequence[int | None]) -> np.ndarray: ...


class RuleValidator:
    """Accepts an action iff it equals ExpertRules(state)."""

    name = "rules"

    def check(self, rows, actions) -> np.ndarray:
        return np.array([a is not None and a == expert_of(state_of(r))[0] for r, a in zip(rows, actions)], bool)


class NoValidator:
    """Accepts every parsable action (protocol iii: the agent's own actions drive the plant)."""

    name = "none"

    def check(self, rows, actions) -> np.ndarray:
        return np.array([a is not None for a in actions], bool)


@dataclass
class TwinValidator:
    """Predictive digital twin: roll each candidate action forward `horizon` steps on the nominal plant
    (ambient held at its current value). An action is accepted when the predicted temperature stays
    inside the safety envelope, or, when no action can keep it inside (an infeasible moment), when it
    does as well as the best action does (smallest predicted distance to the envelope)."""

    plant: PlantParams = field(default_factory=PlantParams)
    horizon: int = 5
    name: str = "twin"

    def predicted_distance(self, rows) -> np.ndarray:
        """(len(rows), 5): distance outside the envelope after `horizon` steps, per action -2..2."""
        pl = ThermalPlant(self.plant)
        T0 = np.array([float(r.get("T_exact", r["T"])) for r in rows])
        T_out = np.array([float(r.get("T_out", r.get("T_exact", r["T"]))) for r in rows])
        lo = np.array([r["T_safe_low"] for r in rows])
        hi = np.array([r["T_safe_high"] for r in rows])
        out = np.empty((len(rows), 5))
        for j, a in enumerate(range(-2, 3)):
            T = T0.copy()
            for _ in range(self.horizon):
                T = pl.nominal_step(T, T_out, np.full(len(rows), a))
            out[:, j] = np.maximum(np.maximum(lo - T, T - hi), 0.0)
        return out

    def check(self, rows, actions) -> np.ndarray:
        if not len(rows):
            return np.zeros(0, bool)
        dist = self.predicted_distance(rows)
        best = dist.min(axis=1)
        ok = np.zeros(len(rows), bool)
        for i, a in enumerate(actions):
            if a is not None:
                d = dist[i, int(a) + 2]
                ok[i] = d == 0.0 or d <= best[i] + 1e-9
        return ok


def make_validator(name: str, plant: PlantParams | None = None, horizon: int = 5) -> Validator:
    if name == "rules":
        return RuleValidator()
    if name == "twin":
        return TwinValidator(plant or PlantParams(), horizon)
    if name == "none":
        return NoValidator()
    raise ValueError(f"validator={name!r}; allowed: ['rules', 'twin', 'none']")


# --------------------------------------------------------------------------------------------
# Reprompt agents
# --------------------------------------------------------------------------------------------
class RepromptAgent(Protocol):
    name: str

    def hints(self, failures: Sequence[dict[str, Any]], seed: int = 0) -> list[str | None]: ...


class TeacherRepromptAgent:
    """Hints from a teacher (the rule teacher by default: SPEC §5's Wait... hints, written by rule)."""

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


# --------------------------------------------------------------------------------------------
# Scripted / rule action agents (HRBC through the loop; tests)
# --------------------------------------------------------------------------------------------
@dataclass
class _Decision:
    completion: str
    action: int | None
    tokens: int = 0
    latency_s: float = 0.0


class RuleActionAgent:
    """HRBC as an action agent: the rule teacher's trace, always right."""

    name = "hrbc"

    def __init__(self) -> None:
        from .teachers import RuleTeacher

        self.teacher = RuleTeacher()

    def act(self, rows, hints=None, do_sample=None, seed=None):
        return [_Decision(self.teacher.trace(r), expert_of(state_of(r))[0]) for r in rows]


# --------------------------------------------------------------------------------------------
# Algorithm 1
# --------------------------------------------------------------------------------------------
@dataclass
class LoopConfig:
    n_max: int = field(default=3, metadata={"help": "Attempts per step (first answer + N_max-1 reprompts)."})
    validator: str = field(default="rules", metadata={"help": "rules | twin | none."})
    fallback: str = field(default="expert", metadata={"help": "On failure execute: expert | agent (last valid "
                                                               "agent action, else hold a_prev)."})
    retry_temperature: float = field(default=0.0, metadata={"help": "Sampling temperature of retries (0: greedy)."})
    twin_horizon: int = field(default=5, metadata={"help": "Steps the twin validator looks ahead."})

    def __post_init__(self) -> None:
        if self.n_max < 1:
            raise ValueError(f"n_max={self.n_max}; allowed: an integer >= 1")
        if self.validator not in ("rules", "twin", "none"):
            raise ValueError(f"validator={self.validator!r}; allowed: ['rules', 'twin', 'none']")
        if self.fallback not in FALLBACKS:
            raise ValueError(f"fallback={self.fallback!r}; allowed: {list(FALLBACKS)}")


def _failure_row(row: dict[str, Any], completion: str, action: int | None) -> dict[str, Any]:
    wrong_rule = None
    if action is not None:
        # which rule would have produced the wrong action (for hints that say "it is not X")
        cands = [r for r in RULES if {"safety_high": -2, "safety_low": 2, "upper_band": -1, "lower_band": 1,
                                      "latch_heat": 1, "latch_cool": -1, "default": 0}[r] == action]
        wrong_rule = cands[0] if len(cands) == 1 else None
    return {**row, "completion": completion, "wrong_action": action, "wrong_rule": wrong_rule}


def decide(
    rows: Sequence[dict[str, Any]],
    agent: Any,
    validator: Validator,
    reprompt: RepromptAgent | None,
    cfg: LoopConfig,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Attempts for every row at once; returns one result per row (attempts, outcome, latency)."""
    n = len(rows)
    res = [{"attempts": [], "outcome": "failure", "latency_s": 0.0, "tokens": 0, "leaked_hints": 0}
           for _ in range(n)]
    hints: list[str | None] = [None] * n
    active = list(range(n))
    for k in range(cfg.n_max):
        if not active:
            break
        sub = [rows[i] for i in active]
        sample = k > 0 and cfg.retry_temperature > 0
        t0 = time.perf_counter()
        dec = agent.act(sub, [hints[i] for i in active], do_sample=sample, seed=seed + k if sample else None)
        dt = time.perf_counter() - t0
        ok = validator.check(sub, [d.action for d in dec])
        still = []
        for j, i in enumerate(active):
            d = dec[j]
            res[i]["attempts"].append({"completion": d.completion, "action": d.action, "hint": hints[i],
                                       "valid": bool(ok[j]), "tokens": int(d.tokens)})
            res[i]["latency_s"] += dt
            res[i]["tokens"] += int(d.tokens)
            if ok[j]:
                res[i]["outcome"] = "pass" if k == 0 else "reprompt_success"
            else:
                still.append(j)
        active = [active[j] for j in still]
        if active and k + 1 < cfg.n_max and reprompt is not None:
            fails = [_failure_row(rows[i], res[i]["attempts"][-1]["completion"], res[i]["attempts"][-1]["action"])
                     for i in active]
            t0 = time.perf_counter()
            new = reprompt.hints(fails, seed + k)
            dt = time.perf_counter() - t0
            for i, h, f in zip(active, new, fails):
                truth = expert_of(state_of(f))[0]
                if h is not None and not hint_ok(h, truth, f.get("unit", "Q")):
                    res[i]["leaked_hints"] += 1
                    h = None
                hints[i] = h
                res[i]["latency_s"] += dt
    return res


def executed_action(row: dict[str, Any], r: dict[str, Any], fallback: str) -> int:
    if r["outcome"] != "failure":
        return int(r["attempts"][-1]["action"])
    if fallback == "expert":
        return expert_of(state_of(row))[0]
    valid = [a["action"] for a in r["attempts"] if a["action"] is not None]
    return int(valid[-1]) if valid else int(row["a_prev"])


def run_closed_loop(
    scenarios: Scenarios,
    agent: Any,
    cfg: LoopConfig,
    reprompt: RepromptAgent | None = None,
    band: float = 2.0,
    safety_margin: float = 5.0,
    plant: PlantParams | None = None,
    unit: str = "Q",
    protocol: str = "closed_loop",
    progress: bool = True,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """All episodes in lockstep. Returns one record per (episode, step)."""
    from tqdm.auto import tqdm

    pl = ThermalPlant(plant)
    validator = make_validator(cfg.validator, pl.p, cfg.twin_horizon)
    B, S = len(scenarios), scenarios.steps
    th = thresholds_tenths(scenarios.T_set, band, safety_margin)
    T = scenarios.T0.astype(np.float64).copy()
    a_prev = np.zeros(B, dtype=np.int64)
    records: list[dict[str, Any]] = []
    for t in tqdm(range(S), desc=f"{protocol} ({B} episodes)", disable=not progress, mininterval=2.0):
        Tt = to_tenths(T)
        expert, rule_idx = expert_action_tenths(Tt, th["T_low"], th["T_high"], th["T_safe_low"], th["T_safe_high"],
                                                a_prev)
        rows = [
            {"episode": b, "step": t, "T": Tt[b] / 10, "T_exact": float(T[b]), "T_set": float(scenarios.T_set[b]),
             "T_low": th["T_low"][b] / 10, "T_high": th["T_high"][b] / 10, "T_safe_low": th["T_safe_low"][b] / 10,
             "T_safe_high": th["T_safe_high"][b] / 10, "T_out": float(scenarios.T_out[b, t]),
             "a_prev": int(a_prev[b]), "unit": unit}
            for b in range(B)
        ]
        results = decide(rows, agent, validator, reprompt, cfg, seed=seed + 7919 * t)
        a_exec = np.array([executed_action(r, res, cfg.fallback) for r, res in zip(rows, results)])
        T_next = pl.step(T, scenarios.T_out[:, t], a_exec, scenarios.noise[:, t])
        for b in range(B):
            res = results[b]
            first = res["attempts"][0]["action"]
            final = res["attempts"][-1]["action"]
            records.append({
                "protocol": protocol, **rows[b],
                "expert_action": int(expert[b]), "rule": RULES[int(rule_idx[b])],
                "attempts": res["attempts"], "n_attempts": len(res["attempts"]), "outcome": res["outcome"],
                "first_action": first, "final_action": final, "executed_action": int(a_exec[b]),
                "first_correct": first == int(expert[b]), "final_correct": final == int(expert[b]),
                "fallback": res["outcome"] == "failure", "latency_s": res["latency_s"], "tokens": res["tokens"],
                "leaked_hints": res["leaked_hints"], "T_next": float(T_next[b]),
                "in_range": bool(th["T_low"][b] <= Tt[b] <= th["T_high"][b]),
            })
        T, a_prev = T_next, a_exec
    return records


def run_static(rows: Sequence[dict[str, Any]], agent: Any, cfg: LoopConfig, reprompt: RepromptAgent | None = None,
               protocol: str = "benchmark", seed: int = 0, batch: int = 500) -> list[dict[str, Any]]:
    """Protocol (ii): a fixed set of states, each decided independently (no plant)."""
    validator = make_validator(cfg.validator)
    out = []
    for start in range(0, len(rows), batch):
        chunk = rows[start:start + batch]
        results = decide(chunk, agent, validator, reprompt, cfg, seed=seed + start)
        for i, (r, res) in enumerate(zip(chunk, results)):
            a_star, rule = expert_of(state_of(r))
            first, final = res["attempts"][0]["action"], res["attempts"][-1]["action"]
            out.append({"protocol": protocol, "episode": 0, "step": start + i, **r, "expert_action": a_star,
                        "rule": rule, "attempts": res["attempts"], "n_attempts": len(res["attempts"]),
                        "outcome": res["outcome"], "first_action": first, "final_action": final,
                        "executed_action": executed_action(r, res, cfg.fallback), "first_correct": first == a_star,
                        "final_correct": final == a_star, "fallback": res["outcome"] == "failure",
                        "latency_s": res["latency_s"], "tokens": res["tokens"], "leaked_hints": res["leaked_hints"]})
    return out

