"""Stage 1 (docs/method.md §6.1): rule-labelled states.

Rows come from closed-loop HRBC trajectories of randomised scenarios (paper and feasible kinds)
plus states placed on and next to every threshold, with a_prev drawn uniformly there so the latch
and default rules are covered. Train and test come from disjoint seed streams.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..artifacts import check_replaceable, dataset_card, is_fresh, push_dataset, save_dataset_dir
from ..rules import RULES
from ..ruletable import TABLE_FILE, copy_table
from ..spec import PAPER_GRID, SUPPORTED_RANGE, RequirementSpec, SpecRange, validate_unit, write_spec_range
from ..states import UNIT_POOL_SIZE, draw_units, mixed_states, rule_shares, states_to_columns
from ..text import PROMPT_STYLES

logger = logging.getLogger(__name__)


@dataclass
class StatesConfig:
    out: str = field(default="runs/states", metadata={"help": "Output folder (a DatasetDict on disk)."})
    rules: str = field(default="thermal", metadata={
        "help": "The rule table (a YAML file, or a shipped table's name: rules/<name>.yaml) whose states these are."})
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
    near_fraction: float = field(default=0.35, metadata={
        "help": "Tables with a linear plant: the chance that each reading of a sampled row is drawn on or within ten "
                "steps of one of its thresholds (the rest around them), before the draws below."})
    end_fraction: float = field(default=0.0, metadata={
        "help": "Tables with a linear plant: the share of sampled rows whose readings sit at an end of their declared "
                "range (the end itself or within ten steps of it: 100.0 has a digit more than 99.9)."})
    reading_end_fraction: float = field(default=0.0, metadata={
        "help": "Tables with a linear plant: the chance that each reading of a sampled row, independently, is drawn "
                "anywhere in the lowest or highest 15 % of its declared range (the held-out `<reading>_low_end`/"
                "`_high_end` families), where few thresholds lie (H 10-15 % beside the end draw's 100.0)."})
    digit_boundary_fraction: float = field(default=0.0, metadata={
        "help": "Tables with a linear plant: the chance that each reading of a sampled row, independently, sits on or "
                "within ten steps of a value inside its range where its count of integer digits changes (10.0, "
                "100.0, -10.0, ...): shown, 10.0 and the end 100.0 share their leading digits."})
    trajectory_fraction: float = field(default=0.3, metadata={
        "help": "Tables with a linear plant: the share of rows from the plant's expert rollouts (the rest are "
                "sampled over the declared ranges)."})
    band: float = field(default=2.0, metadata={"help": "Spec band (degC)."})
    safety_margin: float = field(default=5.0, metadata={"help": "Spec safety margin (degC)."})
    units: list[str] = field(default_factory=lambda: ["Q"], metadata={"help": "Unit symbols drawn per row."})
    spec_fraction: float = field(default=0.0, metadata={
        "help": "Share of rows drawn over the whole supported spec range (docs/method.md §2): setpoints, bands, "
                "margins, temperatures, a_prev; the rest come from the paper's grid (band/safety_margin above)."})
    far_fraction: float = field(default=0.05, metadata={
        "help": "Of the rows drawn over the supported spec range, the share whose temperature is drawn anywhere in "
                "the declared T range (-100-250 degC), so its far ends are trained, not only the safety envelope."})
    shift_fraction: float = field(default=0.0, metadata={
        "help": "Of the rows drawn over the declared ranges, the share whose reading gets one integer digit fewer or "
                "more than one of its thresholds (T 14.1 against 109.7): the digit pairs' alignment across sizes, "
                "which a tiny model trained on like-sized numbers miscopies."})
    param_end_fraction: float = field(default=0.0, metadata={
        "help": "Tables with a linear plant: the chance that each spec parameter, independently, is drawn in the "
                "lowest or highest 15 % of its declared range (the held-out `<param>_low`/`_high` families), so specs "
                "with several params at their ends (a frost limit just below 0) are trained."})
    prev_gate_fraction: float = field(default=0.0, metadata={
        "help": "Tables with a linear plant: of the states near a comparison a rule reads only after given previous "
                "actions (the tank's `prev == alarm and L >= L_reset`), the share whose previous action is one of "
                "them (a uniform a_prev reads the tank's latch a fifth as often as its other comparisons)."})
    digit_strata: bool = field(default=False, metadata={
        "help": "Draw each spec parameter with its count of integer digits uniform over the counts its range holds "
                "(the thermal T_set -30..120: 100-120 degC a third of the spec rows, not 13 %), so long numbers are "
                "trained as much as short ones."})
    pool_unit_share: float = field(default=0.0, metadata={
        "help": "Share of rows whose unit symbol comes from the training pool (1-3 letters, never F) instead of "
                "`units`."})
    unit_pool_size: int = field(default=UNIT_POOL_SIZE, metadata={
        "help": f"Symbols of the training unit pool used (the first N of rulealign.states.unit_pool; at most "
                f"{UNIT_POOL_SIZE}, the pool the generalization families' unseen symbols are drawn outside of)."})
    prompt_style: str = field(default="compact", metadata={"help": f"One of {list(PROMPT_STYLES)}."})
    episode_steps: int = field(default=500, metadata={"help": "Steps per simulated episode."})
    push_to_hub: str | None = field(default=None, metadata={"help": "Hub dataset repo id to push to."})
    overwrite: bool = field(default=False, metadata={"help": "Rebuild even if a fresh artifact exists."})

    def __post_init__(self) -> None:
        if not 1 <= self.unit_pool_size <= UNIT_POOL_SIZE:
            raise ValueError(f"unit_pool_size={self.unit_pool_size}; allowed: 1..{UNIT_POOL_SIZE}")
        if self.episode_steps < 1:
            raise ValueError(f"episode_steps={self.episode_steps}; allowed: an integer >= 1")
        if self.n < 1 or self.n_test < 0:
            raise ValueError(f"n={self.n}, n_test={self.n_test}; allowed: n >= 1, n_test >= 0")
        if not 0.0 <= self.min_rule_share <= 1.0 / len(RULES):
            raise ValueError(f"min_rule_share={self.min_rule_share!r}; allowed: a number in [0, 1/7]")
        for name in ("threshold_fraction", "on_threshold_share", "perturb_prev", "spec_fraction", "far_fraction",
                     "pool_unit_share", "trajectory_fraction", "end_fraction", "shift_fraction",
                     "param_end_fraction", "prev_gate_fraction", "reading_end_fraction",
                     "digit_boundary_fraction", "near_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}={v!r}; allowed: a number in [0, 1]")
        if self.prompt_style not in PROMPT_STYLES:
            raise ValueError(f"prompt_style={self.prompt_style!r}; allowed: {list(PROMPT_STYLES)}")
        from ..scenarios import SCENARIO_KINDS

        bad = [k for k in self.scenario_kinds if k not in SCENARIO_KINDS]
        if bad or not self.scenario_kinds:
            raise ValueError(f"scenario_kinds={self.scenario_kinds!r}; allowed: a non-empty list of "
                             f"{list(SCENARIO_KINDS)}")
        from ..ruletable import table_named

        table_named(self.rules)  # a missing or broken table fails here, before any work
        if isinstance(self.units, str):
            self.units = [self.units]
        for u in self.units:
            validate_unit(u)
        RequirementSpec(band=self.band, safety_margin=self.safety_margin)


def spec_range_of(cfg: StatesConfig) -> SpecRange:
    """The spec range the states cover (recorded beside them, then beside every checkpoint trained on them)."""
    if cfg.spec_fraction > 0:
        return SUPPORTED_RANGE
    lengths = [len(u) for u in cfg.units]
    return SpecRange(T_set=PAPER_GRID.T_set, band=(cfg.band, cfg.band), margin_max=cfg.safety_margin,
                     unit_letters=(min(lengths), max(lengths)), T=PAPER_GRID.T)


# the fields of a table's sampled rows (rulealign.ruletable.sample.sample_states' draws)
TABLE_DRAWS = ("near_fraction", "far_fraction", "end_fraction", "shift_fraction", "digit_strata", "param_end_fraction",
               "prev_gate_fraction", "reading_end_fraction", "digit_boundary_fraction")


def _build_table_states(cfg: StatesConfig, out: Path) -> None:
    """States of a rule table with its own plant: expert rollouts and states sampled over its declared ranges."""
    from datasets import Dataset, DatasetDict

    from ..ruletable import table_named
    from ..table_states import columns, split_states

    table = table_named(cfg.rules)
    splits, stats = {}, {}
    for split, n in (("train", cfg.n), ("test", cfg.n_test)):
        if n == 0:
            continue
        s = split_states(table, n, cfg.seed, split, cfg.trajectory_fraction, cfg.perturb_prev,
                         **{k: getattr(cfg, k) for k in TABLE_DRAWS})
        units = None
        if table.unit is not None:
            units = draw_units(n, cfg.seed + (split == "test"), cfg.units if cfg.units != ["Q"] else [table.unit],
                               cfg.pool_unit_share, cfg.unit_pool_size)
        cols = columns(table, s, units, cfg.prompt_style)
        counts = np.bincount(s["rule"], minlength=len(table.rules)) / n
        stats[f"{split} rows"] = n
        stats[f"{split} on a threshold"] = f"{np.mean(cols['on_threshold']):.3f}"
        stats.update({f"{split} share {r}": f"{v:.3f}" for r, v in zip(table.rule_names, counts)})
        splits[split] = Dataset.from_dict(cols)
    card = dataset_card(
        f"rulealign states ({table.name})",
        f"Rule-labelled states of the rule table `{table.name}` (its file is beside them: {TABLE_FILE}), labels "
        "computed on the values as shown. Rows come from expert rollouts of the table's plant and from states "
        "sampled over every declared range; train and test use disjoint seed streams.", cfg, stats)
    save_dataset_dir(DatasetDict(splits), out, cfg, "states", card, {"stats": stats},
                     also=lambda d: copy_table(d, cfg.rules))
    logger.info("states: %s", stats)


def build_states(cfg: StatesConfig) -> Path:
    from datasets import Dataset, DatasetDict

    from ..ruletable import table_named

    out = Path(cfg.out)
    check_replaceable(out, "states")  # before any work: never wipe what is not ours
    if not cfg.overwrite and is_fresh(out, cfg):
        logger.info("states: %s is up to date, skipping", out)
    elif table_named(cfg.rules).plant.get("kind") != "thermal":
        _build_table_states(cfg, out)
    else:
        splits, stats = {}, {}
        for split, n in (("train", cfg.n), ("test", cfg.n_test)):
            if n == 0:
                continue
            arr = mixed_states(n, cfg.seed, split, cfg.spec_fraction, cfg.far_fraction, cfg.shift_fraction,
                               cfg.digit_strata,
                               threshold_fraction=cfg.threshold_fraction,
                               on_threshold_share=cfg.on_threshold_share, perturb_prev=cfg.perturb_prev,
                               band=cfg.band, safety_margin=cfg.safety_margin, episode_steps=cfg.episode_steps,
                               min_rule_share=cfg.min_rule_share, kinds=tuple(cfg.scenario_kinds))
            units = draw_units(n, cfg.seed + (split == "test"), cfg.units, cfg.pool_unit_share, cfg.unit_pool_size) \
                if cfg.pool_unit_share > 0 else None
            shares = rule_shares(arr["rule"])
            stats[f"{split} rows"] = n
            stats[f"{split} on a threshold"] = f"{arr['on_threshold'].mean():.3f}"
            stats.update({f"{split} share {r}": f"{v:.3f}" for r, v in shares.items()})
            splits[split] = Dataset.from_dict(states_to_columns(arr, cfg.units, cfg.prompt_style,
                                                                cfg.seed + (split == "test"), units))
        dd = DatasetDict(splits)
        card = dataset_card(
            "rulealign states",
            "Rule-labelled thermal-zone states (docs/method.md §2 labels computed in integer tenths of the values "
            "as shown). Rows come from closed-loop HRBC trajectories of randomised scenarios plus states "
            "on and next to every threshold; train and test use disjoint seed streams.",
            cfg,
            stats,
        )
        save_dataset_dir(dd, out, cfg, "states", card, {"stats": stats},
                         also=lambda d: (write_spec_range(d, spec_range_of(cfg)), copy_table(d, cfg.rules)))
        logger.info("states: %s", stats)
    if cfg.push_to_hub:
        from datasets import load_from_disk

        push_dataset(load_from_disk(str(out)), cfg.push_to_hub, out / "README.md")
    return out
