"""Stage 5 (docs/method.md §6): error profiling of the action agent.

Run the action agent closed-loop on hard scenarios and on states packed near thresholds, greedy and
sampled; keep every wrong answer as a failure record (`rulealign.reprompting.failure_record`). A
`heldout` split comes from a seed stream no training stage uses.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..artifacts import dataset_card, input_identity, is_fresh, save_dataset_dir
from ..loop import LoopConfig, run_closed_loop
from ..plants import PlantConfig
from ..reprompting import FAILURE_COLUMNS, first_attempt_failures, wrong_decisions
from ..rules import RULES
from ..scenarios import sample_scenarios
from ..states import STATE_KEYS, rows_from_columns, sample_states, states_to_columns

logger = logging.getLogger(__name__)


@dataclass
class ProfileConfig:
    model: str = field(default="runs/tiny-cpu/grpo", metadata={"help": "Action agent checkpoint."})
    out: str = field(default="runs/tiny-cpu/profile", metadata={"help": "Output folder."})
    seed: int = field(default=7, metadata={"help": "Root seed ('profile' and 'heldout_failures' streams)."})
    plant: str = field(default="thermal", metadata={
        "help": "Plant of the closed-loop part (rulealign.plants names, default parameters): thermal runs the hard "
                "scenarios, tclab_model the TCLab's."})
    episodes: int = field(default=30, metadata={"help": "Hard closed-loop scenarios."})
    steps: int = field(default=300, metadata={"help": "Steps per hard scenario."})
    threshold_states: int = field(default=20000, metadata={"help": "States packed near thresholds (a block)."})
    max_threshold_states: int = field(default=0, metadata={
        "help": "Draw further blocks of threshold_states (another seed stream) while fewer than target_failures "
                "failures are found, up to this many states in all: a strong agent still yields failures to learn "
                "hints from. 0: one block."})
    sample_passes: int = field(default=2, metadata={"help": "Sampled passes over the threshold states."})
    temperature: float = field(default=1.0, metadata={"help": "Sampling temperature of the sampled passes."})
    heldout_states: int = field(default=20000, metadata={"help": "Threshold states of the held-out failure set."})
    target_failures: int = field(default=5000, metadata={"help": "Stop collecting after this many failures."})
    batch_size: int = field(default=512, metadata={"help": "Generate batch size."})
    max_new_tokens: int = field(default=160, metadata={"help": "Completion budget."})
    device: str | None = field(default=None, metadata={"help": "cpu / cuda."})
    prompt_style: str = field(default="compact", metadata={"help": "Action agent prompt style (compact | full)."})
    overwrite: bool = field(default=False, metadata={"help": "Rebuild even if fresh."})

    def __post_init__(self) -> None:
        PlantConfig(plant=self.plant)  # validates the name
        if self.max_threshold_states and self.max_threshold_states < self.threshold_states:
            raise ValueError(f"profile: max_threshold_states={self.max_threshold_states} is below threshold_states="
                             f"{self.threshold_states}; allowed: 0 (one block) or >= threshold_states")


def _threshold_rows(n: int, seed: int, stream: str) -> list[dict[str, Any]]:
    arr = sample_states(n, seed, stream, threshold_fraction=0.9, on_threshold_share=0.3)
    return rows_from_columns(states_to_columns(arr, ["Q"], "compact", seed), STATE_KEYS)


def run_profile(cfg: ProfileConfig) -> Path:
    from datasets import Dataset, DatasetDict

    from ..agents import ActionAgent, TransformersBackend

    out = Path(cfg.out)
    key = {"profile": cfg, "inputs": input_identity(cfg.model)}
    if not cfg.overwrite and is_fresh(out, key):
        logger.info("profile: %s is up to date, skipping", out)
        return out
    backend = TransformersBackend.from_path(cfg.model, cfg.device, max_new_tokens=cfg.max_new_tokens,
                                            batch_size=cfg.batch_size, temperature=cfg.temperature)
    agent = ActionAgent(backend, cfg.prompt_style, decision_cache=True)  # greedy repeats of the loop: cached
    t0 = time.perf_counter()
    fails: list[dict[str, Any]] = []
    # 1) closed loop on hard scenarios (the agent's own actions; expert fallback keeps it on track)
    plant = PlantConfig(plant=cfg.plant)
    kind = plant.scenario_kind or "hard"
    scn = sample_scenarios(cfg.episodes, cfg.steps, cfg.seed, "profile", kind)
    recs = run_closed_loop(scn, agent, LoopConfig(n_max=1), None, plant=plant.build(cfg.seed), unit="Q",
                           protocol="profile", seed=cfg.seed, scenario_sets=kind)
    fails += first_attempt_failures(recs, "closed_loop_hard")
    # 2) states packed near thresholds, greedy then sampled, a block at a time while failures are short
    blocks = max(1, cfg.max_threshold_states // cfg.threshold_states)
    drawn = 0
    for b in range(blocks):
        if b and len(fails) >= cfg.target_failures:
            break
        rows = (_threshold_rows(cfg.threshold_states, cfg.seed, "profile") if b == 0
                else _threshold_rows(cfg.threshold_states, cfg.seed + b - 1, "profile_more"))
        drawn += len(rows)
        fails += wrong_decisions(rows, agent.act(rows, do_sample=False), "threshold_greedy")
        for k in range(cfg.sample_passes):
            if len(fails) >= cfg.target_failures:
                break
            fails += wrong_decisions(rows, agent.act(rows, do_sample=True, seed=cfg.seed + k + 10_000 * b),
                                     f"threshold_sampled_{k}")
    fails = fails[: cfg.target_failures]
    held_rows = _threshold_rows(cfg.heldout_states, cfg.seed, "heldout_failures")
    # held-out failures: the greedy agent's own (what a deployed agent gets wrong), then sampled slips
    held = wrong_decisions(held_rows, agent.act(held_rows, do_sample=False), "heldout_greedy")
    held += wrong_decisions(held_rows, agent.act(held_rows, do_sample=True, seed=cfg.seed + 1000), "heldout_sampled")
    seconds = time.perf_counter() - t0
    by_rule = {r: sum(f["rule"] == r for f in fails) for r in RULES}
    stats = {"failures": len(fails), "heldout_failures": len(held), "threshold_states": drawn,
             "heldout_greedy": sum(f["source"] == "heldout_greedy" for f in held), "seconds": round(seconds, 1),
             **{f"share {r}": round(c / max(len(fails), 1), 3) for r, c in by_rule.items()},
             **{f"source {s}": sum(f["source"] == s for f in fails) for s in sorted({f["source"] for f in fails})}}
    cols = list(FAILURE_COLUMNS)
    empty = {c: [] for c in cols}
    dd = DatasetDict({"train": Dataset.from_list(fails) if fails else Dataset.from_dict(empty),
                      "heldout": Dataset.from_list(held) if held else Dataset.from_dict(empty)})
    card = dataset_card("rulealign error profile", "Failures of the action agent (closed loop on hard "
                        "scenarios; near-threshold states, greedy and sampled). `heldout` comes from a seed stream "
                        "no training stage uses.", cfg, stats)
    save_dataset_dir(dd, out, key, "profile", card, {"stats": stats})
    print(f"profile: {len(fails)} failures ({len(held)} held out) from {drawn} threshold states in {seconds:.0f} s; "
          "by rule: "
          + ", ".join(f"{r} {100 * c / max(len(fails), 1):.1f} %" for r, c in by_rule.items()))
    return out
