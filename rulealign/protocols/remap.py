"""Protocol (iii): the unit renamed (default F, a symbol never trained); the agent's own actions drive the plant
(fallback = agent), once with no validator and once per extra validator (default: the digital twin), on the
protocol (i) scenarios."""

from __future__ import annotations

from typing import Any

from ..loop import LoopRun
from .closed_loop import scenario_sets


def runs(cfg: Any, spec: str) -> list[tuple[str, dict[str, Any]]]:
    # no validator: nobody rejects, so the agent's first answer is executed (invalid: hold a_prev)
    return [(f"remap_{v}", {"validator": v, "fallback": "agent", "unit": cfg.remap_unit,
                            "reprompt": cfg.reprompt if v != "none" else "none",
                            "n_max": cfg.n_max if v != "none" else 1}) for v in cfg.remap_validators]


def loop_run(run: str, opts: dict[str, Any], cfg: Any, loop_cfg: Any, reprompt: Any) -> LoopRun:
    scn, names = scenario_sets(cfg, cfg.remap_episodes or cfg.episodes, cfg.remap_steps or cfg.steps)
    return LoopRun(scn, loop_cfg, reprompt, cfg.band, cfg.safety_margin, opts["unit"], run, names)
