"""The expert rules (docs/method.md §2), i.e. the Heuristic Rule-Based Controller (HRBC).

Priority order, first match wins. All comparisons are made in integer tenths of the values as a
model is shown them (rounded to one decimal), so a perfect reader of the prompt can be exactly right.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .spec import THRESHOLD_KEYS, RequirementSpec, thresholds_tenths, to_tenths

# Rule ids in priority order, with the action each one takes (None: the latch keeps sign(a_prev)).
RULES: tuple[str, ...] = (
    "safety_high",
    "safety_low",
    "upper_band",
    "lower_band",
    "latch_heat",
    "latch_cool",
    "default",
)
RULE_ACTION: dict[str, int] = {
    "safety_high": -2,
    "safety_low": +2,
    "upper_band": -1,
    "lower_band": +1,
    "latch_heat": +1,
    "latch_cool": -1,
    "default": 0,
}
LATCH_RULES = frozenset({"latch_heat", "latch_cool"})
ACTIONS: tuple[int, ...] = (-2, -1, 0, 1, 2)
_ACTION_OF_INDEX = np.array([RULE_ACTION[r] for r in RULES], dtype=np.int64)


def expert_rule_index_tenths(
    T: Any, T_low: Any, T_high: Any, T_safe_low: Any, T_safe_high: Any, a_prev: Any
) -> np.ndarray:
    """Index into RULES of the first rule that fires; every argument in integer tenths (a_prev in -2..2)."""
    if all(np.ndim(v) == 0 for v in (T, T_low, T_high, T_safe_low, T_safe_high, a_prev)):  # one state: no np.select
        t, p = int(T), int(a_prev)
        i = (0 if t >= T_safe_high else 1 if t <= T_safe_low else 2 if t > T_high
             else 3 if t < T_low else 4 if p > 0 else 5 if p < 0 else 6)
        return np.array(i, dtype=np.int64)
    T = np.asarray(T, dtype=np.int64)
    a_prev = np.asarray(a_prev, dtype=np.int64)
    conditions = [
        T >= np.asarray(T_safe_high),
        T <= np.asarray(T_safe_low),
        T > np.asarray(T_high),
        T < np.asarray(T_low),
        a_prev > 0,  # in band here, since the band rules did not fire
        a_prev < 0,
    ]
    return np.select(conditions, np.arange(6), default=6).astype(np.int64)


def expert_action_tenths(
    T: Any, T_low: Any, T_high: Any, T_safe_low: Any, T_safe_high: Any, a_prev: Any
) -> tuple[np.ndarray, np.ndarray]:
    """(action in -2..2, rule index) for states given in integer tenths."""
    idx = expert_rule_index_tenths(T, T_low, T_high, T_safe_low, T_safe_high, a_prev)
    return _ACTION_OF_INDEX[idx], idx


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
    """Scalar convenience: (action, rule id) for one state under a spec."""
    th = spec.thresholds_tenths
    a, idx = expert_action_tenths(
        to_tenths(T), th["T_low"], th["T_high"], th["T_safe_low"], th["T_safe_high"], a_prev
    )
    return int(a), RULES[int(idx)]


def rule_of_action(action: int | None) -> str | None:
    """The rule an action could only have come from (a wrong answer's likely rule, for hints that say
    "it is not X"); None when several rules take that action (+-1) or the answer is invalid."""
    if action is None:
        return None
    cands = [r for r in RULES if RULE_ACTION[r] == action]
    return cands[0] if len(cands) == 1 else None
