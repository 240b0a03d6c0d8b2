"""A rule table's states as dataset rows and columns: every reading, threshold and param as the float it is shown
as, `a_prev` (the previous action's value), `unit` (when the table has a unit symbol), `expert_action` and `rule`
(the rule's name), and the chat prompt. `state_of` turns a row back into the integer state the labels use."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .engine import label, label_scalar
from .schema import RuleTable
from .text import render_prompt


def prompt_keys(table: RuleTable) -> tuple[str, ...]:
    """What the agent is shown: the readings, the thresholds, a_prev (and unit)."""
    return (*table.shown, "a_prev", *(("unit",) if table.unit is not None else ()))


def state_keys(table: RuleTable) -> tuple[str, ...]:
    """What a state row carries beyond its labels: the spec params too."""
    return (*prompt_keys(table), *(p.name for p in table.params))


def state_of(table: RuleTable, row: dict[str, Any]) -> dict[str, int]:
    """Integer view of a state row (what the labels and the prompt are computed from)."""
    out = {}
    for q in (*table.readings, *table.thresholds):
        v = float(row[q.name]) * q.scale
        out[q.name] = int(round(v))
    out["a_prev"] = int(row["a_prev"])
    return out


def expert_of(table: RuleTable, row: dict[str, Any]) -> tuple[int, str]:
    a, i = label_scalar(table, state_of(table, row))
    return a, table.rules[i].name


def unit_of(table: RuleTable, row: dict[str, Any]) -> str | None:
    return row.get("unit", table.unit) if table.unit is not None else None


def prompt_of(table: RuleTable, row: dict[str, Any], style: str = "compact", hint: str | None = None):
    return render_prompt(table, state_of(table, row), unit_of(table, row), style, hint)


def to_columns(table: RuleTable, s: dict[str, np.ndarray], style: str | None = "compact",
               units: Sequence[str] | None = None, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Dataset columns of integer states `s` (engine.py's layout; labelled here if not yet), with each state's
    prompt in `style` (None: no prompt column, for callers that render their own)."""
    if "expert_action" not in s or "rule" not in s:
        s = dict(s)
        s["expert_action"], s["rule"] = label(table, s)
    n = len(s["a_prev"])
    cols: dict[str, Any] = {}
    for q in (*table.readings, *table.thresholds, *table.params):
        if q.name in s:
            cols[q.name] = (np.asarray(s[q.name], dtype=np.int64) / q.scale).tolist()
    cols["a_prev"] = np.asarray(s["a_prev"], dtype=np.int64).tolist()
    cols["expert_action"] = np.asarray(s["expert_action"], dtype=np.int64).tolist()
    names = np.asarray(table.rule_names, dtype=object)
    cols["rule"] = names[np.asarray(s["rule"], dtype=np.int64)].tolist()
    if table.unit is not None:
        cols["unit"] = list(units) if units is not None else [table.unit] * n
    ints = {q.name: np.asarray(s[q.name], dtype=np.int64) for q in (*table.readings, *table.thresholds)}
    prev = np.asarray(s["a_prev"], dtype=np.int64)
    unit_col = cols.get("unit", [None] * n)
    if style is not None:
        cols["prompt"] = [render_prompt(table, {**{k: int(v[i]) for k, v in ints.items()}, "a_prev": int(prev[i])},
                                        unit_col[i], style) for i in range(n)]
    cols.update(extra or {})
    return cols


def rows_of(cols: dict[str, Any], keys: Sequence[str]) -> list[dict[str, Any]]:
    n = len(cols[keys[0]])
    return [{k: cols[k][i] for k in keys} for i in range(n)]
