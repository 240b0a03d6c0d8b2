"""The tclab protocol: protocol (i) on the Temperature Control Lab's digital twin (`tclab.TCLabModel`,
docs/method.md §1.1): cold starts at ambient, setpoints across what the heater reaches, every controller beside
HRBC on the same scenarios and sensor noise."""

from __future__ import annotations

from typing import Any

from ..loop import LoopRun
from ..scenarios import sample_scenarios
from .common import common_options


def plant(cfg: Any) -> Any:
    """A fresh TCLab-model plant of the protocol (validates the heater map and sample time)."""
    from ..plants import PlantConfig, make_plant

    return make_plant(PlantConfig(plant="tclab_model", heater_step=cfg.tclab_heater_step,
                                  sample_time=cfg.tclab_sample_time))


def runs(cfg: Any, spec: str) -> list[tuple[str, dict[str, Any]]]:
    return [("tclab", common_options(cfg))]


def loop_run(run: str, opts: dict[str, Any], cfg: Any, loop_cfg: Any, reprompt: Any) -> LoopRun:
    scn = sample_scenarios(cfg.tclab_episodes, cfg.tclab_steps, cfg.seed, "eval", "tclab")
    return LoopRun(scn, loop_cfg, reprompt, cfg.band, cfg.safety_margin, opts["unit"], run, ["tclab"] * len(scn),
                   plant(cfg))
