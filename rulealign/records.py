"""The per-step record: one definition for every protocol, the loop, `simulate` and the report.

Every number of the report is computed from these records (docs/method.md §7), saved as datasets
beside each run. `expert_action` is always the rules' action; what the agent answered is in
`attempts[k]["agent_action"]` (None: unparsable), `first_action` / `final_action`, and what the plant
received is `executed_action`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

OUTCOMES = ("pass", "reprompt_success", "failure")
# Protocols whose records are independent states, not trajectories (no plant step, no in-range).
STATIC_PROTOCOLS = ("benchmark", "generalization")


@dataclass
class Attempt:
    completion: str
    agent_action: int | None
    hint: str | None
    valid: bool
    tokens: int = 0


@dataclass
class StepRecord:
    """One control step (or one benchmark state) of one controller under one protocol."""

    protocol: str  # closed_loop | starts | remap_<validator> | benchmark | profile | simulate
    scenario_set: str | None  # paper | feasible | cold | hot | hard ... (None: a single set)
    episode: int
    step: int
    # the state as shown (one-decimal floats), plus the plant's exact temperature and ambient
    T: float
    T_exact: float
    T_set: float | None
    T_low: float
    T_high: float
    T_safe_low: float
    T_safe_high: float
    T_out: float | None
    a_prev: int
    unit: str
    # the rules
    expert_action: int
    rule: str
    # Algorithm 1
    attempts: list[dict[str, Any]] = field(default_factory=list)
    n_attempts: int = 0
    outcome: str = "pass"
    first_action: int | None = None
    final_action: int | None = None
    executed_action: int = 0
    first_correct: bool = False
    final_correct: bool = False
    fallback: bool = False
    latency_s: float = 0.0  # wall time of every batched call this step took part in (attempts, hints)
    batch_size: int = 1  # decisions in the batched call(s): latency_s / batch_size is this step's share
    tokens: int = 0
    leaked_hints: int = 0
    cached: bool = False  # the first answer came from the greedy decision cache (agents.ActionAgent)
    # the plant (None for static protocols)
    T_next: float | None = None
    in_range: bool | None = None
    actuator: float | None = None  # what the plant received in its own units (TCLab: heater %); None: the action


def is_static(protocol: str) -> bool:
    return protocol in STATIC_PROTOCOLS


def step_record(protocol: str, scenario_set: str | None, episode: int, step: int, state: dict[str, Any],
                expert_action: int, rule: str, result: dict[str, Any], executed_action: int,
                T_next: float | None = None, in_range: bool | None = None, batch_size: int = 1,
                actuator: float | None = None) -> dict[str, Any]:
    """The record of one decided step: `state` holds the shown values, `result` is `loop.decide`'s output."""
    attempts = result["attempts"]
    first = attempts[0]["agent_action"] if attempts else None
    final = attempts[-1]["agent_action"] if attempts else None
    rec = StepRecord(
        protocol=protocol, scenario_set=scenario_set, episode=int(episode), step=int(step),
        T=float(state["T"]), T_exact=float(state.get("T_exact", state["T"])),
        T_set=None if state.get("T_set") is None else float(state["T_set"]),
        T_low=float(state["T_low"]), T_high=float(state["T_high"]), T_safe_low=float(state["T_safe_low"]),
        T_safe_high=float(state["T_safe_high"]),
        T_out=None if state.get("T_out") is None else float(state["T_out"]),
        a_prev=int(state["a_prev"]), unit=str(state.get("unit", "Q")),
        expert_action=int(expert_action), rule=rule,
        attempts=attempts, n_attempts=len(attempts), outcome=result["outcome"],
        first_action=first, final_action=final, executed_action=int(executed_action),
        first_correct=first == int(expert_action), final_correct=final == int(expert_action),
        fallback=result["outcome"] == "failure", latency_s=float(result["latency_s"]), batch_size=int(batch_size),
        tokens=int(result["tokens"]),
        leaked_hints=int(result["leaked_hints"]), cached=bool(result.get("cached", False)), T_next=T_next,
        in_range=in_range, actuator=actuator,
    )
    # what dataclasses.asdict gives (fresh dicts and lists all the way down), without its per-leaf deepcopy: the
    # record's leaves are str, int, float, bool and None. asdict was a third of a lockstep pool's Python time.
    return {name: _plain(getattr(rec, name)) for name in _RECORD_FIELDS}


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_plain(v) for v in x]
    if isinstance(x, tuple):
        return tuple(_plain(v) for v in x)
    return x


_RECORD_FIELDS = tuple(f.name for f in fields(StepRecord))
