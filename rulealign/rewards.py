"""The reward table as data (the rule table's `rewards:` section, docs/method.md §4), and trl reward functions.

Reward functions have trl's signature `fn(prompts, completions, **kwargs) -> list[float]`; the
ground truth arrives as dataset columns: `expert_action` (the action's value), `rule` (rule name) and `unit`.
A recipe's `reward_table:` replaces the scores of some cases by name.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .ruletable import RuleTable, default_table
from .ruletable import rewards as table_rewards
from .ruletable import text as table_text

CASES: tuple[str, ...] = default_table().rewards.cases  # the default table's cases, in classification order


@dataclass(frozen=True)
class RewardTable:
    """The score of each reward case of a rule table: its own scores, with some replaced by name."""

    table: RuleTable
    values: tuple[float, ...]

    @classmethod
    def from_dict(cls, d: dict[str, float] | None = None, table: RuleTable | None = None) -> RewardTable:
        import math

        table = table or default_table()
        for k, v in (d or {}).items():
            if k in table.rewards.cases and (isinstance(v, bool) or not isinstance(v, (int, float))
                                             or not math.isfinite(v)):
                raise ValueError(f"reward table {k}={v!r}; allowed: a finite number")
        return cls(table, tuple(table_rewards.scores(table, d).tolist()))

    @property
    def cases(self) -> tuple[str, ...]:
        return self.table.rewards.cases

    def scores(self) -> np.ndarray:
        return np.array(self.values, dtype=np.float64)

    def score_of(self, case: str) -> float:
        return self.values[self.cases.index(case)]

    def to_dict(self) -> dict[str, float]:
        return dict(zip(self.cases, self.values))


def classify(pred: Any, truth: Any, rule: Any, table: RuleTable | None = None) -> np.ndarray:
    """Index into the table's cases per completion. `pred` uses INVALID (or None) for unparsable answers."""
    return table_rewards.classify(table or default_table(), pred, truth, rule)


def score(pred: Any, truth: Any, rule: Any, table: RewardTable | None = None) -> np.ndarray:
    table = table or RewardTable.from_dict()
    return table.scores()[classify(pred, truth, rule, table.table)]


def case_shares(cases: np.ndarray, names: Sequence[str] = CASES) -> dict[str, float]:
    n = max(len(cases), 1)
    counts = np.bincount(np.asarray(cases, dtype=np.int64), minlength=len(names))
    return {c: float(counts[i]) / n for i, c in enumerate(names)}


def _units(prompts: Sequence[Any] | None, n: int, kwargs: dict[str, Any], rt: RuleTable | None = None,
           ) -> list[str | None]:
    rt = rt or default_table()
    if rt.unit is None:
        return [None] * n
    if kwargs.get("unit") is not None:
        return list(kwargs["unit"])
    if prompts is not None:
        return [table_text.unit_of_prompt(rt, p) or rt.unit for p in prompts]
    return [rt.unit] * n


def _parse_and_classify(prompts: Any, completions: list[Any], kwargs: dict[str, Any],
                        table: RuleTable | None = None) -> tuple[list[Any], np.ndarray]:
    """Each completion parsed in its prompt's unit, and its CASES index against the ground-truth columns."""
    if "expert_action" not in kwargs or "rule" not in kwargs:
        raise KeyError("action rewards need dataset columns 'expert_action' (ground truth) and 'rule' (rule id)")
    rt = table or default_table()
    units = _units(prompts, len(completions), kwargs, rt)
    parsed = [table_text.parse_completion(rt, c, u) for c, u in zip(completions, units)]
    return parsed, classify([p.action for p in parsed], kwargs["expert_action"], kwargs["rule"], rt)


def _log_cases(cases: np.ndarray, kwargs: dict[str, Any], table: RewardTable) -> None:
    """The share of each case and accuracy per rule id, when trl offers log_metric."""
    log_metric = kwargs.get("log_metric")
    if not callable(log_metric):
        return
    for name, share in case_shares(cases, table.cases).items():
        log_metric(f"cases/{name}", share)
    rules = np.asarray(kwargs["rule"], dtype=object)
    for r in table.table.rule_names:
        m = rules == r
        if m.any():
            log_metric(f"rule_acc/{r}", float((cases[m] == 0).mean()))


def make_action_reward(table: RewardTable | None = None) -> Callable[..., list[float]]:
    """The docs/method.md §4 reward; logs the share of each case and accuracy per rule id when trl offers log_metric."""
    table = table or RewardTable.from_dict()

    def action_reward(prompts=None, completions=None, **kwargs) -> list[float]:
        _, cases = _parse_and_classify(prompts, list(completions or []), kwargs, table.table)
        _log_cases(cases, kwargs, table)
        return table.scores()[cases].tolist()

    action_reward.__name__ = "action_reward"
    return action_reward


