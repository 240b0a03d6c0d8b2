"""`rulealign simulate`: closed-loop runs of the expert controller (HRBC), one JSON record per step."""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .plant import SCENARIO_KINDS, PlantParams, Rollout, in_range, rollout_hrbc, sample_scenarios
from .rules import RULES
from .spec import RequirementSpec

logger = logging.getLogger(__name__)
CONTROLLERS = ("hrbc",)


@dataclass
class SimulateConfig:
    out: str = field(default="runs/hrbc.jsonl", metadata={"help": "JSONL file, one record per step."})
    controller: str = field(default="hrbc", metadata={"help": f"One of {list(CONTROLLERS)}."})
    episodes: int = field(default=30, metadata={"help": "Randomised experiments."})
    steps: int = field(default=500, metadata={"help": "Steps per experiment."})
    seed: int = field(default=7, metadata={"help": "Root seed; scenarios come from the 'eval' stream."})
    scenario_kind: str = field(default="paper", metadata={"help": f"One of {list(SCENARIO_KINDS)}."})
    band: float = field(default=2.0, metadata={"help": "Spec band (degC)."})
    safety_margin: float = field(default=5.0, metadata={"help": "Spec safety margin (degC)."})
    C: float = field(default=20.0, metadata={"help": "Plant thermal capacity."})
    UA: float = field(default=0.5, metadata={"help": "Plant loss coefficient."})
    Q: float = field(default=5.0, metadata={"help": "Plant power unit."})
    sigma_q: float = field(default=0.5, metadata={"help": "Process-noise std (power units)."})

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller={self.controller!r}; allowed: {list(CONTROLLERS)} "
                             "(language-model controllers run through `rulealign eval`)")
        if self.scenario_kind not in SCENARIO_KINDS:
            raise ValueError(f"scenario_kind={self.scenario_kind!r}; allowed: {list(SCENARIO_KINDS)}")
        if self.episodes < 1 or self.steps < 1:
            raise ValueError(f"episodes={self.episodes}, steps={self.steps}; allowed: integers >= 1")
        RequirementSpec(band=self.band, safety_margin=self.safety_margin)

    @property
    def plant(self) -> PlantParams:
        return PlantParams(C=self.C, UA=self.UA, Q=self.Q, sigma_q=self.sigma_q)


def in_range_rates(r: Rollout, after: int = 100) -> tuple[float, float]:
    ir = in_range(r.T, r.thresholds["T_low"], r.thresholds["T_high"])
    return float(ir.mean()), float(ir[:, after:].mean()) if ir.shape[1] > after else float("nan")


def rollout_records(r: Rollout, T_set: np.ndarray) -> list[dict]:
    B, S = r.T.shape
    th = {k: np.repeat(v / 10.0, S) for k, v in r.thresholds.items()}
    cols = {
        "episode": np.repeat(np.arange(B), S), "step": np.tile(np.arange(S), B),
        "T": r.T.ravel(), "T_out": r.T_out.ravel(), "T_set": np.repeat(T_set, S), **th,
        "a_prev": r.a_prev.ravel(), "action": r.action.ravel(), "rule": np.asarray(RULES)[r.rule.ravel()],
        "T_next": r.T_next.ravel(),
    }
    keys = list(cols)
    lists = [cols[k].tolist() for k in keys]
    return [dict(zip(keys, vals)) for vals in zip(*lists)]


def run_simulate(cfg: SimulateConfig) -> dict[str, float]:
    scn = sample_scenarios(cfg.episodes, cfg.steps, seed=cfg.seed, stream="eval", kind=cfg.scenario_kind)
    r = rollout_hrbc(scn, cfg.band, cfg.safety_margin, cfg.plant)
    out = Path(cfg.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        for rec in rollout_records(r, scn.T_set):
            f.write(json.dumps(rec) + "\n")
    os.replace(tmp, out)
    irr, irr_after = in_range_rates(r)
    print(f"HRBC on {cfg.episodes} x {cfg.steps} '{cfg.scenario_kind}' scenarios (seed {cfg.seed}): "
          f"in-range rate {irr:.4f} (all steps), {irr_after:.4f} (after step 100); records: {out}")
    return {"in_range_rate": irr, "in_range_rate_after_100": irr_after}
