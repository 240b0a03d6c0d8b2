"""`rulealign simulate`: closed-loop runs of the expert controller (HRBC), one JSON record per step."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .artifacts import write_jsonl_atomic
from .metrics import in_range_of_rollout
from .plants import PlantConfig
from .plants.base import Rollout, rollout_hrbc
from .records import step_record
from .rules import RULES
from .scenarios import SCENARIO_KINDS, sample_scenarios
from .spec import RequirementSpec, to_tenths

logger = logging.getLogger(__name__)
CONTROLLERS = ("hrbc",)


@dataclass
class SimulateConfig:
    out: str = field(default="runs/hrbc.jsonl", metadata={"help": "JSONL file, one record per step."})
    controller: str = field(default="hrbc", metadata={"help": f"One of {list(CONTROLLERS)}."})
    episodes: int = field(default=30, metadata={"help": "Randomised experiments."})
    steps: int = field(default=500, metadata={"help": "Steps per experiment."})
    seed: int = field(default=7, metadata={"help": "Root seed; scenarios come from the 'eval' stream."})
    scenario_kind: str | None = field(default=None, metadata={
        "help": f"One of {list(SCENARIO_KINDS)}; default: the plant's ('tclab' for tclab*, else 'paper')."})
    band: float = field(default=2.0, metadata={"help": "Spec band (degC)."})
    safety_margin: float = field(default=5.0, metadata={"help": "Spec safety margin (degC)."})

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller={self.controller!r}; allowed: {list(CONTROLLERS)} "
                             "(language-model controllers run through `rulealign eval`)")
        if self.scenario_kind is not None and self.scenario_kind not in SCENARIO_KINDS:
            raise ValueError(f"scenario_kind={self.scenario_kind!r}; allowed: {list(SCENARIO_KINDS)}")
        if self.episodes < 1 or self.steps < 1:
            raise ValueError(f"episodes={self.episodes}, steps={self.steps}; allowed: integers >= 1")
        RequirementSpec(band=self.band, safety_margin=self.safety_margin)


def rollout_records(r: Rollout, T_set: np.ndarray, scenario_set: str | None = None) -> list[dict]:
    """Step records (`rulealign.records`) of an HRBC rollout: the rules are the agent, every step passes."""
    B, S = r.T.shape
    shown = to_tenths(r.T) / 10.0
    th = {k: v / 10.0 for k, v in r.thresholds.items()}
    out = []
    for b in range(B):
        for t in range(S):
            a = int(r.action[b, t])
            state = {"T": shown[b, t], "T_exact": r.T[b, t], "T_set": T_set[b], "T_out": r.T_out[b, t],
                     "a_prev": int(r.a_prev[b, t]), "unit": "Q", **{k: v[b] for k, v in th.items()}}
            result = {"attempts": [{"completion": "", "agent_action": a, "hint": None, "valid": True, "tokens": 0}],
                      "outcome": "pass", "latency_s": 0.0, "tokens": 0, "leaked_hints": 0}
            out.append(step_record("simulate", scenario_set, b, t, state, a, RULES[int(r.rule[b, t])], result, a,
                                   float(r.T_next[b, t]), bool(th["T_low"][b] <= shown[b, t] <= th["T_high"][b]),
                                   actuator=None if r.actuator is None else float(r.actuator[b, t])))
    return out


def run_simulate(cfg: SimulateConfig, plant: PlantConfig | None = None) -> dict[str, float]:
    plant = plant or PlantConfig()
    kind = cfg.scenario_kind or plant.scenario_kind or "paper"
    scn = sample_scenarios(cfg.episodes, cfg.steps, seed=cfg.seed, stream="eval", kind=kind)
    r = rollout_hrbc(scn, cfg.band, cfg.safety_margin, plant.build(cfg.seed))
    out = Path(cfg.out)
    write_jsonl_atomic(out, rollout_records(r, scn.T_set, kind))
    irr, irr_after = in_range_of_rollout(r.T, r.thresholds["T_low"], r.thresholds["T_high"])
    print(f"HRBC on {plant.plant}, {cfg.episodes} x {cfg.steps} '{kind}' scenarios (seed {cfg.seed}): "
          f"in-range rate {irr:.4f} (all steps), {irr_after:.4f} (after step 100); records: {out}")
    return {"in_range_rate": irr, "in_range_rate_after_100": irr_after}
