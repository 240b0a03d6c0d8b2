"""The expert controller (HRBC): the first rule of the rule table that fires (docs/method.md §2).

The rules, their order, their actions and their names are data: `rules/thermal.yaml` for the paper's controller
(rulealign.ruletable). This module gives the stages that work on the thermal state layout (T, its four
thresholds, a_prev) the table's labels. All comparisons are made in integer tenths of the values as a model is
shown them, so a perfect reader of the prompt can be exactly right.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .ruletable import default_table
from .ruletable.engine import label, label_scalar
from .spec import THRESHOLD_KEYS, RequirementSpec, thresholds_tenths, to_tenths

TABLE = default_table()
RULES: tuple[str, ...] = TABLE.rule_names  # rule names in priority order
ACTIONS: tuple[int, ...] = tuple(sorted(TABLE.action_values))
# the action each rule takes (None: it keeps the previous action)
RULE_ACTION: dict[str, int | None] = {r.name: None if r.then == "keep" else TABLE.value_of_action(r.then)
                                      for r in TABLE.rules}


def expert_tenths(state: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(action, rule index) of states given as integer tenths keyed by the table's names (arrays or one state)."""
    if all(np.ndim(v) == 0 for v in state.values()):  # one state: plain Python, no numpy
        a, i = label_scalar(TABLE, {k: int(v) for k, v in state.items()})
        return np.array(a, dtype=np.int64), np.array(i, dtype=np.int64)
    return label(TABLE, state)


def expert_action_tenths(
    T: Any, T_low: Any, T_high: Any, T_safe_low: Any, T_safe_high: Any, a_prev: Any
) -> tuple[np.ndarray, np.ndarray]:
    """(action, rule index) for thermal states given in integer tenths."""
    return expert_tenths({"T": T, "T_low": T_low, "T_high": T_high, "T_safe_low": T_safe_low,
                          "T_safe_high": T_safe_high, "a_prev": a_prev})


def expert_rule_index_tenths(*args: Any) -> np.ndarray:
    """Index into RULES of the first rule that fires (arguments as expert_action_tenths)."""
    return expert_action_tenths(*args)[1]


def expert_action(
    T: Any,
    T_set: Any,
    a_prev: Any,
    band: float = 2.0,
    safety_margin: float = 5.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(action, rule index) for float states; T and T_set are rounded to tenths first, as shown."""
    th = thresholds_tenths(T_set, band, safety_margin)
    return expert_action_tenths(to_tenths(T), *(th[k] for k in THRESHOLD_KEYS), a_prev)


def expert_action_for_spec(spec: RequirementSpec, T: float, a_prev: int) -> tuple[int, str]:
    """Scalar convenience: (action, rule name) for one state under a spec."""
    th = spec.thresholds_tenths
    a, idx = expert_action_tenths(to_tenths(T), *(th[k] for k in THRESHOLD_KEYS), a_prev)
    return int(a), RULES[int(idx)]


def rule_of_action(action: int | None) -> str | None:
    """The rule an action could only have come from (a wrong answer's likely rule, for hints that say
    "it is not X"); None when several rules take that action or the answer is invalid."""
    from .ruletable.text import rule_of_action as of_table

    return of_table(TABLE, action)
