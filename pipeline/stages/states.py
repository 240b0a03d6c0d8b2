"""Stage 1 (SPEC §6.1): rule-labelled states.

Rows come from closed-loop HRBC trajectories of randomised scenarios (paper and feasible kinds)
plus states placed on and next to every threshold, with a_prev drawn uniformly there so the latch
and default rules are covered. Train and test come from disjoint seed streams.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..artifacts import dataset_card, is_fresh, push_dataset, save_dataset_dir
from ..plant import PlantParams, rng_for, rollout_hrbc, sample_scenarios
from ..rules import RULES, expert_action_tenths
from ..spec import RequirementSpec, to_tenths, validate_unit
from ..text import PROMPT_STYLES, render_prompts

logger = logging.getLogger(__name__)
THRESHOLD_NAMES = ("T_low", "T_high", "T_safe_low", "T_safe_high")


@dataclass
class StatesConfig:
    out: str = field(default="data/states", metadata={"help": "Output folder (a DatasetDict on disk)."})
    n: int = field(default=100_000, metadata={"help": "Rows in the train split."})
    n_test: int = field(default=2_000, metadata={"help": "Rows in the test split (disjoint seed stream)."})
    seed: int = field(default=7, metadata={"help": "Root seed; splits use the 'train' and 'test' streams."})
    threshold_fraction: float = field(
        default=0.4, metadata={"help": "Share of rows placed on or within 1.0 degC of a threshold."}
    )
    on_threshold_share: float = field(
        default=0.35, metadata={"help": "Of the threshold rows, the share exactly on the threshold."}
    )
    perturb_prev: float = field(
        default=0.3, metadata={"help": "Share of trajectory rows whose a_prev is redrawn uniformly in -2..2."}
    )
    min_rule_share: float = field(default=0.06, metadata={"help": "Every rule id gets at least this share."})
    scenario_kinds: list[str] = field(default_factory=lambda: ["paper", "feasible", "hard"], metadata={
        "help": "Scenario generators whose HRBC trajectories give the rows (hard: setpoints near the ambient limits, "
                "so negative limits are covered)."})
    band: float = field(default=2.0, metadata={"help": "Spec band (degC)."})
    safety_margin: float = field(default=5.0, metadata={"help": "Spec safety margin (degC)."})
    units: list[str] = field(default_factory=lambda: ["Q"], metadata={"help": "Unit symbols drawn per row."})
    prompt_style: str = field(default="compact", metadata={"help": f"One of {list(PROMPT_STYLES)}."})
    episode_steps: int = field(default=500, metadata={"help": "Steps per simulated episode."})
    push_to_hub: str | None = field(default=None, metadata={"help": "Hub dataset repo id to push to."})
    overwrite: bool = field(default=False, metadata={"help": "Rebuild even if a fresh artifact exists."})

    def __post_init__(self) -> None:
        if self.n < 1 or self.n_test < 0:
            raise ValueError(f"n={self.n}, n_test={self.n_test}; allowed: n >= 1, n_test >= 0")
        if not 0.0 <= self.min_rule_share <= 1.0 / len(RULES):
            raise ValueError(f"min_rule_share={self.min_rule_share!r}; allowed: a number in [0, 1/7]")
        for name in ("threshold_fraction", "on_threshold_share", "perturb_prev"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}={v!r}; allowed: a number in [0, 1]")
        if self.prompt_style not in PROMPT_STYLES:
            raise ValueError(f"prompt_style={self.prompt_style!r}; allowed: {list(PROMPT_STYLES)}")
        from ..plant import SCENARIO_KINDS

        bad = [k for k in self.scenario_kinds if k not in SCENARIO_KINDS]
        if bad or not self.scenario_kinds:
            raise ValueError(f"scenario_kinds={self.scenario_kinds!r}; allowed: a non-empty list of "
                             f"{list(SCENARIO_KINDS)}")
        if isinstance(self.units, str):
            self.units = [self.units]
        for u in self.units:
            validate_unit(u)
        RequirementSpec(band=self.band, safety_margin=self.safety_margin)


def sample_states(
    n: int,
    seed: int,
    stream: str = "train",
    threshold_fraction: float = 0.4,
    on_threshold_share: float = 0.35,
    perturb_prev: float = 0.3,
    band: float = 2.0,
    safety_margin: float = 5.0,
    episode_steps: int = 500,
    plant: PlantParams | None = None,
    kinds: tuple[str, ...] = ("paper", "feasible"),
    min_rule_share: float = 0.06,
) -> dict[str, np.ndarray]:
    """Labelled states as numpy arrays (temperatures in integer tenths, as shown). No prompts."""
    rng = rng_for(seed, stream)
    n_thr = int(round(n * threshold_fraction))
    # Trajectory pool: enough episodes that every row can be drawn without replacement.
    per_kind = max(16, math.ceil(n / (episode_steps * len(kinds))))
    pools = []
    for k, kind in enumerate(kinds):
        scn = sample_scenarios(per_kind, episode_steps, seed=int(rng.integers(2**31)), stream=stream, kind=kind)
        r = rollout_hrbc(scn, band, safety_margin, plant)
        B, S = r.T.shape
        pools.append(
            {
                "T": to_tenths(r.T).ravel(),
                "T_out": to_tenths(r.T_out).ravel(),
                "a_prev": r.a_prev.ravel(),
                "T_set": np.repeat(to_tenths(scn.T_set), S),
                "kind": np.full(B * S, k, dtype=np.int64),
            }
        )
    pool = {key: np.concatenate([p[key] for p in pools]) for key in pools[0]}
    pick = rng.choice(len(pool["T"]), size=n, replace=len(pool["T"]) < n)
    rows = {k: v[pick].copy() for k, v in pool.items()}

    s = rows["T_set"]
    b, m = int(to_tenths(band)), int(to_tenths(safety_margin))
    th = {"T_low": s - b, "T_high": s + b, "T_safe_low": s - m, "T_safe_high": s + m}

    source = np.zeros(n, dtype=np.int64)  # 0 trajectory, 1 threshold
    redraw = rng.random(n) < perturb_prev
    thr_rows = rng.permutation(n)[:n_thr]
    source[thr_rows] = 1
    redraw[thr_rows] = True
    rows["a_prev"][redraw] = rng.integers(-2, 3, int(redraw.sum()))

    which = rng.integers(0, 4, n_thr)
    thr_val = np.stack([th[name][thr_rows] for name in THRESHOLD_NAMES])[which, np.arange(n_thr)]
    on = rng.random(n_thr) < on_threshold_share
    near = rng.choice([-1, 1], n_thr) * np.where(rng.random(n_thr) < 0.5, 1, rng.integers(2, 11, n_thr))
    rows["T"][thr_rows] = thr_val + np.where(on, 0, near)

    action, rule = expert_action_tenths(rows["T"], th["T_low"], th["T_high"], th["T_safe_low"],
                                        th["T_safe_high"], rows["a_prev"])
    # Rebalance: trajectory rows of over-represented rules are re-placed so every rule reaches
    # min_rule_share (closed-loop HRBC rarely visits `default`: it latches).
    counts = np.bincount(rule, minlength=len(RULES))
    target = int(math.ceil(min_rule_share * n))
    for r_idx in np.flatnonzero(counts < target):
        donors_rules = np.flatnonzero(counts > 2 * target)
        donors = np.flatnonzero((source == 0) & np.isin(rule, donors_rules))
        take = rng.permutation(donors)[: target - counts[r_idx]]
        T_new, prev_new = _place_for_rule(RULES[r_idx], {k: v[take] for k, v in th.items()}, rng)
        rows["T"][take], rows["a_prev"][take] = T_new, prev_new
        source[take] = 2
        action, rule = expert_action_tenths(rows["T"], th["T_low"], th["T_high"], th["T_safe_low"],
                                            th["T_safe_high"], rows["a_prev"])
        counts = np.bincount(rule, minlength=len(RULES))
    on_threshold = np.zeros(n, dtype=bool)
    for name in THRESHOLD_NAMES:
        on_threshold |= rows["T"] == th[name]
    return {**rows, **th, "action": action, "rule": rule, "source": source, "on_threshold": on_threshold}


SOURCES = ("trajectory", "threshold", "rebalance")


def _place_for_rule(rule: str, th: dict[str, np.ndarray], rng: np.random.Generator):
    """Temperatures (tenths) and a_prev that make `rule` fire, spread over its whole region."""
    k = len(th["T_low"])
    lo, hi, slo, shi = th["T_low"], th["T_high"], th["T_safe_low"], th["T_safe_high"]
    prev = rng.integers(-2, 3, k)
    if rule == "safety_high":
        T = shi + rng.integers(0, 101, k)
    elif rule == "safety_low":
        T = slo - rng.integers(0, 101, k)
    elif rule == "upper_band":
        T = rng.integers(hi + 1, shi)
    elif rule == "lower_band":
        T = rng.integers(slo + 1, lo)
    else:
        T = rng.integers(lo, hi + 1)
        if rule == "latch_heat":
            prev = rng.integers(1, 3, k)
        elif rule == "latch_cool":
            prev = -rng.integers(1, 3, k)
        else:
            prev = np.zeros(k, dtype=np.int64)
    return T, prev


def states_to_columns(arr: dict[str, np.ndarray], units: list[str], style: str, seed: int) -> dict[str, Any]:
    """Dataset columns: temperatures as one-decimal floats (exactly tenths/10), rule ids, chat prompts."""
    n = len(arr["T"])
    rng = np.random.default_rng(seed)
    unit_col = [units[i] for i in rng.integers(0, len(units), n)] if len(units) > 1 else [units[0]] * n
    prompts = render_prompts(arr["T"], arr["T_low"], arr["T_high"], arr["T_safe_low"], arr["T_safe_high"],
                             arr["a_prev"], unit_col, style)
    cols: dict[str, Any] = {
        k: (arr[k] / 10.0) for k in ("T", "T_set", "T_low", "T_high", "T_safe_low", "T_safe_high", "T_out")
    }
    cols.update(
        a_prev=arr["a_prev"].astype(np.int64),
        action=arr["action"].astype(np.int64),
        rule=np.asarray(RULES, dtype=object)[arr["rule"]].tolist(),
        unit=unit_col,
        source=np.asarray(SOURCES, dtype=object)[arr["source"]].tolist(),
        on_threshold=arr["on_threshold"],
        prompt=prompts,
    )
    return cols


def rule_shares(rule_idx: np.ndarray) -> dict[str, float]:
    c = np.bincount(np.asarray(rule_idx), minlength=len(RULES)) / max(len(rule_idx), 1)
    return {r: float(c[i]) for i, r in enumerate(RULES)}


def build_states(cfg: StatesConfig) -> Path:
    from datasets import Dataset, DatasetDict

    out = Path(cfg.out)
    if not cfg.overwrite and is_fresh(out, cfg):
        logger.info("states: %s is up to date, skipping", out)
    else:
        splits, stats = {}, {}
        for split, n in (("train", cfg.n), ("test", cfg.n_test)):
            if n == 0:
                continue
            arr = sample_states(n, cfg.seed, split, cfg.threshold_fraction, cfg.on_threshold_share,
                                cfg.perturb_prev, cfg.band, cfg.safety_margin, cfg.episode_steps,
                                min_rule_share=cfg.min_rule_share, kinds=tuple(cfg.scenario_kinds))
            shares = rule_shares(arr["rule"])
            stats[f"{split} rows"] = n
            stats[f"{split} on a threshold"] = f"{arr['on_threshold'].mean():.3f}"
            stats.update({f"{split} share {r}": f"{v:.3f}" for r, v in shares.items()})
            splits[split] = Dataset.from_dict(states_to_columns(arr, cfg.units, cfg.prompt_style,
                                                                cfg.seed + (split == "test")))
        dd = DatasetDict(splits)
        card = dataset_card(
            "rulealign states",
            "Rule-labelled thermal-zone states (SPEC §2 labels computed in integer tenths of the values "
            "as shown). Rows come from closed-loop HRBC trajectories of randomised scenarios plus states "
            "on and next to every threshold; train and test use disjoint seed streams.",
            cfg,
            stats,
        )
        save_dataset_dir(dd, out, cfg, "states", card, {"stats": stats})
        logger.info("states: %s", stats)
    if cfg.push_to_hub:
        from datasets import load_from_disk

        push_dataset(load_from_disk(str(out)), cfg.push_to_hub, out / "README.md")
    return out