def make_format_reward(table: RewardTable | None = None) -> Callable[..., list[float]]:
    rt = (table or RewardTable.from_dict()).table

    def format_reward(prompts=None, completions=None, **kwargs) -> list[float]:
        """1.0 for `<think>...</think><answer>ACTION</answer>` with a valid action in the prompt's unit, else 0.0."""
        completions = list(completions or [])
        units = _units(prompts, len(completions), kwargs, rt)
        out = []
        for c, u in zip(completions, units):
            p = table_text.parse_completion(rt, c, u)
            out.append(1.0 if (p.valid and p.has_think) else 0.0)
        return out

    return format_reward


format_reward = make_format_reward()  # the default table's


def reasoning_keys(rt: RuleTable | None = None) -> tuple[str, ...]:
    """The integer state the rules' reasoning lines are computed from: what the prompt shows and a_prev."""
    return (*(rt or default_table()).shown, "a_prev")


REASONING_KEYS: tuple[str, ...] = reasoning_keys()


def _reasoning_shares(parsed: Sequence[Any], units: Sequence[str | None], kwargs: dict[str, Any],
                      rt: RuleTable | None = None) -> list[float]:
    """Per parsed completion (`text.parse_completion`): the share of the rules' `digits` reasoning lines it writes,
    from the first line to the first that differs, over max(lines wanted, lines written) (1.0: exactly the rules'
    lines)."""
    from .ruletable.rows import state_of
    from .teachers import digits_reasoning

    rt = rt or default_table()
    keys = reasoning_keys(rt)
    missing = [k for k in keys if kwargs.get(k) is None]
    if missing:
        raise KeyError(f"reasoning rewards need the state columns {list(keys)} in the GRPO dataset; "
                       f"missing: {missing}")
    out = []
    for i, (p, u) in enumerate(zip(parsed, units)):
        want = digits_reasoning(state_of(rt, {k: kwargs[k][i] for k in keys}), u, rt)[0]
        want = want.split("\n")
        got = [ln.strip() for ln in p.reasoning.strip().split("\n")] if p.reasoning else []
        n = 0
        while n < min(len(want), len(got)) and got[n] == want[n]:
            n += 1
        out.append(n / max(len(want), len(got)))  # extra lines after the deciding one count against it
    return out



def make_verified_action_reward(table: RewardTable | None = None) -> Callable[..., list[float]]:
    """The reward table with the answer's reasoning checked: a right answer scores `correct` only when its
    reasoning lines are exactly the rules' own (the `digits` style); a right answer after
    a wrong line (a miscopied digit that happened not to flip a comparison) scores `other`. Wrong answers keep
    their table score. An action-only reward pays such lucky answers in full, so GRPO reinforces the miscopies that
    make the greedy agent's errors elsewhere; this one pays only the rules' path. Needs the state columns
    (REASONING_KEYS) beside the prompt; logs `verified/lucky` (share of right answers with wrong lines)."""
    table = table or RewardTable.from_dict()

    def verified_action_reward(prompts=None, completions=None, **kwargs) -> list[float]:
        completions = list(completions or [])
        parsed, cases = _parse_and_classify(prompts, completions, kwargs, table.table)
        _log_cases(cases, kwargs, table)
        shares = _reasoning_shares(parsed, _units(prompts, len(completions), kwargs, table.table), kwargs,
                                   table.table)
        right = cases == 0  # by case, not by score: a table may give a wrong case the score of `correct`
        lucky = right & (np.asarray(shares) < 1.0)
        log_metric = kwargs.get("log_metric")
        if callable(log_metric) and right.any():
            log_metric("verified/lucky", float(lucky.sum() / right.sum()))
        return np.where(lucky, table.score_of("other"), table.scores()[cases]).tolist()

    verified_action_reward.__name__ = "verified_action_reward"
    return verified_action_reward


REWARD_REGISTRY: dict[str, Callable[[RewardTable], Callable[..., list[float]]]] = {
    "action": make_action_reward,
    "format": make_format_reward,
    "action_verified": make_verified_action_reward,  # the table, right answers only via the rules' lines (digits)
}


def get_reward_funcs(names: Sequence[str], table: RewardTable | dict | None = None,
                     rules: RuleTable | None = None) -> list[Callable[..., list[float]]]:
    """The reward functions by registry name, scoring the cases of the rule table `rules` (the default table when
    None), with a recipe's scores (`table`, a dict) in place of some."""
    if isinstance(table, dict) or table is None:
        table = RewardTable.from_dict(table, rules)
    funcs = []
    for n in names:
        if n not in REWARD_REGISTRY:
            raise ValueError(f"reward_funcs entry {n!r}; allowed: {sorted(REWARD_REGISTRY)}")
        funcs.append(REWARD_REGISTRY[n](table))
    return funcs
