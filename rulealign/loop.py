"""Algorithm 1 (docs/method.md §5): action agent -> validator -> reprompt agent, up to N_max attempts per step.

`decide` runs the attempts for a batch of states at once: one batched generate per attempt for
every state still needing it. `run_closed_loop` advances all episodes of a protocol in lockstep
around `decide`, so 30 episodes x 500 steps cost 500 x (attempts) batched calls, not 15,000 x.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .agents import Decision
from .plants.base import Plant
from .plants.thermal import PlantParams, ThermalPlant, ThermalZones
from .records import step_record
from .reprompting import RepromptAgent, failure_record
from .rules import RULES, expert_action_tenths
from .scenarios import Scenarios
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


def make_validator(name: str, plant: Plant | None = None, horizon: int = 5) -> Validator:
    """The validator `name` for `plant` (None: the thermal zones of the paper): the twin rolls the plant's nominal
    model (`plant.twin`) forward and is refused on a plant that has none."""
    if name == "rules":
        return RuleValidator()
    if name == "twin":
        twin = PlantParams() if plant is None else plant.twin
        if twin is None:
            raise ValueError(f"validator='twin' needs a plant with a nominal thermal model; plant={plant.name!r} has "
                             "none; allowed here: ['rules', 'none']")
        return TwinValidator(twin, horizon)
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
    return decide_parts([(rows, validator, reprompt, cfg)], agent, seed)[0]


def _new_result() -> dict[str, Any]:
    return {"attempts": [], "outcome": "failure", "latency_s": 0.0, "tokens": 0, "leaked_hints": 0, "cached": False}


@contextmanager
def _sampling_temperature(agent: Any, temperature: float):
    """Sample at `temperature` (the backend's own setting is restored after)."""
    backend = getattr(agent, "backend", None)
    old = getattr(backend, "temperature", None)
    if old is None or temperature <= 0:
        yield
        return
    backend.temperature = float(temperature)
    try:
        yield
    finally:
        backend.temperature = old


def decide_parts(
    parts: Sequence[tuple[Sequence[dict[str, Any]], Validator, RepromptAgent | None, LoopConfig]],
    agent: Any,
    seed: int = 0,
) -> list[list[dict[str, Any]]]:
    """Algorithm 1 for several groups of rows at once, each with its own validator, reprompt agent and loop
    settings (the runs of one lockstep pool). Attempt k of every row still needing one goes into one batched
    `agent.act` per retry temperature, and the hints of every row with the same reprompt agent into one batched
    `hints` call; a row's latency is the wall time of the calls it took part in. First attempts are greedy;
    retries sample at the part's `retry_temperature` (0: greedy)."""
    res = [[_new_result() for _ in rows] for rows, *_ in parts]
    hints: list[list[str | None]] = [[None] * len(rows) for rows, *_ in parts]
    active = [(p, i) for p, (rows, *_) in enumerate(parts) for i in range(len(rows))]
    for k in range(max((c.n_max for *_, c in parts), default=0)):
        if not active:
            break
        by_temp: dict[float, list[tuple[int, int]]] = {}
        for p, i in active:
            by_temp.setdefault(parts[p][3].retry_temperature if k > 0 else 0.0, []).append((p, i))
        failed: list[tuple[int, int]] = []
        for temp, items in by_temp.items():
            sub = [parts[p][0][i] for p, i in items]
            sample = temp > 0
            t0 = time.perf_counter()
            with _sampling_temperature(agent, temp):
                dec = agent.act(sub, [hints[p][i] for p, i in items], do_sample=sample,
                                seed=seed + k if sample else None)
            dt = time.perf_counter() - t0
            ok = np.zeros(len(items), bool)
            for p in sorted({p for p, _ in items}):  # each part's own validator
                js = [j for j, (q, _) in enumerate(items) if q == p]
                ok[js] = parts[p][1].check([sub[j] for j in js], [dec[j].action for j in js])
            for j, (p, i) in enumerate(items):
                d, r = dec[j], res[p][i]
                r["attempts"].append({"completion": d.completion, "agent_action": d.action, "hint": hints[p][i],
                                      "valid": bool(ok[j]), "tokens": int(d.tokens)})
                cached = bool(getattr(d, "cached", False))
                # a cached answer costs what its producing call cost, not this call's (near-zero) wall time
                r["latency_s"] += d.latency_s if cached else dt
                r["cached"] |= cached and k == 0
                r["tokens"] += int(d.tokens)
                if ok[j]:
                    r["outcome"] = "pass" if k == 0 else "reprompt_success"
                elif k + 1 < parts[p][3].n_max:
                    failed.append((p, i))
        active = failed
        by_agent: dict[int, list[tuple[int, int]]] = {}
        for p, i in active:
            if parts[p][2] is not None:
                by_agent.setdefault(id(parts[p][2]), []).append((p, i))
        for items in by_agent.values():
            rp = parts[items[0][0]][2]
            fails = [failure_record(parts[p][0][i], res[p][i]["attempts"][-1]["completion"],
                                    res[p][i]["attempts"][-1]["agent_action"]) for p, i in items]
            t0 = time.perf_counter()
            new = rp.hints(fails, seed + k)
            dt = time.perf_counter() - t0
            for (p, i), h, f in zip(items, new, fails):
                if h is not None and not hint_ok(h, f["expert_action"], f.get("unit", "Q")):
                    res[p][i]["leaked_hints"] += 1
                    h = None
                hints[p][i] = h
                res[p][i]["latency_s"] += dt
    return res


def executed_action(row: dict[str, Any], r: dict[str, Any], fallback: str) -> int:
    if r["outcome"] != "failure":
        return int(r["attempts"][-1]["agent_action"])
    if fallback == "expert":
        return expert_of(state_of(row))[0]
    valid = [a["agent_action"] for a in r["attempts"] if a["agent_action"] is not None]
    return int(valid[-1]) if valid else int(row["a_prev"])


def state_rows(t: int, T: np.ndarray, T_set: np.ndarray, th: dict[str, np.ndarray], ambient: np.ndarray,
               a_prev: np.ndarray, unit: str) -> list[dict[str, Any]]:
    """The state of every episode at step t as the agent is shown it (one decimal) plus the exact reading."""
    Tt = to_tenths(T)
    return [{"episode": b, "step": t, "T": Tt[b] / 10, "T_exact": float(T[b]), "T_set": float(T_set[b]),
             "T_low": th["T_low"][b] / 10, "T_high": th["T_high"][b] / 10,
             "T_safe_low": th["T_safe_low"][b] / 10, "T_safe_high": th["T_safe_high"][b] / 10,
             "T_out": float(ambient[b]), "a_prev": int(a_prev[b]), "unit": unit} for b in range(len(T))]


def apply_step(plant: Plant, protocol: str, sets: Sequence[str | None], t: int, T: np.ndarray,
               th: dict[str, np.ndarray], a_prev: np.ndarray, rows: Sequence[dict[str, Any]],
               results: Sequence[dict[str, Any]], fallback: str, batch_size: int = 1,
               executed: Sequence[int | None] | None = None,
               ) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """Carry out one decided step of a batch of episodes on `plant`: the executed actions (Algorithm 1's fallback
    on a failure), the plant's next readings and one record per episode (the expert's action and rule on the shown
    state beside). Shared by the lockstep evaluator and `rulealign control`; `executed` overrides the executed
    action of an episode where it is not None (live control's action when the agent missed its deadline).
    Returns (T_next, a_exec, records)."""
    Tt = to_tenths(T)
    expert, rule_idx = expert_action_tenths(Tt, th["T_low"], th["T_high"], th["T_safe_low"], th["T_safe_high"],
                                            a_prev)
    a_exec = np.array([executed_action(r, res, fallback) if executed is None or executed[b] is None
                       else int(executed[b]) for b, (r, res) in enumerate(zip(rows, results))])
    T_next = np.asarray(plant.step(a_exec), dtype=np.float64)
    u = plant.actuator
    recs = [step_record(protocol, sets[b], b, t, rows[b], int(expert[b]), RULES[int(rule_idx[b])], results[b],
                        int(a_exec[b]), float(T_next[b]), bool(th["T_low"][b] <= Tt[b] <= th["T_high"][b]),
                        batch_size=batch_size, actuator=None if u is None else float(u[b])) for b in range(len(rows))]
    return T_next, a_exec, recs


def step_seed(seed: int, t: int) -> int:
    """Sampling seed of step t's retries (a fixed stride keeps every step's draws apart)."""
    return seed + 7919 * t


@dataclass
class LoopRun:
    """One closed-loop run (one protocol) of a lockstep pool: its scenarios, spec and Algorithm 1 settings."""

    scenarios: Scenarios
    cfg: LoopConfig = field(default_factory=LoopConfig)
    reprompt: RepromptAgent | None = None
    band: float = 2.0
    safety_margin: float = 5.0
    unit: str = "Q"
    protocol: str = "closed_loop"
    scenario_sets: Sequence[str] | str | None = None
    plant: Plant | None = None  # this run's own plant (None: the pool's thermal zone)


def run_closed_loop(
    scenarios: Scenarios,
    agent: Any,
    cfg: LoopConfig,
    reprompt: RepromptAgent | None = None,
    band: float = 2.0,
    safety_margin: float = 5.0,
    plant: PlantParams | Plant | None = None,
    unit: str = "Q",
    protocol: str = "closed_loop",
    progress: bool = True,
    seed: int = 0,
    scenario_sets: Sequence[str] | str | None = None,
) -> list[dict[str, Any]]:
    """All episodes in lockstep on `plant` (a `Plant`, or the thermal zone's parameters). Returns one step record
    (`rulealign.records`) per (episode, step); `scenario_sets` names each episode's scenario set (one name for
    all, or one per episode)."""
    own = plant if isinstance(plant, Plant) else None
    run = LoopRun(scenarios, cfg, reprompt, band, safety_margin, unit, protocol, scenario_sets, own)
    return run_closed_loops([run], agent, None if own else plant, progress, seed)[0]


def run_closed_loops(runs: Sequence[LoopRun], agent: Any, plant: PlantParams | None = None, progress: bool = True,
                     seed: int = 0) -> list[list[dict[str, Any]]]:
    """Several closed-loop runs of one agent in one lockstep pool: at every step the episodes of every run still
    going are decided together (`decide_parts`), so a small model's per-call overhead is paid once per step for
    all of them. Each run keeps its own scenarios, validator, fallback, reprompt agent, unit and records; the
    records are exactly what the runs would give one at a time, except `latency_s` and `batch_size`, which are
    those of the shared calls. Each run drives its own plant (`LoopRun.plant`; default: a thermal zone with
    `plant`'s parameters), closed on every exit. Returns one record list per run."""
    plants = [run.plant if run.plant is not None else ThermalZones(plant) for run in runs]
    try:
        return _run_closed_loops(runs, plants, agent, progress, seed)
    finally:
        for pl in plants:
            pl.close()


def _run_closed_loops(runs: Sequence[LoopRun], plants: Sequence[Plant], agent: Any, progress: bool, seed: int
                      ) -> list[list[dict[str, Any]]]:
    from tqdm.auto import tqdm

    state = []
    for run, pl in zip(runs, plants):
        B = len(run.scenarios)
        ss = run.scenario_sets
        sets = [ss] * B if ss is None or isinstance(ss, str) else list(ss)
        if len(sets) != B:
            raise ValueError(f"scenario_sets: {len(sets)} names for {B} episodes")
        validator = make_validator(run.cfg.validator, pl, run.cfg.twin_horizon)
        state.append({"validator": validator, "sets": sets,
                      "th": thresholds_tenths(run.scenarios.T_set, run.band, run.safety_margin),
                      "T": np.asarray(pl.reset(run.scenarios), dtype=np.float64),
                      "a_prev": np.zeros(B, dtype=np.int64)})
    records: list[list[dict[str, Any]]] = [[] for _ in runs]
    S = max((r.scenarios.steps for r in runs), default=0)
    desc = "+".join(dict.fromkeys(r.protocol for r in runs))
    total = sum(len(r.scenarios) for r in runs)
    for t in tqdm(range(S), desc=f"{desc} ({total} episodes)", disable=not progress, mininterval=2.0):
        live = [q for q, r in enumerate(runs) if t < r.scenarios.steps]
        parts = []
        for q in live:
            run, st = runs[q], state[q]
            rows = state_rows(t, st["T"], run.scenarios.T_set, st["th"], plants[q].ambient(), st["a_prev"], run.unit)
            parts.append((rows, st["validator"], run.reprompt, run.cfg))
        pool = sum(len(p[0]) for p in parts)
        for q, (rows, *_), results in zip(live, parts, decide_parts(parts, agent, seed=step_seed(seed, t))):
            run, st = runs[q], state[q]
            st["T"], st["a_prev"], recs = apply_step(plants[q], run.protocol, st["sets"], t, st["T"], st["th"],
                                                     st["a_prev"], rows, results, run.cfg.fallback, pool)
            records[q] += recs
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
