"""Protocol (i): 30 randomised experiments x 500 steps (the `eval` stream) plus the feasible set (`feasible`
stream) in one lockstep batch, rule validator, expert fallback; and the cold/hot starts of the paper's figures."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..loop import LoopRun
from ..scenarios import Scenarios, rng_for, sample_scenarios
from .common import common_options


def runs(cfg: Any, spec: str) -> list[tuple[str, dict[str, Any]]]:
    out = [("closed_loop", common_options(cfg))]
    if cfg.starts_steps:
        out.append(("starts", common_options(cfg)))
    return out


def scenario_sets(cfg: Any, episodes: int, steps: int) -> tuple[Scenarios, list[str]]:
    """The paper set and (cfg.feasible) the feasible set, concatenated; the scenario set of each episode."""
    sets = [sample_scenarios(episodes, steps, cfg.seed, "eval", "paper")]
    names = ["paper"] * episodes
    if cfg.feasible:
        sets.append(sample_scenarios(episodes, steps, cfg.seed, "feasible", "feasible"))
        names += ["feasible"] * episodes
    scn = Scenarios(np.concatenate([s.T0 for s in sets]), np.concatenate([s.T_set for s in sets]),
                    np.concatenate([s.T_out for s in sets]), np.concatenate([s.noise for s in sets]), "mixed")
    return scn, names


def start_scenarios(steps: int = 200, seed: int = 7) -> Scenarios:
    """Cold (T_out = 22) and hot (T_out = 28) starts from T0 = 12, 17, ..., 42 with T_set = 25 (paper figures)."""
    T0 = np.tile(np.arange(12.0, 42.1, 5.0), 2)
    amb = np.repeat([22.0, 28.0], len(T0) // 2)
    rng = rng_for(seed, "starts")
    return Scenarios(T0, np.full(len(T0), 25.0), np.repeat(amb[:, None], steps, axis=1),
                     rng.standard_normal((len(T0), steps)), "starts")


def loop_run(run: str, opts: dict[str, Any], cfg: Any, loop_cfg: Any, reprompt: Any) -> LoopRun:
    if run == "starts":
        scn = start_scenarios(cfg.starts_steps, cfg.seed)
        names = ["cold" if a == 22.0 else "hot" for a in scn.T_out[:, 0]]
    else:
        scn, names = scenario_sets(cfg, cfg.episodes, cfg.steps)
    return LoopRun(scn, loop_cfg, reprompt, cfg.band, cfg.safety_margin, opts["unit"], run, names)
