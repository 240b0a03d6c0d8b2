"""A rule table's reward cases: which answer is correct, which wrong answers score worse, as data.

Classification order: correct, then the table's `rewards.worse` cases in their order (the first that matches a
wrong, parsable answer), then invalid (no parsable answer), then other (any other wrong answer).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .schema import RuleTable

INVALID = -99  # "no parsable action" in integer arrays and saved records


def classify(table: RuleTable, pred: Any, truth: Any, rule: Any) -> np.ndarray:
    """Index into table.rewards.cases per answer; `pred` holds INVALID (or None) for unparsable answers and `rule`
    the truth's rule names."""
    pred = np.asarray([INVALID if p is None else p for p in np.atleast_1d(pred).tolist()], dtype=np.int64)
    truth = np.atleast_1d(np.asarray(truth, dtype=np.int64))
    rule = np.atleast_1d(np.asarray(rule, dtype=object))
    invalid = pred == INVALID
    correct = ~invalid & (pred == truth)
    wrong = ~invalid & ~correct
    conds, ids = [correct, invalid], [0, len(table.rewards.cases) - 2]
    for i, c in enumerate(table.rewards.worse, start=1):
        m = wrong.copy()
        if c.rule is not None:
            m &= np.isin(rule, list(c.rule))
        if c.truth is not None:
            m &= np.isin(truth, [table.value_of_action(a) for a in c.truth])
        if c.answer is not None:
            m &= np.isin(pred, [table.value_of_action(a) for a in c.answer])
        if c.opposite:
            m &= (np.sign(pred) == -np.sign(truth)) & (np.sign(truth) != 0)
        conds.append(m)
        ids.append(i)
    return np.select(conds, ids, default=len(table.rewards.cases) - 1).astype(np.int64)


def scores(table: RuleTable, overrides: dict[str, float] | None = None) -> np.ndarray:
    """Score per case, in table.rewards.cases order; `overrides` (a recipe's reward_table) replaces some by name."""
    s = table.rewards.scores()
    for k, v in (overrides or {}).items():
        if k not in s:
            raise ValueError(f"reward table key {k!r}; allowed: {list(s)} (the cases of rule table {table.name})")
        s[k] = float(v)
    return np.array([s[c] for c in table.rewards.cases], dtype=np.float64)
