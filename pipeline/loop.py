"""Algorithm 1 (docs/method.md §5): action agent -> validator -> reprompt agent, up to N_max attempts per step.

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

from .agents import Decision
from .plant import PlantParams, Scenarios, ThermalPlant
from .records import step_record
from .reprompting import RepromptAgent, failure_record
from .rules import RULES, expert_action_tenths
from .spec import thresholds_tenths, to_tenths
from .states import expert_of, state_of
from .teachers import hint_ok

logger = logging.getLogger(__name__)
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
# Scripted / rule action agents (HRBC through the loop; tests)
# --------------------------------------------------------------------------------------------
class RuleActionAgent:
    """HRBC as an action agent: the rule teacher's trace, always right."""

    name = "hrbc"

    def __init__(self) -> None:
        from .teachers import RuleTeacher

        self.teacher = RuleTeacher()

    def act(self, rows, hints=None, do_sample=None, seed=None):
        return [Decision(self.teacher.trace(r), expert_of(state_of(r))[0], 0, 0.0) for r in rows]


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
    res = [{"attempts": [], "outcome": "failure", "latency_s": 0.0, "tokens": 0, "leaked_hints": 0, "cached": False}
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
            res[i]["attempts"].append({"completion": d.completion, "agent_action": d.action, "hint": hints[i],
                                       "valid": bool(ok[j]), "tokens": int(d.tokens)})
            cached = bool(getattr(d, "cached", False))
            # a cached answer costs what its producing call cost, not this call's (near-zero) wall time
            res[i]["latency_s"] += d.latency_s if cached else dt
            res[i]["cached"] |= cached and k == 0
            res[i]["tokens"] += int(d.tokens)
            if ok[j]:
                res[i]["outcome"] = "pass" if k == 0 else "reprompt_success"
            else:
                still.append(j)
        active = [active[j] for j in still]
        if active and k + 1 < cfg.n_max and reprompt is not None:
            fails = [failure_record(rows[i], res[i]["attempts"][-1]["completion"],
                                    res[i]["attempts"][-1]["agent_action"]) for i in active]
            t0 = time.perf_counter()
            new = reprompt.hints(fails, seed + k)
            dt = time.perf_counter() - t0
            for i, h, f in zip(active, new, fails):
                if h is not None and not hint_ok(h, f["expert_action"], f.get("unit", "Q")):
                    res[i]["leaked_hints"] += 1
                    h = None
                hints[i] = h
                res[i]["latency_s"] += dt
    return res


def executed_action(row: dict[str, Any], r: dict[str, Any], fallback: str) -> int:
    if r["outcome"] != "failure":
        return int(r["attempts"][-1]["agent_action"])
    if fallback == "expert":
        return expert_of(state_of(row))[0]
    valid = [a["agent_action"] for a in r["attempts"] if a["agent_action"] is not None]
    return int(valid[-1]) if valid else int(row["a_prev"])


def step_seed(seed: int, t: int) -> int:
    """Sampling seed of step t's retries (a fixed stride keeps every step's draws apart)."""
    return seed + 7919 * t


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
    scenario_sets: Sequence[str] | str | None = None,
) -> list[dict[str, Any]]:
    """All episodes in lockstep. Returns one step record (`pipeline.records`) per (episode, step);
    `scenario_sets` names each episode's scenario set (one name for all, or one per episode)."""
    from tqdm.auto import tqdm

    pl = ThermalPlant(plant)
    validator = make_validator(cfg.validator, pl.p, cfg.twin_horizon)
    B, S = len(scenarios), scenarios.steps
    sets = [scenario_sets] * B if scenario_sets is None or isinstance(scenario_sets, str) else list(scenario_sets)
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
        results = decide(rows, agent, validator, reprompt, cfg, seed=step_seed(seed, t))
        a_exec = np.array([executed_action(r, res, cfg.fallback) for r, res in zip(rows, results)])
        T_next = pl.step(T, scenarios.T_out[:, t], a_exec, scenarios.noise[:, t])
        for b in range(B):
            records.append(step_record(protocol, sets[b], b, t, rows[b], int(expert[b]), RULES[int(rule_idx[b])],
                                       results[b], int(a_exec[b]), float(T_next[b]),
                                       bool(th["T_low"][b] <= Tt[b] <= th["T_high"][b]), batch_size=B))
        T, a_prev = T_next, a_exec
    return records


def run_static(rows: Sequence[dict[str, Any]], agent: Any, cfg: LoopConfig, reprompt: RepromptAgent | None = None,
               protocol: str = "benchmark", seed: int = 0, batch: int = 500,
               scenario_sets: Sequence[str | None] | None = None) -> list[dict[str, Any]]:
    """Protocol (ii) and the generalization families: fixed states, each decided independently (no plant)."""
    validator = make_validator(cfg.validator)
    out = []
    for start in range(0, len(rows), batch):
        chunk = rows[start:start + batch]
        results = decide(chunk, agent, validator, reprompt, cfg, seed=seed + start)
        for i, (r, res) in enumerate(zip(chunk, results)):
            a_star, rule = expert_of(state_of(r))
            out.append(step_record(protocol, scenario_sets[start + i] if scenario_sets else None, 0, start + i, r,
                                   a_star, rule, res, executed_action(r, res, cfg.fallback),
                                   batch_size=len(chunk)))
    return out
